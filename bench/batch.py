"""pwt-batch and the distributed single encode on a local Dask cluster, against the same work
in this process (issue 28).

    python bench/batch.py [--captures 4] [--size 32] [--single-size 64] [--workers 2]
                          [--materials leather] [--noop 200] [--data bench-data/batch]
                          [--out bench/results/batch.json]

Test data: per material a synthetic 16 x 16 tile over the 81 UBO directions (``pwt-synth
MATERIAL --size 16 --spp 2``, written as a DFMF with 8 components; made once in
``--data``), brought to ``--size`` by ``pwt-convert --size``: the first capture ``tiled``
(texels repeated), the others ``warped`` (non-periodic, a seed each, no two alike).

* **library**: the ``--captures`` inputs encoded with the default options, one by one in
  this process (``encoder.batch.tasks.encode_task``, what a pwt-batch task runs), then by
  pwt-batch's machinery (``connect``: a ``LocalCluster`` of ``--workers`` processes,
  ``run_tasks``): wall time, tasks, each task's seconds, the bytes of the tasks'
  arguments (their pickles: what the client sends) and the bytes the workers sent, to the
  client and to each other (Dask's own counters, the workers' ``transfer_outgoing_log``:
  by the sender's ``nbytes`` of each result), and whether every output is the in-process
  bytes;
* **overhead**: ``--noop`` tasks doing nothing, submitted at once (the scheduler's cost per
  task), and 30 one at a time (a round trip: what each round of the single encode waits);
* **single**: one ``--single-size`` warped capture encoded in this process
  (``encode_pwt``) and distributed by views on the same cluster (``DaskStages``): wall
  time, tasks per stage, bytes sent to and from the workers, byte identity.

The machine is shared: the load average before and after is in the result, and the
times of a run are compared with each other only.  Writes ``--out`` (JSON) and the
Markdown beside it.
"""

from __future__ import annotations

import argparse
import os
import pickle
import sys
import time

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(HERE)
sys.path.insert(0, ROOT)
sys.path.insert(0, HERE)

from tables import table_lines, write_report  # noqa: E402


def _tile(data, material):
    path = os.path.join(data, f"tile-{material}16-ubo81.btf")
    if not os.path.exists(path):
        from encoder.synth import generate
        from pwt_mitsuba.formats import write_btf
        btf = generate(material, size=16, directions="ubo81", spp=2, depth=2, progress=False)
        write_btf(btf, path, components=8, progress=False)
    return path


def _capture(data, tile, material, size, layout, seed):
    from encoder.cli import convert
    path = os.path.join(data, f"{material}{size}-{layout}-s{seed}.btf")
    if not os.path.exists(path):
        argv = [tile, "-o", path, "--size", str(size), "--layout", layout]
        if layout == "warped":
            argv += ["--seed", str(seed)]
        try:
            rc = convert.main(argv + ["--quiet"])
        except SystemExit as e:          # pwt-convert's main exits
            rc = e.code
        assert rc == 0 and os.path.exists(path), argv
    return path


def _default_options() -> dict:
    import argparse as ap
    from encoder.cli.encode import add_encoding_options, encoding_option_names
    p = ap.ArgumentParser()
    add_encoding_options(p)
    a = p.parse_args([])
    return {k: getattr(a, k) for k in encoding_option_names()}


def _noop(x=None):
    return x


def _worker_counters(dask_worker):
    """What this worker sent (``transfer_outgoing_log``: per transfer the requester and the
    bytes, by Dask's ``nbytes``) and received from other workers."""
    out = [(e.get("who"), int(e.get("total", 0))) for e in dask_worker.transfer_outgoing_log]
    inc = sum(int(e.get("total", 0)) for e in dask_worker.transfer_incoming_log)
    return {"outgoing": out, "incoming_from_workers": inc}


class Counters:
    """Bytes the workers sent since :meth:`start`: to the client, to other workers."""

    def __init__(self, client):
        self.client = client

    def _read(self):
        return self.client.run(_worker_counters)

    def start(self):
        self.before = self._read()

    def stop(self) -> dict:
        after = self._read()
        workers = set(after)
        to_client = to_workers = incoming = 0
        for addr, rec in after.items():
            old = self.before.get(addr, {"outgoing": [], "incoming_from_workers": 0})
            for who, n in rec["outgoing"][len(old["outgoing"]):]:
                if who in workers:
                    to_workers += n
                else:
                    to_client += n
            incoming += rec["incoming_from_workers"] - old["incoming_from_workers"]
        return {"workers_to_client_bytes": to_client, "worker_to_worker_bytes": to_workers,
                "worker_incoming_bytes": incoming}


