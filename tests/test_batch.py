"""pwt-batch on Dask distributed: byte-identity with pwt-encode, worker deaths, --resume after
an interrupted batch, bad inputs refused in one line (encoder/batch/, encoder/cli/batch.py)."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys

import pytest

distributed = pytest.importorskip(
    "distributed", reason="pwt-batch needs Dask distributed: pip install 'pwt-mitsuba[batch]'")

from conftest import cli, glossy_btf, subprocess_env  # noqa: E402
from pwt_mitsuba.formats import write_btf  # noqa: E402

#: the options every encode of these tests uses (small files, fast)
OPTIONS = ["--ratio", "0.3", "--max-degree", "3"]


@pytest.fixture(scope="module")
def cluster():
    """A local cluster of 2 worker processes shared by the tests (``--scheduler``), as
    pwt-batch makes it."""
    from encoder.batch.cluster import local_cluster
    c = local_cluster(2)
    try:
        yield c
    finally:
        c.close()


@pytest.fixture(scope="module")
def library(tmp_path_factory):
    """Three small captures and their pwt-encode outputs, made in this process."""
    d = tmp_path_factory.mktemp("lib")
    inputs = []
    for k, (size, views) in enumerate([(16, 3), (16, 2), (8, 4)]):
        p = d / f"cap{k}.rbtf"
        write_btf(glossy_btf(size=size, n_views=views, gloss=20.0 + 10 * k), str(p),
                  dtype="float32")
        inputs.append(p)
    ref = {}
    from encoder.cli import encode
    for p in inputs:
        out = d / f"ref-{p.stem}.pwt"
        assert encode.main([str(p), "-o", str(out), "--quiet", *OPTIONS]) == 0
        ref[p.stem] = out.read_bytes()
    return inputs, ref


def _same_as_local(outdir, ref):
    for stem, data in ref.items():
        assert (outdir / f"{stem}.pwt").read_bytes() == data, stem
    left = [f for f in os.listdir(outdir) if ".tmp-" in f]
    assert not left, left


def test_three_captures_on_two_workers_are_byte_identical(cluster, library, tmp_path, capsys):
    inputs, ref = library
    out = tmp_path / "out"
    rc, err = cli("batch", ["encode", *map(str, inputs), "-o", str(out),
                            "--scheduler", cluster.scheduler_address, *OPTIONS], capsys)
    assert rc == 0, err
    _same_as_local(out, ref)
    doc = json.loads((out / "batch.json").read_text())
    assert [r["status"] for r in doc["tasks"]] == ["done"] * 3
    for r, p in zip(doc["tasks"], inputs):
        assert r["input"] == str(p) and r["output"] == f"{p.stem}.pwt"
        assert r["bytes"] == len(ref[p.stem]) and 0 < r["ratio_vs_ptm_rgb"] <= 0.3
        assert r["psnr"] > 10 and r["worker"].startswith("tcp://127.0.0.1:")
        assert r["estimated_peak"] > 0 and r["seconds"] > 0
    md = (out / "batch.md").read_text()
    assert "[cap0.pwt](cap0.pwt)" in md and "3 done" in md
    assert sum(line.startswith("[") and "/3] " in line for line in err.splitlines()) == 3
    rec = json.loads((out / "cap1.pwt.record.json").read_text())
    assert rec["tool"] == "encode" and rec["options"]["ratio"] == 0.3
    assert rec["input"]["path"] == str(inputs[1]) and rec["output"]["bytes"] == len(ref["cap1"])


def killing_encode_task(job):
    """The encode task, but the first attempt at ``cap1`` kills its own worker process
    (SIGKILL, mid-task: nothing of its output is written yet)."""
    from encoder.batch.tasks import encode_task
    marker = job["output"] + ".killed-once"
    if job["output"].endswith("cap1.pwt") and not os.path.exists(marker):
        open(marker, "w").close()
        os.kill(os.getpid(), signal.SIGKILL)
    return encode_task(job)


def test_a_worker_killed_mid_task_changes_nothing(cluster, library, tmp_path, capsys,
                                                  monkeypatch):
    import cloudpickle
    import encoder.batch.tasks as tasks
    cloudpickle.register_pickle_by_value(sys.modules[__name__])   # workers need not import us
    monkeypatch.setattr(tasks, "encode_task", killing_encode_task)
    inputs, ref = library
    out = tmp_path / "out"
    try:
        rc, err = cli("batch", ["encode", *map(str, inputs), "-o", str(out),
                                "--scheduler", cluster.scheduler_address, *OPTIONS], capsys)
    finally:
        cloudpickle.unregister_pickle_by_value(sys.modules[__name__])
    assert rc == 0, err
    assert (out / "cap1.pwt.killed-once").exists()        # the first attempt did die
    (out / "cap1.pwt.killed-once").unlink()
    _same_as_local(out, ref)
    doc = json.loads((out / "batch.json").read_text())
    assert [r["status"] for r in doc["tasks"]] == ["done"] * 3


def _started_lines(proc, n):
    """Read the child's stderr until ``n`` tasks have finished; returns what it read."""
    seen = []
    for line in proc.stderr:
        seen.append(line)
        if sum(x.startswith("[") for x in seen) >= n:
            break
    return seen


