"""The BTF model, direction sets, the raw-BTF container, pwt-info / pwt-convert
(safe outputs: tests/test_atomic.py)."""

from __future__ import annotations

import json
import math
import os
import re
import struct
import zlib

import drjit as dr
import pytest

from conftest import make_btf
from pwt_mitsuba import compute as C
from pwt_mitsuba.btf import FunctionBTF
from pwt_mitsuba.directions import Directions, from_paraboloid, paraboloid
from pwt_mitsuba.errors import BTFError
from pwt_mitsuba.formats import open_btf, write_btf
from pwt_mitsuba.formats import rawbtf


def max_abs_diff(a, b):
    return float(dr.max(dr.abs(a.array - b.array), axis=None)[0])


# -- directions -------------------------------------------------------------------------------
def test_ubo_direction_sets():
    d81, d151 = Directions.ubo81(), Directions.ubo151()
    assert len(d81) == 81 and len(d151) == 151
    assert d81.theta[:8] == (0, 15, 15, 15, 15, 15, 15, 30)
    assert d81.phi[1:7] == (0, 60, 120, 180, 240, 300)
    assert d81.theta[-1] == 75 and d81.phi[-1] == 345
    # UBO2014 ring offsets: theta 11 ring starts at 15 deg, theta 52.5 at 7.5 deg
    assert d151.theta[1] == 11.0 and d151.phi[1] == 15.0
    i = d151.theta.index(52.5)
    assert d151.phi[i] == 7.5 and d151.phi[i + 1] == 27.5


def test_vectors_and_paraboloid_roundtrip():
    d = Directions.ubo81()
    for (x, y, z), (t, p) in zip(d.xyz(), zip(d.theta, d.phi)):
        assert math.isclose(x * x + y * y + z * z, 1.0, rel_tol=1e-12)
        u, v = paraboloid(x, y, z)
        assert math.isclose(math.hypot(u, v), math.tan(math.radians(t) / 2), abs_tol=1e-12)
        x2, y2, z2 = from_paraboloid(u, v)
        assert max(abs(x - x2), abs(y - y2), abs(z - z2)) < 1e-12
    vec = d.vectors
    assert vec.shape == (81, 3)
    assert abs(float(vec.array[3 * 5 + 2]) - math.cos(math.radians(15))) < 1e-6


def test_direction_lookup_and_validation(tmp_path):
    d = Directions.ubo81()
    assert d.index_of(45, 40) == d.theta.index(45) + 2
    assert d.index_of(0, 123) == 0            # phi meaningless at the pole
    assert d.index_of(50, 0) == -1
    with pytest.raises(BTFError, match="theta"):
        Directions((0.0, 95.0), (0.0, 0.0))
    with pytest.raises(BTFError, match="thetas"):
        Directions((0.0, 10.0), (0.0,))
    with pytest.raises(BTFError, match="not finite"):
        Directions((float("nan"),), (0.0,))
    p = tmp_path / "dirs.json"
    p.write_text(json.dumps({"theta": [0, 30], "phi": [0, 90]}))
    assert Directions.named(str(p)).theta == (0.0, 30.0)
    p.write_text("{not json")
    with pytest.raises(BTFError, match="dirs.json"):
        Directions.named(str(p))


# -- model --------------------------------------------------------------------------------------
def test_model_validates_views():
    d = Directions.from_rings(((0.0, 1, 0.0), (45.0, 2, 0.0)))
    bad_shape = FunctionBTF(lambda i: C.zeros((3, 2, 2, 1)), d, d, 2, 2)
    with pytest.raises(BTFError, match="shape"):
        bad_shape.view(0)
    nan = FunctionBTF(lambda i: C.full((3, 2, 2, 3), float("nan")), d, d, 2, 2)
    with pytest.raises(BTFError, match="NaN"):
        nan.view(1)
    with pytest.raises(IndexError):
        nan.view(3)