def _pickled(*objs) -> int:
    import cloudpickle
    return len(cloudpickle.dumps(objs))


def _library(args, inputs, options, out_local, out_dist, client):
    from encoder.batch.cluster import run_tasks
    from encoder.batch.tasks import encode_task
    def jobs(folder):
        return [{"input": p, "output": os.path.join(folder, os.path.basename(p)[:-4] + ".pwt"),
                 "options": options} for p in inputs]
    local_jobs, dist_jobs = jobs(out_local), jobs(out_dist)
    # one by one in this process
    t0 = time.perf_counter()
    local = [encode_task(j) for j in local_jobs]
    t_local = time.perf_counter() - t0
    # pwt-batch's machinery on the cluster
    counters = Counters(client)
    counters.start()
    t0 = time.perf_counter()
    outcomes = run_tasks(client, [(str(i), encode_task, j) for i, j in enumerate(dist_jobs)],
                         lambda k, o: "", progress=False, log=None, label="bench")
    t_dist = time.perf_counter() - t0
    moved = counters.stop()
    bad = [k for k, o in outcomes.items() if not o.ok]
    assert not bad, [outcomes[k].error for k in bad]
    same = all(open(a["output"], "rb").read() == open(b["output"], "rb").read()
               for a, b in zip(local_jobs, dist_jobs))
    task_s = [outcomes[str(i)].result["seconds"] for i in range(len(dist_jobs))]
    return {
        "captures": len(inputs), "inputs": [os.path.basename(p) for p in inputs],
        "bytes": [r["bytes"] for r in local],
        "local_seconds": t_local, "local_task_seconds": [r["seconds"] for r in local],
        "cluster_seconds": t_dist, "cluster_task_seconds": task_s, "tasks": len(dist_jobs),
        "client_to_workers_bytes": sum(_pickled(encode_task, j) for j in dist_jobs),
        **moved, "identical": same,
    }


def _overhead(client, n):
    import distributed
    t0 = time.perf_counter()
    futs = client.map(_noop, range(n), pure=False)
    distributed.wait(futs)
    client.gather(futs)
    batch = time.perf_counter() - t0
    del futs
    rounds = 30
    t0 = time.perf_counter()
    for i in range(rounds):
        client.submit(_noop, i, pure=False).result()
    rt = (time.perf_counter() - t0) / rounds
    return {"noop_tasks": n, "noop_seconds": batch, "per_task_s": batch / n,
            "round_trips": rounds, "round_trip_s": rt}


def _single(path, client, out_dir):
    from encoder.batch.single import DaskStages
    from encoder.pwt import encode_pwt
    from pwt_mitsuba.formats import open_btf
    local_out, dist_out = (os.path.join(out_dir, f"single-{k}.pwt") for k in ("local", "dist"))
    t0 = time.perf_counter()
    rep_l = encode_pwt(open_btf(path), local_out, progress=False)
    t_local = time.perf_counter() - t0
    counters = Counters(client)
    counters.start()
    stages = DaskStages(client, path)
    t0 = time.perf_counter()
    rep_d = encode_pwt(open_btf(path), dist_out, progress=False, stages=stages)
    t_dist = time.perf_counter() - t0
    moved = counters.stop()
    same = open(local_out, "rb").read() == open(dist_out, "rb").read()
    btf = open_btf(path)
    view_bytes = btf.n_lights * btf.width * btf.height * 3 * 4
    return {"input": os.path.basename(path), "bytes": rep_l["bytes"],
            "views": btf.n_views, "view_float32_bytes": view_bytes,
            "local_seconds": t_local, "cluster_seconds": t_dist,
            "tasks": dict(stages.counts), "tasks_total": sum(stages.counts.values()),
            "client_to_workers_bytes": stages.sent_bytes, **moved,
            "stat_passes": rep_d["stat_passes"], "rate_rounds": len(rep_d.get("rate_rounds", [])),
            "identical": same, "local_timings": rep_l["timings"],
            "cluster_timings": rep_d["timings"]}


def _mb(n) -> str:
    return f"{n / 1e6:.3f} MB" if n >= 1e5 else f"{n / 1e3:.1f} kB"


