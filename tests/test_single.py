"""One capture distributed by views (``pwt-encode --scheduler`` / ``--workers``,
encoder/batch/single.py, encoder/batch/views.py): the same bytes as the local encode, an
unreachable scheduler in one line."""

from __future__ import annotations

import json
import os
import socket

import pytest

distributed = pytest.importorskip(
    "distributed", reason="pwt-encode --scheduler needs Dask distributed: pip install "
                          "'pwt-mitsuba[batch]'")

from conftest import cli, glossy_btf  # noqa: E402
from pwt_mitsuba.formats import write_btf  # noqa: E402

#: 17 views (the size target's sample round runs: n_views >= 16), 29 lights, 16 x 16 texels
RINGS = ((0.0, 1, 0.0), (30.0, 16, 0.0), (60.0, 12, 15.0))


@pytest.fixture(scope="module")
def cluster():
    """A local cluster of 2 worker processes, as pwt-encode --workers makes it."""
    from encoder.batch.cluster import local_cluster
    c = local_cluster(2)
    try:
        yield c
    finally:
        c.close()


@pytest.fixture(scope="module")
def capture(tmp_path_factory):
    p = tmp_path_factory.mktemp("single") / "cap.rbtf"
    write_btf(glossy_btf(size=16, rings=RINGS, n_views=17), str(p), dtype="float32")
    return p


@pytest.mark.parametrize("options", [[], ["--psnr", "36", "--basis", "poly"],
                                     ["--coder", "range"]],
                         ids=["default", "psnr-poly", "range"])
def test_distributed_encode_writes_the_local_bytes(cluster, capture, tmp_path, capsys,
                                                   options):
    local, dist = tmp_path / "local.pwt", tmp_path / "dist.pwt"
    rc, err = cli("encode", [str(capture), "-o", str(local), "--quiet", *options], capsys)
    assert rc == 0, err
    rc, err = cli("encode", [str(capture), "-o", str(dist), "--scheduler",
                             cluster.scheduler_address, "--json", *options], capsys)
    assert rc == 0, err
    assert dist.read_bytes() == local.read_bytes()
    assert f"pwt-encode: scheduler {cluster.scheduler_address}" in err
    assert not [f for f in os.listdir(tmp_path) if ".tmp-" in f]


def test_the_report_counts_the_tasks(cluster, capture, tmp_path):
    """The rate control runs here: one plan task, two analysis tasks per group (the
    measure, its summary), a task per group and rate-model pass or encoding round (the
    sample's, then one per round)."""
    from encoder.batch.single import DaskStages
    from encoder.pwt import encode_pwt
    from pwt_mitsuba.formats import open_btf
    with distributed.Client(cluster.scheduler_address) as client:
        stages = DaskStages(client, capture, groups=3)
        rep = encode_pwt(open_btf(str(capture)), str(tmp_path / "x.pwt"), progress=False,
                         stages=stages)
    c = stages.counts
    # every group holds views of the size target's sample (every other view)
    assert c == {"plan": 1, "analyse": 2 * 3,
                 "stats": 3 * (rep["stat_passes"] + rep["sample_stat_passes"]),
                 "encode": 3 * (1 + len(rep["rate_rounds"]))}
    json.dumps(rep)


def _closed_port() -> int:
    s = socket.socket()
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()
    return port


def test_an_unreachable_scheduler_is_one_line_and_no_output(capture, tmp_path, capsys,
                                                            monkeypatch):
    import encoder.batch.cluster as cl
    monkeypatch.setattr(cl, "CONNECT_TIMEOUT", "1s")
    out = tmp_path / "x.pwt"
    addr = f"tcp://127.0.0.1:{_closed_port()}"
    rc, err = cli("encode", [str(capture), "-o", str(out), "--scheduler", addr], capsys)
    lines = err.strip().splitlines()
    assert rc == 2 and len(lines) == 1, err
    assert lines[0].startswith(f"error: {addr}: cannot reach the Dask scheduler"), err
    assert not out.exists() and not os.listdir(tmp_path)


def test_options_that_cannot_be_distributed_are_refused(capture, tmp_path, capsys):
    out = tmp_path / "x.pwt"
    for argv, want in [(["--kind", "ptm-rgb", "--workers", "2"], "--kind pwt only"),
                       (["--workers", "0"], "at least 1"),
                       (["--export-ptm", "0", "--workers", "2"], "--export-ptm")]:
        rc, err = cli("encode", [str(capture), "-o", str(out), *argv], capsys)
        lines = err.strip().splitlines()
        assert rc == 2 and len(lines) == 1 and want in lines[0], (argv, err)
    assert not out.exists()


def test_a_scheduler_that_goes_away_is_one_line_and_no_output(capture, tmp_path, capsys,
                                                              monkeypatch):
    """The scheduler stops once the sizes are planned: the encode ends in one line within
    LOST_AFTER_S, and no output (nor temporary) is left."""
    import encoder.batch.cluster as cl
    from encoder.batch.cluster import local_cluster
    from encoder.batch.single import DaskStages
    monkeypatch.setattr(cl, "LOST_AFTER_S", 0.5)
    c = local_cluster(1)
    addr = c.scheduler_address
    planned = DaskStages.plan_sizes

    def plan_then_stop(self, *args):
        out = planned(self, *args)
        c.close()
        return out
    monkeypatch.setattr(DaskStages, "plan_sizes", plan_then_stop)
    out = tmp_path / "x.pwt"
    try:
        rc, err = cli("encode", [str(capture), "-o", str(out), "--scheduler", addr,
                                 "--quiet"], capsys)
    finally:
        c.close()
    lines = err.strip().splitlines()
    assert rc == 2 and len(lines) == 1, err
    assert "lost the Dask scheduler; no output was written" in lines[0], err
    assert not os.listdir(tmp_path)