# -- raw-BTF container ----------------------------------------------------------------------------
@pytest.mark.parametrize("dtype,tol", [("float16", 1e-3), ("float32", 0.0)])
def test_rawbtf_roundtrip(tmp_path, dtype, tol):
    b = make_btf(width=7, height=5)
    p = tmp_path / "a.rbtf"
    write_btf(b, str(p), dtype=dtype)
    r = open_btf(str(p))
    assert r.format == "rawbtf"
    assert (r.width, r.height, r.n_views, r.n_lights) == (7, 5, 9, 9)
    assert r.view_dirs.same_as(b.view_dirs) and r.light_dirs.same_as(b.light_dirs)
    for i in range(b.n_views):
        ref = b.view(i)
        got = r.view(i)
        err = max_abs_diff(ref, got)
        # half precision: relative 2^-11 of values below 1
        assert err <= tol, (i, err)
    # the row orientation survives: the texel (x=1, y=0) differs from (x=0, y=1)
    v0 = r.view(0)
    assert abs(float(v0.array[3 * 1]) - float(b.view(0).array[3 * 1])) <= max(tol, 1e-7)


def test_rawbtf_half_range_and_float32(tmp_path):
    d = Directions.from_rings(((0.0, 1, 0.0),))
    hdr = FunctionBTF(lambda i: C.full((1, 1, 2, 3), 1.0e6), d, d, 2, 1)
    with pytest.raises(BTFError, match="float16 range"):
        write_btf(hdr, str(tmp_path / "h.rbtf"))
    assert not os.listdir(tmp_path)                 # nothing partial left
    write_btf(hdr, str(tmp_path / "h.rbtf"), dtype="float32")
    assert float(open_btf(str(tmp_path / "h.rbtf")).view(0).array[0]) == 1.0e6


def _valid_file(tmp_path):
    p = tmp_path / "v.rbtf"
    write_btf(make_btf(width=4, height=3), str(p))
    return p, p.read_bytes()


def test_rawbtf_bad_signature(tmp_path):
    p, data = _valid_file(tmp_path)
    p.write_bytes(b"XXXXXXXX" + data[8:])
    with pytest.raises(BTFError, match="unrecognised"):
        open_btf(str(p))
    with pytest.raises(BTFError, match="signature"):
        rawbtf.open_rawbtf(str(p))


def test_rawbtf_future_version(tmp_path):
    p, data = _valid_file(tmp_path)
    p.write_bytes(data[:8] + struct.pack("<I", 99) + data[12:])
    with pytest.raises(BTFError, match="version 99 is newer"):
        open_btf(str(p))


@pytest.mark.parametrize("cut", [10, 40, 200, -10])
def test_rawbtf_truncated(tmp_path, cut):
    p, data = _valid_file(tmp_path)
    p.write_bytes(data[:cut])
    with pytest.raises(BTFError, match=str(p.name)):
        b = open_btf(str(p))
        for i in range(b.n_views):
            b.view(i)


def test_rawbtf_bitflips_detected(tmp_path):
    p, data = _valid_file(tmp_path)
    hlen = struct.unpack_from("<I", data, 12)[0]
    for pos, what in ((16 + 5, "header checksum"), (len(data) - 3, "checksum")):
        bad = bytearray(data)
        bad[pos] ^= 0x40
        p.write_bytes(bytes(bad))
        with pytest.raises(BTFError, match=what):
            b = open_btf(str(p))
            for i in range(b.n_views):
                b.view(i)
    assert hlen > 0


def test_rawbtf_huge_count_is_refused_quickly(tmp_path):
    # a header claiming 2 * 10^6 views is refused from its length field alone (before it is
    # read or parsed), one claiming 10^5 from its direction count: neither allocates per view
    from pwt_mitsuba.limits import MAX_DIRECTIONS, MAX_HEADER_BYTES
    p, data = _valid_file(tmp_path)
    hlen = struct.unpack_from("<I", data, 12)[0]
    h = json.loads(data[16:16 + hlen])
    for n in (2_000_000, 100_000):
        h["view_dirs"] = {"theta": [10.0] * n, "phi": [0.0] * n}
        hb = json.dumps(h).encode()
        p.write_bytes(data[:12] + struct.pack("<I", len(hb)) + hb
                      + struct.pack("<I", zlib.crc32(hb)) + data[16 + hlen + 4:])
        if len(hb) > MAX_HEADER_BYTES:
            msg = (rf"^{re.escape(str(p))}: header length field {len(hb)} is more than the "
                   rf"{MAX_HEADER_BYTES} bytes a header may have")
        else:
            msg = rf"^{re.escape(str(p))}: .*{n} directions, more than the {MAX_DIRECTIONS}"
        with pytest.raises(BTFError, match=msg):
            open_btf(str(p))


def test_open_missing_and_empty(tmp_path):
    with pytest.raises(BTFError, match="no such file"):
        open_btf(str(tmp_path / "missing.rbtf"))
    (tmp_path / "empty.btf").write_bytes(b"")
    with pytest.raises(BTFError, match="empty"):
        open_btf(str(tmp_path / "empty.btf"))


