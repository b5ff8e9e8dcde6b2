"""Limits (slow): peak memory of a full-size encode and of streaming a UBO2014-sized layout.

Both run in a fresh subprocess, whose peak resident set size is read with
``resource.getrusage(RUSAGE_SELF).ru_maxrss`` at the end:

* a generated 256 x 256 texel, 81 views x 81 lights BTF (the analytic
  :func:`conftest.analytic_view`, 5.2 GB as float32) encodes to ``.pwt`` with
  the default target (ratio 0.25) within ``ENCODE_RSS_LIMIT`` (4 GiB); measured:
  1.56-1.85 GiB peak RSS in two runs (284-603 s on the shared 2-core machine), 1.62 GiB
  and 127 s after the host algebra moved to Dr.Jit scalar arrays;
* a UBO2014 layout -- 151 views x 151 lights, 64 x 64 texels, DFMF with 4
  components per channel (1.1 GB decompressed as float32) -- decodes every view
  with a peak RSS far below the decompressed size and no growth from view to
  view (it streams: one view, plus the cached SxV factors, at a time); measured:
  145 MiB peak RSS for 1.04 GiB of decoded views (136 MiB after the first view).

Run with ``make test-slow`` (or ``pytest -m slow tests/test_limits.py``).
"""

from __future__ import annotations

import json
import os
import struct
import subprocess
import sys

import numpy as np
import pytest

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
ENCODE_RSS_LIMIT = 4 << 30

pytestmark = pytest.mark.slow


def _run(script, *args, timeout=3600):
    env = dict(os.environ, PYTHONPATH=os.pathsep.join(
        [ROOT, os.path.join(ROOT, "tests"), os.environ.get("PYTHONPATH", "")]))
    r = subprocess.run([sys.executable, "-c", script, *map(str, args)], capture_output=True,
                       text=True, env=env, timeout=timeout)
    assert r.returncode == 0, r.stderr[-3000:]
    return json.loads(r.stdout.strip().splitlines()[-1])


_ENCODE = r"""
import json, os, resource, sys, time
from conftest import analytic_view
from pwt_mitsuba.btf import FunctionBTF
from pwt_mitsuba.directions import Directions
from encoder.pwt_encode import Target, encode_pwt
size, out = int(sys.argv[1]), sys.argv[2]
d = Directions.ubo81()
b = FunctionBTF(lambda i: analytic_view(i, d, d, size, size), d, d, size, size, name="limit")
t = time.perf_counter()
rep = encode_pwt(b, out, target=Target("ratio", 0.25), progress=False)
print(json.dumps({"maxrss": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024,
                  "seconds": time.perf_counter() - t, "bytes": rep["bytes"],
                  "budget": rep["budget_bytes"], "rmse": rep["rmse"]}))
"""


def test_encode_256x256_81x81_within_4_gib(tmp_path):
    out = tmp_path / "limit.pwt"
    r = _run(_ENCODE, 256, out)
    raw = 81 * 81 * 256 * 256 * 3 * 4
    print(f"\n256x256 81x81 encode: peak RSS {r['maxrss'] / 2**30:.2f} GiB "
          f"(BTF {raw / 2**30:.2f} GiB as float32), {r['seconds']:.0f} s, "
          f"{r['bytes']} bytes, RMSE {r['rmse']:.3g}")
    assert r["maxrss"] < ENCODE_RSS_LIMIT
    assert r["bytes"] <= r["budget"] and os.path.getsize(out) == r["bytes"]
    assert r["rmse"] < 0.02        # values ~0.05-0.9: the quarter-PTM budget keeps it close


def _dfmf_151(path, w=64, h=64, k=4, seed=3):
    """Write a DFMF file with the UBO2014 dome (151 x 151) and random smooth factors."""
    from pwt_mitsuba import compute as C
    from pwt_mitsuba.btf import FunctionBTF
    from pwt_mitsuba.directions import Directions
    from pwt_mitsuba.formats.ubo2014 import _header_bytes
    d = Directions.ubo151()
    shell = FunctionBTF(lambda i: C.zeros((151, h, w, 3)), d, d, w, h, name="dome")
    rng = np.random.default_rng(seed)
    rows, cols = 151 * 151, w * h
    u = (0.2 + 0.1 * rng.random((3, rows, k))).astype("<f2")
    v = (0.5 + 0.5 * rng.random((3, cols, k))).astype("<f2")
    with open(path, "wb") as f:
        f.write(_header_bytes(shell, 0, [k] * 3))
        for c in range(3):
            f.write(struct.pack("<BIII", 2, k, rows, cols))
            f.write(np.ones(k, "<f2").tobytes() + u[c].tobytes() + v[c].tobytes())
    return u.astype(np.float64), v.astype(np.float64)


_STREAM = r"""
import json, resource, sys
import drjit as dr
from pwt_mitsuba.formats import open_btf
from pwt_mitsuba import compute as C
def rss():
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024
b = open_btf(sys.argv[1])
probe = {}
t = b.view(0)
after_first = rss()
for i in range(b.n_views):
    t = b.view(i)
    if i in (0, 75, 150):
        probe[i] = [float(x) for x in C.to_numpy(t)[[0, 80, 150], 5, 7, :].ravel()]
print(json.dumps({"maxrss": rss(), "after_first": after_first, "views": b.n_views,
                  "lights": b.n_lights, "shape": list(t.shape), "probe": probe}))
"""


def test_ubo2014_sized_layout_streams_per_view(tmp_path):
    p = tmp_path / "dome.btf"
    u, v = _dfmf_151(p)
    r = _run(_STREAM, p, timeout=1800)
    decompressed = 151 * 151 * 64 * 64 * 3 * 4
    print(f"\nUBO2014 layout 151x151, 64x64: decompressed {decompressed / 2**30:.2f} GiB, "
          f"file {os.path.getsize(p) / 2**20:.2f} MiB, peak RSS {r['maxrss'] / 2**20:.0f} MiB "
          f"(after view 0: {r['after_first'] / 2**20:.0f} MiB)")
    assert (r["views"], r["lights"], r["shape"]) == (151, 151, [151, 64, 64, 3])
    assert r["maxrss"] < decompressed / 3
    assert r["maxrss"] - r["after_first"] < 64 << 20      # no growth from view to view
    xy = 5 * 64 + 7
    for i, got in r["probe"].items():
        i = int(i)
        want = [float(u[c, i * 151 + l] @ v[c, xy]) for l in (0, 80, 150) for c in range(3)]
        assert np.allclose(got, want, rtol=2e-3), (i, got, want)
