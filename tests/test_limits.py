"""Limits (pwt_mitsuba/limits.py): the checks every reader and both BSDFs run before they
allocate what a header claims (fast), and peak memory of a full-size encode and of streaming
a UBO2014-sized layout (slow, marked one by one).

The slow ones run in a fresh subprocess, whose peak resident set size is read with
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

Run the slow ones with ``make test-slow`` (or ``pytest -m slow tests/test_limits.py``).
"""

from __future__ import annotations

import json
import lzma
import os
import re
import struct
import subprocess
import sys
import time
import zlib

import numpy as np
import pytest

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
ENCODE_RSS_LIMIT = 4 << 30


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
from encoder.pwt import Target, encode_pwt
size, out = int(sys.argv[1]), sys.argv[2]
d = Directions.ubo81()
b = FunctionBTF(lambda i: analytic_view(i, d, d, size, size), d, d, size, size, name="limit")
t = time.perf_counter()
rep = encode_pwt(b, out, target=Target("ratio", 0.25), progress=False)
print(json.dumps({"maxrss": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024,
                  "seconds": time.perf_counter() - t, "bytes": rep["bytes"],
                  "budget": rep["budget_bytes"], "rmse": rep["rmse"]}))
"""


@pytest.mark.slow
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
    from pwt_mitsuba.formats.dfmf_writer import dfmf_header_bytes
    d = Directions.ubo151()
    shell = FunctionBTF(lambda i: C.zeros((151, h, w, 3)), d, d, w, h, name="dome")
    rng = np.random.default_rng(seed)
    rows, cols = 151 * 151, w * h
    u = (0.2 + 0.1 * rng.random((3, rows, k))).astype("<f2")
    v = (0.5 + 0.5 * rng.random((3, cols, k))).astype("<f2")
    with open(path, "wb") as f:
        f.write(dfmf_header_bytes(shell, 0, [k] * 3))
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


@pytest.mark.slow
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


_REAL_SIZE = r"""
import json, resource, sys, time
import mitsuba as mi
from pwt_mitsuba.variants import default_variant
mi.set_variant(default_variant())
import pwt_mitsuba
pwt_mitsuba.register()
stage, src, out = sys.argv[1], sys.argv[2], sys.argv[3]
t = time.perf_counter()
if stage == "encode":
    from encoder import open_btf
    from encoder.pwt import Target, encode_pwt
    rep = encode_pwt(open_btf(src), out, target=Target("ratio", 0.25), progress=False)
    info = {"bytes": rep["bytes"], "budget": rep["budget_bytes"], "rmse": rep["rmse"]}
else:
    b = mi.load_dict({"type": stage, "filename": src})
    info = {"texture_bytes": b.texture_bytes()}
info.update(maxrss=resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024,
            seconds=time.perf_counter() - t)