def test_fifo_given_as_the_btf_is_refused_without_blocking(tmp_path):
    """A FIFO named as the input (``open_btf`` and ``pwt-info``): refused from its file
    type, never opened (opening it would wait for a writer forever).  Run in a child
    with a timeout, so a regression fails instead of hanging the suite."""
    import subprocess
    import sys
    import time
    fifo = str(tmp_path / "pipe.rbtf")
    os.mkfifo(fifo)
    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([root, os.environ.get("PYTHONPATH", "")]))
    msg = f"{fifo}: is not a regular file (a FIFO, device, socket or folder); refusing to read it"
    for code, rc, stream in (
            ("from pwt_mitsuba.formats import open_btf\n"
             "from pwt_mitsuba.errors import BTFError\n"
             "try:\n    open_btf(sys.argv[1])\nexcept BTFError as e:\n    print(e)\n", 0, "out"),
            ("from encoder.cli.info import main\nsys.exit(main(sys.argv[1:]))\n", 2, "err")):
        t = time.perf_counter()
        r = subprocess.run([sys.executable, "-c", "import sys\n" + code, fifo], env=env,
                           capture_output=True, text=True, timeout=60)
        assert time.perf_counter() - t < 30
        assert r.returncode == rc, r.stderr[-2000:]
        text = r.stdout if stream == "out" else r.stderr
        assert text == (msg if stream == "out" else f"error: {msg}") + "\n", text


# -- tools --------------------------------------------------------------------------------------
def test_info_and_convert_cli(tmp_path, capsys):
    from encoder.cli import convert, info
    src = tmp_path / "a.rbtf"
    write_btf(make_btf(width=5, height=3), str(src), dtype="float32")
    with pytest.raises(SystemExit) as e:
        info.main([str(src), "--json"])
    assert e.value.code == 0
    s = json.loads(capsys.readouterr().out)
    assert s["format"] == "rawbtf"
    assert (s["width"], s["height"], s["n_views"], s["n_lights"]) == (5, 3, 9, 9)
    assert s["bytes"] == os.path.getsize(src)
    lo, hi = s["value_range"]
    assert 0.15 - 1e-6 <= lo < 0.2 and 1.0 < hi <= 1.33 + 1e-6   # analytic bounds of make_btf
    dst = tmp_path / "b.rbtf"
    with pytest.raises(SystemExit) as e:
        convert.main([str(src), "-o", str(dst), "--dtype", "float16", "-q"])
    assert e.value.code == 0
    a, b = open_btf(str(src)), open_btf(str(dst))
    assert b.meta == a.meta and max_abs_diff(a.view(3), b.view(3)) < 1e-3
    # a bad input gives one clear line and exit status 2
    (tmp_path / "bad.rbtf").write_bytes(b"PWTRBTF\x00garbage")
    with pytest.raises(SystemExit) as e:
        info.main([str(tmp_path / "bad.rbtf")])
    assert e.value.code == 2
    err = capsys.readouterr().err
    assert "bad.rbtf" in err and "Traceback" not in err


@pytest.mark.parametrize("ext,opts", [(".rbtf", {}), (".zip", {"image_format": "png"}),
                                      ("", {}), (".btf", {"components": 4}), (".pwt", None)])
def test_info_on_every_format(tmp_path, capsys, ext, opts):
    """``pwt-info --json`` on each format reports the same sizes and its own format name."""
    from encoder.cli import info
    b = make_btf(width=4, height=4)
    path = str(tmp_path / f"x{ext}" if ext else tmp_path / "folder")
    if opts is None:
        from encoder.ptm import encode_ptm
        encode_ptm(b, path, progress=False)
    else:
        write_btf(b, path, **opts)
    with pytest.raises(SystemExit) as e:
        info.main([path, "--json"])
    assert e.value.code == 0
    s = json.loads(capsys.readouterr().out)
    want = {".rbtf": "rawbtf", ".zip": "ubo2003-zip", "": "image-folder", ".btf": "ubo2014-dfmf",
            ".pwt": "pwt"}[ext]
    assert s["format"] == want
    assert (s["width"], s["height"], s["n_views"], s["n_lights"]) == (4, 4, 9, 9)
    assert s["bytes"] > 0 and s["value_range"][1] > s["value_range"][0] >= -0.05
