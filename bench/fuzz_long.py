"""The long fuzzing run: >= 10,000 mutated inputs per BTF reader.

Uses the seeds, mutation operators and guard of ``tests/test_fuzz.py`` (the
quick run of the default suite) with a seeded random generator instead of
hypothesis.  Each reader runs in its own child process, so even a hard crash
(a segfault in an image decoder) is reported -- with the input that caused it
-- instead of ending the run.  An input fails when anything but success or
:class:`~pwt_mitsuba.errors.BTFError` comes out, when it takes longer than the
time limit, or when it allocates more than the memory limits (see
``run_guarded``).

Besides the mutations, ``--reader attacks`` runs every hostile-input generator of
``tests/test_fuzz.py`` (``ATTACKS``: decompression bombs in ``.pwt`` view blocks and
headers, huge claimed texel and direction counts, nested JSON, negative counts,
bzip2 / LZMA zip members, huge PNG / JPEG headers in zips and folders, a FIFO in
an image folder or as the file itself, zips of thousands of members), each under
the same guard; every one must end in a :class:`BTFError` that names the file and
says what its entry in ``ATTACKS`` expects.

Usage::

    PYTHONPATH=. python bench/fuzz_long.py [-n 10000] [--seed 1] [--reader pwt ...]
                                          [--out fuzz-out] [--json report.json]

Prints one line per reader (inputs, opened and decoded fine, rejected with
BTFError, failures, seconds) and exits with status 1 when any input failed;
failing inputs are saved under ``--out`` with their operator lists, so that
``apply_ops(seed, ops, folder)`` reproduces them.

Example
-------
``PYTHONPATH=. python bench/fuzz_long.py -n 200 --reader rbtf-float16``
"""

from __future__ import annotations

import argparse
import json
import os
import pickle
import random
import shutil
import subprocess
import sys
import tempfile
import time

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(HERE)
sys.path[:0] = [ROOT, os.path.join(ROOT, "tests")]


def _attacks(out):
    """Every hostile-input generator once, under the guard: {counts, failures}."""
    import re
    import test_fuzz as F
    from pwt_mitsuba.errors import BTFError
    work = tempfile.mkdtemp(prefix="fuzz-attacks-")
    try:
        with open(os.path.join(out, "seeds.pickle"), "rb") as f:
            seeds = pickle.load(f)
        counts = {"inputs": 0, "ok": 0, "BTFError": 0, "failures": 0}
        failures = []
        t0 = time.perf_counter()
        for name, (gen, match) in sorted(F.ATTACKS.items()):
            p = gen(seeds, tempfile.mkdtemp(prefix=name + "-", dir=work))
            counts["inputs"] += 1
            try:
                outcome = F.run_guarded(p, time_limit=60, py_limit=64 << 20)
                counts[outcome] += 1
                if outcome != "BTFError":
                    raise F.Failure(f"{p}: accepted")
                try:                          # the message: the file, then the problem
                    F._exercise(p)
                except BTFError as e:
                    if not (str(e).startswith(f"{p}: ") and re.search(match, str(e))):
                        raise F.Failure(f"{p}: unexpected message: {e}") from None
            except F.Failure as e:
                counts["failures"] += 1
                failures.append({"index": name, "ops": name,
                                 "problem": str(e).splitlines()[0][:2000]})
        counts["seconds"] = round(time.perf_counter() - t0, 1)
        with open(os.path.join(out, "attacks.json"), "w") as f:
            json.dump({"reader": "attacks", "counts": counts, "failures": failures}, f,
                      indent=1)
    finally:
        shutil.rmtree(work, ignore_errors=True)