def _markdown(res) -> list:
    lib, ov, one = res["library"], res["overhead"], res["single"]
    w = res["workers"]
    mean = sum(lib["cluster_task_seconds"]) / len(lib["cluster_task_seconds"])
    lines = [f"# pwt-batch and the distributed single encode on a local cluster "
             f"({w} worker processes, {res['cores']} cores)", "",
             f"Library: {lib['captures']} captures of {res['size']}^2 texels x 81 x 81 "
             f"({', '.join(lib['inputs'])}), default options. Load average "
             f"{res['load_before'][0]:.2f} before, {res['load_after'][0]:.2f} after "
             f"(a machine shared with other work; compare times within this run).", ""]
    lines += table_lines(
        ["run", "wall s", "tasks", "s per task (mean)", "client -> workers",
         "workers -> client", "worker <-> worker", "same bytes"],
        [["in-process, one by one", f"{lib['local_seconds']:.1f}", "-",
          f"{sum(lib['local_task_seconds']) / lib['captures']:.2f}", "-", "-", "-", "(reference)"],
         [f"pwt-batch, {w} workers", f"{lib['cluster_seconds']:.1f}", lib["tasks"], f"{mean:.2f}",
          _mb(lib["client_to_workers_bytes"]), _mb(lib["workers_to_client_bytes"]),
          _mb(lib["worker_to_worker_bytes"]), "yes" if lib["identical"] else "NO"]])
    lines += ["", f"Speed-up {lib['local_seconds'] / lib['cluster_seconds']:.2f} x with "
                  f"{w} workers on {res['cores']} cores.", "",
              f"Scheduler overhead: {ov['noop_tasks']} no-op tasks in "
              f"{ov['noop_seconds']:.2f} s ({1e3 * ov['per_task_s']:.2f} ms per task); "
              f"a round trip of one task {1e3 * ov['round_trip_s']:.1f} ms.", "",
              f"Single capture distributed by views: {one['input']} ({one['views']} views of "
              f"{_mb(one['view_float32_bytes'])} as float32), default options, "
              f"{one['bytes']} bytes written.", ""]
    t = one["tasks"]
    lines += table_lines(
        ["run", "wall s", "tasks", "client -> workers", "workers -> client",
         "worker <-> worker", "same bytes"],
        [["pwt-encode, in-process", f"{one['local_seconds']:.1f}", "-", "-", "-", "-",
          "(reference)"],
         [f"pwt-encode --workers {w}", f"{one['cluster_seconds']:.1f}",
          f"{one['tasks_total']} (plan {t['plan']}, analyse {t['analyse']}, stats {t['stats']}, "
          f"encode {t['encode']})", _mb(one["client_to_workers_bytes"]),
          _mb(one["workers_to_client_bytes"]), _mb(one["worker_to_worker_bytes"]),
          "yes" if one["identical"] else "NO"]])
    lines += ["", f"({one['stat_passes']} rate-model passes, {one['rate_rounds']} encoding "
                  f"rounds; the input's views are {_mb(one['views'] * one['view_float32_bytes'])} "
                  f"as float32.)"]
    return lines


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--captures", type=int, default=4)
    ap.add_argument("--size", type=int, default=32)
    ap.add_argument("--single-size", type=int, default=64)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--materials", nargs="+", default=["leather"])
    ap.add_argument("--noop", type=int, default=200)
    ap.add_argument("--data", default=os.path.join(ROOT, "bench-data", "batch"))
    ap.add_argument("--out", default=os.path.join(HERE, "results", "batch.json"))
    a = ap.parse_args(argv)
    os.environ.setdefault("PWT_QUIET", "1")
    os.makedirs(a.data, exist_ok=True)
    tiles = {m: _tile(a.data, m) for m in a.materials}
    inputs = []
    for i in range(a.captures):
        m = a.materials[i % len(a.materials)]
        # per material one tiled capture, then warped ones (a seed each: no two alike)
        layout = "tiled" if i < len(a.materials) else "warped"
        inputs.append(_capture(a.data, tiles[m], m, a.size, layout, i))
    single = _capture(a.data, tiles[a.materials[0]], a.materials[0], a.single_size, "warped", 0)
    import tempfile
    from encoder.batch.cluster import connect
    load_before = os.getloadavg()
    with tempfile.TemporaryDirectory(prefix="bench-batch-") as tmp:
        out_local, out_dist = os.path.join(tmp, "local"), os.path.join(tmp, "dist")
        os.makedirs(out_local)
        os.makedirs(out_dist)
        t0 = time.perf_counter()
        with connect(None, workers=a.workers) as client:
            t_start = time.perf_counter() - t0
            client.run(lambda: __import__("encoder.batch.views"))   # imports warm
            lib = _library(a, inputs, _default_options(), out_local, out_dist, client)
            ov = _overhead(client, a.noop)
            one = _single(single, client, tmp)
    res = {"workers": a.workers, "cores": os.cpu_count(), "size": a.size,
           "single_size": a.single_size, "cluster_start_seconds": t_start,
           "load_before": list(load_before), "load_after": list(os.getloadavg()),
           "library": lib, "overhead": ov, "single": one}
    write_report(a.out, res, _markdown(res))


if __name__ == "__main__":
    main()