print(json.dumps(info))
"""


@pytest.mark.slow
def test_real_size_dfmf_encodes_within_6_gib_and_loads_within_4_gib(tmp_path):
    """The UBO2014 size end to end: a 400 x 400 texel, 151 x 151 direction DFMF (11 G values
    decompressed) encodes at the default budget within 6 GiB peak RSS, and both BSDFs load
    it (``btf`` from the factors, ``pwt`` the encoded file) within 4 GiB each."""
    src, out = tmp_path / "real.btf", tmp_path / "real.pwt"
    _dfmf_151(src, w=400, h=400, k=4)
    enc = _run(_REAL_SIZE, "encode", src, out, timeout=5400)
    print(f"\n400x400 151x151 encode: peak RSS {enc['maxrss'] / 2**30:.2f} GiB, "
          f"{enc['seconds']:.0f} s, {enc['bytes']} bytes (budget {enc['budget']})")
    assert enc["maxrss"] < 6 << 30
    assert enc["bytes"] <= enc["budget"] and os.path.getsize(out) == enc["bytes"]
    for stage, path in (("btf", src), ("pwt", out)):
        r = _run(_REAL_SIZE, stage, path, "-", timeout=1800)
        print(f"{stage} BSDF load: peak RSS {r['maxrss'] / 2**30:.2f} GiB, {r['seconds']:.0f} s,"
              f" {r['texture_bytes']} render bytes")
        assert r["maxrss"] < 4 << 30


# -- fast: the checks themselves ----------------------------------------------------------------
from pwt_mitsuba import limits as L            # noqa: E402
from pwt_mitsuba.errors import BTFError       # noqa: E402


def test_check_alloc_names_the_field_and_the_bytes():
    assert L.check_alloc("a.pwt", "view 0", L.MAX_VIEW_BYTES) == L.MAX_VIEW_BYTES
    with pytest.raises(BTFError, match=rf"^a\.pwt: view 0 needs {L.MAX_VIEW_BYTES + 1} bytes "
                                       rf"\(512 MiB\), more than the {L.MAX_VIEW_BYTES} bytes "
                                       rf"\(512 MiB\) allowed$"):
        L.check_alloc("a.pwt", "view 0", L.MAX_VIEW_BYTES + 1)
    with pytest.raises(BTFError, match=r"^a\.pwt: block gives a negative size \(-4 bytes\)$"):
        L.check_alloc("a.pwt", "block", -4)
    assert L.check_alloc("a.pwt", "x", 100, limit=100) == 100
    with pytest.raises(BTFError, match=r"101 bytes \(101 B\), more than the 100 bytes"):
        L.check_alloc("a.pwt", "x", 101, limit=100)


def test_check_elements_and_check_int():
    assert L.check_elements("a.btf", "plane", L.MAX_ELEMENTS) == L.MAX_ELEMENTS
    with pytest.raises(BTFError, match=r"^a\.btf: plane has 4294967296 values, more than the "
                                       r"2\^32 values one array can hold$"):
        L.check_elements("a.btf", "plane", 1 << 32)
    assert L.check_int("a.pwt", "depth", 3, 0, 8) == 3
    for bad, kind in ((True, "bool"), (3.0, "float"), ("3", "str"), (None, "NoneType")):
        with pytest.raises(BTFError, match=rf"^a\.pwt: header is malformed: field depth must "
                                           rf"be an integer, not {kind}"):
            L.check_int("a.pwt", "depth", bad, 0, 8)
    with pytest.raises(BTFError, match=r"^a\.pwt: header field depth 9 is out of range \[0, 8\]$"):
        L.check_int("a.pwt", "depth", 9, 0, 8)
    with pytest.raises(BTFError, match=r"header field components -3 is out of range >= 1$"):
        L.check_int("a.pwt", "components", -3, 1)
    assert L.check_directions("a.pwt", "lights", L.MAX_DIRECTIONS) == L.MAX_DIRECTIONS
    with pytest.raises(BTFError, match=rf"^a\.pwt: lights: {L.MAX_DIRECTIONS + 1} directions, "
                                       rf"more than the {L.MAX_DIRECTIONS}"):
        L.check_directions("a.pwt", "lights", L.MAX_DIRECTIONS + 1)


def _zeros_zlib(n):
    z = zlib.compressobj(9)
    return b"".join([z.compress(b"\0" * (1 << 20)) for _ in range(n >> 20)] + [z.flush()])


def _bounded_peak(fn):
    """Python allocation peak (bytes) of ``fn()`` and its exception."""
    import tracemalloc
    tracemalloc.start()
    try:
        fn()
    except BTFError as e:
        err = e
    else:
        err = None
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    return peak, err


def test_zlib_bounded_bomb_exact_size_and_trailing_bytes():
    bomb = _zeros_zlib(64 << 20)                       # 64 KiB that expand to 64 MiB
    assert len(bomb) < 1 << 17
    t = time.perf_counter()
    peak, err = _bounded_peak(lambda: L.zlib_bounded("h.pwt", "header", bomb, 1000))
    assert time.perf_counter() - t < 1.0 and peak < 1 << 20
    assert re.match(r"^h\.pwt: header expands to more than 1000 bytes \(the size its header "
                    r"implies\)$", str(err)), err
    peak, err = _bounded_peak(lambda: L.zlib_bounded("h.pwt", "header", bomb, limit=1 << 16))
    assert peak < 1 << 20 and "expands to more than 65536 bytes (64 KiB, the limit)" in str(err)
    data = b"x" * 1000
    z = zlib.compress(data)
    assert L.zlib_bounded("h.pwt", "header", z, 1000) == data          # exact size: fine
    assert L.zlib_bounded("h.pwt", "header", z) == data                # within the limit
    with pytest.raises(BTFError, match=r"^h\.pwt: header has 3 bytes after its compressed stream$"):
        L.zlib_bounded("h.pwt", "header", z + b"abc", 1000)
    with pytest.raises(BTFError, match=r"header expands to 1000 bytes, expected 1001$"):
        L.zlib_bounded("h.pwt", "header", z, 1001)
    with pytest.raises(BTFError, match=r"header is truncated"):
        L.zlib_bounded("h.pwt", "header", z[:-6], 1000)
    with pytest.raises(BTFError, match=r"^h\.pwt: header cannot be decompressed"):
        L.zlib_bounded("h.pwt", "header", b"not zlib at all", 1000)


def test_lzma_bounded_bomb_exact_size_and_trailing_bytes():
    raw = dict(format=lzma.FORMAT_RAW, filters=[{"id": lzma.FILTER_LZMA2, "preset": 1}])
    bomb = lzma.compress(b"\0" * (64 << 20), **raw)
    assert len(bomb) < 1 << 16
    t = time.perf_counter()
    peak, err = _bounded_peak(lambda: L.lzma_bounded("v.pwt", "view 0 block", bomb, 4096, **raw))
    assert time.perf_counter() - t < 1.0 and peak < 4 << 20      # the LZMA2 dictionary: 1 MiB
    assert re.match(r"^v\.pwt: view 0 block expands to more than 4096 bytes, the most its "
                    r"header allows$", str(err)), err
    data = bytes(range(256)) * 16
    for kw in (raw, {}):                                   # raw LZMA2 and .xz
        z = lzma.compress(data, **kw)
        assert L.lzma_bounded("v.pwt", "block", z, len(data), **kw) == data    # exact size
        with pytest.raises(BTFError, match=r"^v\.pwt: block expands to more than 4095 bytes"):
            L.lzma_bounded("v.pwt", "block", z, len(data) - 1, **kw)
        with pytest.raises(BTFError, match=r"block is truncated"):
            L.lzma_bounded("v.pwt", "block", z[:len(z) // 2], len(data), **kw)
    xz = lzma.compress(data)
    with pytest.raises(BTFError, match=r"^v\.pwt: block has 5 bytes after its compressed stream$"):
        L.lzma_bounded("v.pwt", "block", xz + b"trail", len(data))
    with pytest.raises(BTFError, match=r"^v\.pwt: block cannot be decompressed"):
        L.lzma_bounded("v.pwt", "block", b"garbage garbage", len(data))


def test_load_json_depth_size_and_malformed():
    ok = b"[" * L.MAX_JSON_DEPTH + b"]" * L.MAX_JSON_DEPTH
    assert L.json_depth(L.load_json("h.rbtf", "header", ok)) == L.MAX_JSON_DEPTH
    deep = b"[" * (L.MAX_JSON_DEPTH + 1) + b"]" * (L.MAX_JSON_DEPTH + 1)
    msg = rf"^h\.rbtf: header is nested more than {L.MAX_JSON_DEPTH} levels deep$"
    with pytest.raises(BTFError, match=msg):
        L.load_json("h.rbtf", "header", deep)
    with pytest.raises(BTFError, match=msg):                  # no RecursionError either
        L.load_json("h.rbtf", "header", b'{"a": ' + b"[" * 100_000 + b"]" * 100_000 + b"}")
    with pytest.raises(BTFError, match=r"^h\.rbtf: header is 11 bytes, more than the 10 "
                                       r"\(10 B\) allowed$"):
        L.load_json("h.rbtf", "header", b'{"a": 1234}', limit=10)
    for bad in (b'{"a": ', b"\xff\xfe{}"):
        with pytest.raises(BTFError, match=r"^h\.rbtf: header is malformed"):
            L.load_json("h.rbtf", "header", bad)
    assert L.json_depth({"a": [1, {"b": []}]}) == 4 and L.json_depth(5) == 0


def test_check_regular_file(tmp_path):
    f = tmp_path / "a.rbtf"
    f.write_bytes(b"x" * 7)
    assert L.check_regular_file(str(f)).st_size == 7
    fifo = str(tmp_path / "fifo.rbtf")
    os.mkfifo(fifo)
    t = time.perf_counter()
    with pytest.raises(BTFError, match=rf"^{re.escape(fifo)}: is not a regular file"):
        L.check_regular_file(fifo)                   # never opened: would block
    assert time.perf_counter() - t < 1.0
    with pytest.raises(BTFError, match=r"^shown\.png: member: is not a regular file"):
        L.check_regular_file(str(tmp_path), "member", report="shown.png")
    with pytest.raises(BTFError, match=r"^.*missing\.rbtf: cannot open: No such file"):
        L.check_regular_file(str(tmp_path / "missing.rbtf"))


def test_check_store_and_available_bytes():
    assert L.available_bytes() is None or L.available_bytes() > 0
    L.check_store("f.pwt", 16, [4])
    with pytest.raises(BTFError, match=r"^f\.pwt: the render data needs an array of 4294967296 "
                                       r"elements, more than Dr\.Jit's limit of 2\^32 - 1 per "
                                       r"array \(32 GiB \(34359738368 bytes\) in all\)$"):
        L.check_store("f.pwt", 8 << 32, [1 << 32])
    with pytest.raises(BTFError, match=r"^f\.pwt: the render data needs .*4611686018427387904 "
                                       r"bytes\), but only .* of memory is available; do X$"):
        L.check_store("f.pwt", 1 << 62, [16], remedy="do X")
    assert L.format_bytes(1000) == "1000 bytes" and L.format_bytes(1536) == "1.5 KiB (1536 bytes)"


def test_available_bytes_follows_the_address_space_limit():
    """Under RLIMIT_AS the answer is at most what the limit leaves."""
    code = ("import resource\n"
            "from pwt_mitsuba import limits\n"
            "vm = int(open('/proc/self/statm').read().split()[0]) * resource.getpagesize()\n"
            "resource.setrlimit(resource.RLIMIT_AS, (vm + (256 << 20),) * 2)\n"
            "print(limits.available_bytes())\n")
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([ROOT, os.environ.get("PYTHONPATH", "")]))
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env,
                       timeout=60)
    assert r.returncode == 0, r.stderr[-2000:]
    assert 0 < int(r.stdout) <= 256 << 20