def test_resume_after_an_interrupted_batch_writes_only_the_missing_outputs(
        cluster, library, tmp_path, capsys):
    inputs, ref = library
    out = tmp_path / "out"
    # a real pwt-batch with its own local cluster of one worker, terminated after one task
    proc = subprocess.Popen(
        [sys.executable, "-m", "encoder.cli.batch", "encode", *map(str, inputs), "-o", str(out),
         "--workers", "1", *OPTIONS], stderr=subprocess.PIPE, stdout=subprocess.PIPE,
        text=True, env=subprocess_env())
    try:
        seen = _started_lines(proc, 1)
        proc.send_signal(signal.SIGTERM)
        _, rest = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
    err = "".join(seen) + rest
    assert proc.returncode == 128 + signal.SIGTERM, err
    assert "terminated by SIGTERM; no partial output was left" in err
    assert "Traceback" not in err
    assert not (out / "batch.json").exists()
    assert not [f for f in os.listdir(out) if ".tmp-" in f]
    done = sorted(p.name for p in out.glob("*.pwt.record.json"))
    assert 1 <= len(done) < 3, done
    kept = {n[:-len(".record.json")]: os.stat(out / n[:-len(".record.json")]).st_mtime_ns
            for n in done}
    rc, err = cli("batch", ["encode", *map(str, inputs), "-o", str(out), "--resume",
                            "--scheduler", cluster.scheduler_address, *OPTIONS], capsys)
    assert rc == 0, err
    assert f"{len(kept)} of 3 outputs verified and kept, {3 - len(kept)} to run" in err
    for name, mtime in kept.items():
        assert os.stat(out / name).st_mtime_ns == mtime        # not rewritten
    _same_as_local(out, ref)
    doc = json.loads((out / "batch.json").read_text())
    status = {r["output"]: r["status"] for r in doc["tasks"]}
    assert sorted(k for k, s in status.items() if s == "verified (kept)") == sorted(kept)
    # an output changed on disk, or other options: rerun
    victim = sorted(kept)[0]
    (out / victim).write_bytes(b"not the output")
    rc, err = cli("batch", ["encode", str(inputs[int(victim[3])]), "-o", str(out), "--resume",
                            "--scheduler", cluster.scheduler_address, *OPTIONS], capsys)
    assert rc == 0 and "0 of 1 outputs verified" in err, err
    assert (out / victim).read_bytes() == ref[victim[:-4]]


def test_bad_batches_are_refused_in_one_line_before_anything_runs(cluster, library, tmp_path,
                                                                 capsys, monkeypatch):
    inputs, _ = library
    bad = tmp_path / "bad.rbtf"
    bad.write_bytes(b"PWTRBTF\x00garbage")
    twin = tmp_path / "twin"
    twin.mkdir()
    (twin / "cap0.rbtf").write_bytes(inputs[0].read_bytes())
    out = tmp_path / "out"
    cases = [
        (["encode", str(inputs[0]), str(bad), "-o", str(out)], "bad.rbtf"),
        (["encode", str(tmp_path / "missing.rbtf"), "-o", str(out)], "no such file"),
        (["encode", str(inputs[0]), str(twin / "cap0.rbtf"), "-o", str(out)],
         "same output cap0.pwt"),
        (["encode", str(inputs[0]), "-o", str(inputs[0].parent)], "contains the input"),
        (["encode", str(inputs[0]), "-o", str(out), "--kind", "ptm-rgb", "--ratio", "0.2"],
         "applies to --kind pwt only"),
        (["encode", str(inputs[0]), "-o", str(out), "--max-degree", "two"], "max-degree"),
        (["encode", str(inputs[0]), "-o", str(out), "--workers", "0"], "at least 1"),
        (["rd", str(inputs[0]), "-o", str(out), "--setting", "x=--json j.json"],
         "decided by pwt-batch"),
        (["rd", str(inputs[0]), "-o", str(out), "--setting", "x=--ratios none"], "pwt-rd"),
    ]
    for argv, want in cases:
        rc, err = cli("batch", argv, capsys)
        lines = err.strip().splitlines()
        assert rc == 2 and len(lines) == 1 and want in lines[0], (argv, err)
        assert lines[0].startswith("error: ") and not out.exists(), (argv, err)
    # a task no worker can hold: refused from its estimated peak, before any cluster starts
    import encoder.batch.jobs as jobs
    monkeypatch.setattr(jobs, "btf_peak_bytes", lambda btf: 1 << 50)
    rc, err = cli("batch", ["encode", str(inputs[0]), "-o", str(out)], capsys)
    assert rc == 2 and "needs about 1048576.00 GiB" in err and len(err.strip().splitlines()) == 1
    assert "memory available" in err and not out.exists()
    rc, err = cli("batch", ["encode", str(inputs[0]), "-o", str(out), "--quiet",
                            "--scheduler", cluster.scheduler_address], capsys)
    assert rc == 2 and "more than any worker's memory limit" in err, err
    assert len(err.strip().splitlines()) == 1 and not out.exists()


def test_rd_batch_writes_one_report_folder_per_input_and_setting(cluster, library, tmp_path,
                                                                 capsys):
    inputs, _ = library
    out = tmp_path / "rd"
    quick = "--ratios 0.3 --wavelets haar --components 1 --no-dfmf --bases poly --max-degree 2"
    rc, err = cli("batch", ["rd", str(inputs[2]), "-o", str(out), "--scheduler",
                            cluster.scheduler_address, "--setting", f"a={quick}",
                            "--setting", f"b={quick} --depth 1"], capsys)
    assert rc == 0, err
    for name in ("cap2-a", "cap2-b"):
        assert {"rd.png", "rd.json", "rd.md"} <= set(os.listdir(out / name))
        assert (out / f"{name}.record.json").exists()
    index = (out / "index.md").read_text()
    assert "[cap2-a/rd.md](cap2-a/rd.md)" in index and "[cap2-b/rd.md](cap2-b/rd.md)" in index
    doc = json.loads((out / "batch.json").read_text())
    assert [(r["setting"], r["status"]) for r in doc["tasks"]] == [("a", "done"), ("b", "done")]