def _child(reader, n, seed, out, progress_every):
    import test_fuzz as F
    if reader == "attacks":
        return _attacks(out)
    work = tempfile.mkdtemp(prefix=f"fuzz-{reader}-")
    try:
        with open(os.path.join(out, "seeds.pickle"), "rb") as f:
            s = pickle.load(f)[reader]
        rng = random.Random(f"{seed}:{reader}")
        counts = {"inputs": 0, "ok": 0, "BTFError": 0, "failures": 0}
        failures = []
        current = os.path.join(out, f"{reader}.current.json")
        t0 = time.perf_counter()
        scratch = os.path.join(work, "in")
        os.makedirs(scratch)
        for k in range(n):
            ops = F.random_ops(rng, s)
            with open(current, "w") as f:
                json.dump({"reader": reader, "index": k, "ops": ops}, f)
            p = F.apply_ops(s, ops, scratch)
            try:
                counts[F.run_guarded(p)] += 1
            except F.Failure as e:
                counts["failures"] += 1
                keep = os.path.join(out, f"{reader}-{k}")
                if os.path.isdir(p):
                    shutil.copytree(p, keep)
                else:
                    shutil.copyfile(p, keep)
                failures.append({"index": k, "ops": ops, "input": keep,
                                 "problem": str(e).splitlines()[0][:2000]})
            finally:
                if os.path.isdir(p):
                    shutil.rmtree(p, ignore_errors=True)
                else:
                    os.remove(p)
            counts["inputs"] += 1
            if progress_every and (k + 1) % progress_every == 0:
                print(f"  {reader}: {k + 1}/{n} ({time.perf_counter() - t0:.0f} s)",
                      file=sys.stderr, flush=True)
        counts["seconds"] = round(time.perf_counter() - t0, 1)
        os.remove(current)
        with open(os.path.join(out, f"{reader}.json"), "w") as f:
            json.dump({"reader": reader, "counts": counts, "failures": failures}, f, indent=1)
    finally:
        shutil.rmtree(work, ignore_errors=True)


def main(argv=None):
    import test_fuzz as F
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("-n", type=int, default=10000, help="inputs per reader (default 10000)")
    p.add_argument("--seed", type=int, default=1, help="random seed of the mutations")
    p.add_argument("--reader", action="append", choices=F.READERS + ("attacks",),
                   help="only these readers (repeatable; default all, and the attacks)")
    p.add_argument("--out", default="fuzz-out", help="folder for reports and failing inputs")
    p.add_argument("--json", help="write the summary as JSON here")
    p.add_argument("--progress", type=int, default=1000, help="progress line every N inputs")
    p.add_argument("--child", help=argparse.SUPPRESS)
    a = p.parse_args(argv)
    os.makedirs(a.out, exist_ok=True)
    if a.child:
        _child(a.child, a.n, a.seed, a.out, a.progress)
        return 0
    readers = a.reader or list(F.READERS) + ["attacks"]
    with tempfile.TemporaryDirectory() as d:   # seeds: built once, shared by the children
        seeds = F.build_seeds(d)
    with open(os.path.join(a.out, "seeds.pickle"), "wb") as f:
        pickle.dump(seeds, f)
    summary = {}
    print(f"{'reader':14s} {'inputs':>7s} {'ok':>6s} {'BTFError':>8s} {'failures':>8s} {'s':>7s}")
    for r in readers:
        t0 = time.perf_counter()
        cmd = [sys.executable, os.path.abspath(__file__), "--child", r, "-n", str(a.n),
               "--seed", str(a.seed), "--out", a.out, "--progress", str(a.progress)]
        env = dict(os.environ, PYTHONPATH=os.pathsep.join(
            [ROOT, os.path.join(ROOT, "tests"), os.environ.get("PYTHONPATH", "")]))
        # stdout: the image decoders' warnings about corrupt data (expected, not shown)
        rc = subprocess.run(cmd, env=env, stdout=subprocess.DEVNULL).returncode
        rep = os.path.join(a.out, f"{r}.json")
        if rc == 0 and os.path.exists(rep):
            with open(rep) as f:
                res = json.load(f)
        else:   # the child died: report the input it was on
            cur = os.path.join(a.out, f"{r}.current.json")
            last = json.load(open(cur)) if os.path.exists(cur) else None
            res = {"reader": r, "counts": {"inputs": last["index"] if last else 0, "ok": 0,
                                           "BTFError": 0, "failures": 1,
                                           "seconds": round(time.perf_counter() - t0, 1)},
                   "failures": [{"problem": f"child process ended with status {rc}",
                                 "ops": last and last["ops"]}]}
        summary[r] = res
        c = res["counts"]
        print(f"{r:14s} {c['inputs']:7d} {c['ok']:6d} {c['BTFError']:8d} {c['failures']:8d} "
              f"{c['seconds']:7.1f}", flush=True)
        for fl in res["failures"][:5]:
            print(f"    FAIL {fl.get('ops')}: {fl['problem'][:300]}")
    total = sum(s["counts"]["failures"] for s in summary.values())
    n_in = sum(s["counts"]["inputs"] for s in summary.values())
    print(f"total: {n_in} inputs, {total} failures")
    if a.json:
        with open(a.json, "w") as f:
            json.dump(summary, f, indent=1)
    return 1 if total else 0


if __name__ == "__main__":
    sys.exit(main())
