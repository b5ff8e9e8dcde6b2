"""The raw-BTF container (pwt_mitsuba/formats/rawbtf.py): round trips, range, corruption."""

from __future__ import annotations

import json
import os
import re
import struct
import zlib

import pytest

from conftest import make_btf, max_abs_diff
from pwt_mitsuba import compute as C
from pwt_mitsuba.btf import FunctionBTF
from pwt_mitsuba.directions import Directions
from pwt_mitsuba.errors import BTFError
from pwt_mitsuba.formats import open_btf, write_btf
from pwt_mitsuba.formats import rawbtf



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
