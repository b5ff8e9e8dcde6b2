"""UBO2014 .btf: DFMF / FMF files built byte by byte, DFMF writer round trips, bad input.

The byte builders below follow ``shared/reference/btf-formats.md`` directly
(they do not use the writer under test).
"""

import math
import os
import struct
import tracemalloc

import numpy as np
import pytest

from pwt_mitsuba import compute as C
from pwt_mitsuba.btf import FunctionBTF
from pwt_mitsuba.directions import Directions
from pwt_mitsuba.errors import BTFError
from pwt_mitsuba.formats import open_btf, write_btf
from pwt_mitsuba.formats.ubo2014 import write_dfmf
from pwt_mitsuba.progress import Progress

# btflib's YUV -> RGB (reference, colour models), written out independently of the module.
M_YUV = [[1.0, 0.0, 1.13983], [1.0, -0.39465, -0.5806], [1.0, 2.03211, 0.0]]
EPS = 1e-5

# ---------------------------------------------------------------------------
# byte builders (reference layout)
# ---------------------------------------------------------------------------
W, H, NV, NL, K = 3, 2, 2, 3, 2
VIEWS = [(0.0, 0.0), (math.radians(30.0), math.radians(90.0))]
LIGHTS = [(0.0, 0.0), (math.radians(45.0), 0.0), (math.radians(45.0), math.radians(180.0))]
_FMT = {2: "e", 4: "f", 8: "d"}


def scalars(vals, ss):
    vals = list(vals)
    return struct.pack(f"<{len(vals)}{_FMT[ss]}", *vals)


def meta_block(version=4, cosine=1, names=(b"R", b"G", b"B"), xml=b"<btf/>"):
    body = struct.pack("<I", version)
    for s in (b"setup", b"sensor", b"lamp"):
        body += s.ljust(80, b"\0")
    body += struct.pack("<f3f", 12.5, 1.0, 1.0, 1.0)
    if version > 1:
        body += struct.pack("<I", cosine)
    if version > 2:
        body += struct.pack("<I", len(xml)) + xml
    if version > 3:
        body += struct.pack("<I", len(names))
        for n in names:
            body += struct.pack("<I", len(n)) + n
    return struct.pack("<I", 4 + len(body)) + body


def dirs_block(views=VIEWS, lights=LIGHTS, per_view_lights=None):
    b = struct.pack("<I", len(views))
    for v, (t, p) in enumerate(views):
        ls = per_view_lights[v] if per_view_lights else lights
        b += struct.pack("<ffI", t, p, len(ls))
        b += b"".join(struct.pack("<ff", lt, lp) for lt, lp in ls)
    return b


def size_rot(w=W, h=H, rot=True):
    b = struct.pack("<II", w, h)
    if rot:
        ident = [1.0, 0, 0, 0, 1.0, 0, 0, 0, 1.0]
        b += struct.pack("<I", 1) + struct.pack("<9f", *ident)
    return b


def u_dfmf(c, lv):  # U_c[lv, :], multiples of 1/8: exact in half
    return [0.25 * (lv + 1), 0.5 * (c + 1) - 0.125 * lv]


def sxv_dfmf(c, xy):  # SxV_c[xy, :]
    return [1.0 + 0.5 * xy + c, 0.25 * (xy % 3) - 0.5]


def dfmf_channel(c, ss=2, k=K, rows=NV * NL, cols=W * H, u=u_dfmf, sxv=sxv_dfmf):
    b = struct.pack("<BIII", ss, k, rows, cols)
    b += scalars([9.0 - i for i in range(k)], ss)  # S (folded into SxV, ignored)
    b += scalars([x for lv in range(rows) for x in u(c, lv)], ss)
    b += scalars([x for xy in range(cols) for x in sxv(c, xy)], ss)
    return b


def dfmf_bytes(model=0, ss=2, rot=True, version=4, channels=None, max_k=K, **kw):
    sig = b"!DFMF08FCR" if rot else b"!DFMF08FC"
    body = struct.pack("<Ii3f9f", max_k, model, 0, 0, 0, 1, 0, 0, 0, 1, 0, 0, 0, 1)
    chans = channels if channels is not None else [dfmf_channel(c, ss) for c in range(3)]
    return (sig + meta_block(version=version, **kw) + dirs_block() + size_rot(rot=rot)
            + body + b"".join(chans))


def u_fmf(r):  # U[r, :], r = lv * 3 + c
    return [0.125 * (r + 1), 0.25 - 0.0625 * r]


def sxv_fmf(xy):
    return [0.5 + 0.125 * xy, 0.25 * (xy % 2)]


def fmf_bytes(drr=1, header_version=2, ss=2, rot=True, k2=K, hm=(2, 1)):
    sig = b"!FMF12FCER" if rot else b"!FMF12FCE"
    rows, cols = 3 * NV * NL, W * H
    b = struct.pack("<B", header_version)
    if header_version >= 1:
        b += struct.pack("<I", drr)
    if header_version >= 2:
        b += struct.pack("<II", *hm) + struct.pack(f"<{hm[0] * hm[1]}e", *([0.5] * (hm[0] * hm[1])))
    b += struct.pack("<IBIII", K, ss, k2, rows, cols)
    b += scalars([3.0, 1.0], ss)
    b += scalars([x for r in range(rows) for x in u_fmf(r)], ss)
    b += scalars([x for xy in range(cols) for x in sxv_fmf(xy)], ss)
    return sig + meta_block() + dirs_block() + size_rot(rot=rot) + b


def put(tmp_path, data, name="t.btf"):
    p = tmp_path / name
    p.write_bytes(data)
    return str(p)


def expected_channel(c, v, l, x, y):
    lv, xy = v * NL + l, y * W + x
    return sum(a * b for a, b in zip(u_dfmf(c, lv), sxv_dfmf(c, xy)))


def view_np(btf, v):
    return C.to_numpy(btf.view(v)).astype(np.float64)


# ---------------------------------------------------------------------------
# reading files built byte by byte
# ---------------------------------------------------------------------------
@pytest.mark.parametrize("ss", [2, 4, 8])
def test_dfmf_rgb_texels(tmp_path, ss):
    b = open_btf(put(tmp_path, dfmf_bytes(model=0, ss=ss)))
    assert b.format == "ubo2014-dfmf"
    assert (b.width, b.height, b.n_views, b.n_lights) == (W, H, NV, NL)
    assert b.cosine_included is True
    assert b.meta["ppmm"] == 12.5 and b.meta["n_rotations"] == 1
    assert b.view_dirs.theta[1] == pytest.approx(30.0, abs=1e-4)
    assert b.view_dirs.phi[1] == pytest.approx(90.0, abs=1e-4)
    assert b.light_dirs.phi[2] == pytest.approx(180.0, abs=1e-4)
    # by hand: view 1, light 2 -> lv = 5; x = 2, y = 1 -> xy = 5;
    # U_0[5] = (1.5, -0.125), SxV_0[5] = (3.5, 0.0)  ->  R = 5.25
    t1 = view_np(b, 1)
    assert t1[2, 1, 2, 0] == pytest.approx(5.25, abs=1e-6)
    for v in range(NV):
        t = view_np(b, v)
        for l in range(NL):
            for y in range(H):
                for x in range(W):
                    for c in range(3):
                        assert t[l, y, x, c] == pytest.approx(expected_channel(c, v, l, x, y),
                                                              abs=1e-5)


def test_dfmf_rows_are_not_flipped(tmp_path):
    # only texel xy = 1 (x = 1, y = 0: first stored row) is non-zero
    def sxv(c, xy):
        return [1.0, 0.0] if xy == 1 else [0.0, 0.0]
    chans = [dfmf_channel(c, sxv=sxv) for c in range(3)]
    t = view_np(open_btf(put(tmp_path, dfmf_bytes(channels=chans))), 0)
    assert np.all(t[:, 0, 1, :] > 0)
    t[:, 0, 1, :] = 0
    assert np.all(t == 0)


def test_dfmf_yuv_and_log_yuv(tmp_path):
    for model in (1, 11):
        b = open_btf(put(tmp_path, dfmf_bytes(model=model), f"m{model}.btf"))
        assert b.meta["color_model"] == model
        for v in range(NV):
            t = view_np(b, v)
            for l in range(NL):
                for y in range(H):
                    for x in range(W):
                        c0, c1, c2 = (expected_channel(c, v, l, x, y) for c in range(3))
                        if model == 11:
                            yy = math.exp(c0) - EPS
                            c0, c1, c2 = yy, c1 * (yy + EPS), c2 * (yy + EPS)
                        rgb = [M_YUV[r][0] * c0 + M_YUV[r][1] * c1 + M_YUV[r][2] * c2
                               for r in range(3)]
                        for c in range(3):
                            tol = 2e-6 * max(1.0, abs(rgb[c])) + 1e-5
                            assert t[l, y, x, c] == pytest.approx(rgb[c], abs=tol)
        # HDR: log-YUV luminance exp(c0) goes far above 1 and is not clamped
        if model == 11:
            assert float(np.max(view_np(b, 1))) > 100.0


def test_dfmf_without_rotations_and_old_meta(tmp_path):
    b = open_btf(put(tmp_path, dfmf_bytes(rot=False, version=1)))
    assert b.cosine_included is False  # version 1 has no cosine flag
    assert "n_rotations" not in b.meta
    assert view_np(b, 1)[2, 1, 2, 0] == pytest.approx(5.25, abs=1e-6)
    b = open_btf(put(tmp_path, dfmf_bytes(version=2, cosine=0), "c0.btf"))
    assert b.cosine_included is False
    # no "R" in the signature, but the meta size's low byte is 0x52 = "R"
    xml = b"x" * (0x152 - len(meta_block(xml=b"")))
    assert meta_block(xml=xml)[:1] == b"R"
    b = open_btf(put(tmp_path, dfmf_bytes(rot=False, xml=xml), "r.btf"))
    assert b.meta["signature"] == "!DFMF08FC" and b.meta["xml"] == xml.decode()
    assert view_np(b, 1)[2, 1, 2, 0] == pytest.approx(5.25, abs=1e-6)


@pytest.mark.parametrize("drr,hv,rot", [(1, 2, True), (0, 0, False), (1, 1, True)])
def test_fmf_texels(tmp_path, drr, hv, rot):
    b = open_btf(put(tmp_path, fmf_bytes(drr=drr, header_version=hv, rot=rot)))
    assert b.format == "ubo2014-fmf"
    for v in range(NV):
        t = view_np(b, v)
        for l in range(NL):
            for y in range(H):
                for x in range(W):
                    for c in range(3):
                        r, xy = (v * NL + l) * 3 + c, y * W + x
                        val = sum(p * q for p, q in zip(u_fmf(r), sxv_fmf(xy)))
                        if drr:
                            val = math.exp(val) - EPS
                        assert t[l, y, x, c] == pytest.approx(val, rel=2e-6, abs=1e-6)
    # by hand (drr = 0): view 0, light 1, channel 2 -> row 5, U = (0.75, -0.0625);
    # x = 1, y = 1 -> xy = 4, SxV = (1.0, 0.0) -> 0.75
    if not drr:
        assert view_np(b, 0)[1, 1, 1, 2] == pytest.approx(0.75, abs=1e-6)


def test_detected_by_content_not_extension(tmp_path):
    b = open_btf(put(tmp_path, dfmf_bytes(), "renamed.dat"))
    assert b.format == "ubo2014-dfmf"


# ---------------------------------------------------------------------------
# bad input
# ---------------------------------------------------------------------------
def test_bad_signature(tmp_path):
    with pytest.raises(BTFError, match="signature|unrecognised"):
        open_btf(put(tmp_path, b"!DFXF08FCR" + dfmf_bytes()[10:]))
    with pytest.raises(BTFError, match="not supported"):
        open_btf(put(tmp_path, b"!PVF06FCR" + dfmf_bytes()[10:], "p.btf"))


def test_truncated_everywhere(tmp_path):
    data = dfmf_bytes()
    header_len = len(data) - sum(len(dfmf_channel(c)) for c in range(3))
    cuts = [10, 13, 100, 290, header_len - 50, header_len - 3, header_len + 20,
            len(data) // 2, len(data) - 1]
    for cut in cuts:
        p = put(tmp_path, data[:cut], f"cut{cut}.btf")
        with pytest.raises(BTFError, match="truncated|too short|invalid") as e:
            open_btf(p)
        assert p in str(e.value)
    fdata = fmf_bytes()
    for cut in (len(fdata) - 1, len(fdata) - 40, 350):
        with pytest.raises(BTFError):
            open_btf(put(tmp_path, fdata[:cut], f"fcut{cut}.btf"))


def test_trailing_bytes(tmp_path):
    with pytest.raises(BTFError, match="unexpected bytes"):
        open_btf(put(tmp_path, dfmf_bytes() + b"\0\0\0\0"))


def test_light_counts_disagree(tmp_path):
    data = dfmf_bytes()
    bad = (b"!DFMF08FCR" + meta_block()
           + dirs_block(per_view_lights=[LIGHTS, LIGHTS[:2]]) + data[len(b"!DFMF08FCR")
                                                                      + len(meta_block())
                                                                      + len(dirs_block()):])
    with pytest.raises(BTFError, match="light counts must agree"):
        open_btf(put(tmp_path, bad))
    moved = [LIGHTS, [LIGHTS[0], LIGHTS[1], (math.radians(60.0), 1.0)]]
    bad = (b"!DFMF08FCR" + meta_block() + dirs_block(per_view_lights=moved)
           + data[len(b"!DFMF08FCR") + len(meta_block()) + len(dirs_block()):])
    with pytest.raises(BTFError, match="light 2 of view 1"):
        open_btf(put(tmp_path, bad, "moved.btf"))


def test_factor_sizes_disagree(tmp_path):
    chans = [dfmf_channel(0), dfmf_channel(1, rows=NV * NL + 1), dfmf_channel(2)]
    with pytest.raises(BTFError, match="channel 1: U has 7 rows"):
        open_btf(put(tmp_path, dfmf_bytes(channels=chans)))
    chans = [dfmf_channel(0, cols=W * H - 1), dfmf_channel(1), dfmf_channel(2)]
    with pytest.raises(BTFError, match="SxV has 5 rows"):
        open_btf(put(tmp_path, dfmf_bytes(channels=chans), "c.btf"))
    with pytest.raises(BTFError, match="component counts disagree"):
        open_btf(put(tmp_path, fmf_bytes(k2=K + 1), "f.btf"))
    with pytest.raises(BTFError, match="more than the header's maximum"):
        open_btf(put(tmp_path, dfmf_bytes(max_k=1), "m.btf"))
    with pytest.raises(BTFError, match="3 colour channels|channels"):
        open_btf(put(tmp_path, dfmf_bytes(names=(b"L",)), "n.btf"))
    with pytest.raises(BTFError, match="scalar size 3"):
        open_btf(put(tmp_path, dfmf_bytes(channels=[dfmf_channel(0, ss=2)[:0]
                                                    + b"\x03" + dfmf_channel(0)[1:]] * 3),
                     "s.btf"))


def _patch_u32(data, offset, value):
    return data[:offset] + struct.pack("<I", value) + data[offset + 4:]


def test_huge_size_fields_fail_fast_without_allocating(tmp_path):
    data = dfmf_bytes()
    sig, mb, db = 10, len(meta_block()), len(dirs_block())
    body0 = sig + mb + db + len(size_rot()) + 4 + 4 + 12 + 36  # first channel's scalar size
    cases = {
        "meta size": sig,
        "view count": sig + mb,
        "light count": sig + mb + 4 + 8,
        "width": sig + mb + db,
        "rotations": sig + mb + db + 8,
        "components": body0 + 1,
        "xml": sig + 4 + 4 + 240 + 16 + 4,
    }
    fdata = fmf_bytes()
    fbody = 10 + mb + db + len(size_rot())
    for name, off in cases.items():
        for value in (0xFFFFFFFF, 0x40000000):
            p = put(tmp_path, _patch_u32(data, off, value), f"{name.replace(' ', '_')}.btf")
            tracemalloc.start()
            with pytest.raises(BTFError):
                open_btf(p).view(0)
            peak = tracemalloc.get_traced_memory()[1]
            tracemalloc.stop()
            assert peak < 4 << 20, (name, peak)
    for name, off in {"height map": fbody + 1 + 4, "fmf K": fbody + 1 + 4 + 8 + 2 + 4 + 1}.items():
        p = put(tmp_path, _patch_u32(fdata, off, 0xFFFFFFF0), "f.btf")
        tracemalloc.start()
        with pytest.raises(BTFError):
            open_btf(p)
        peak = tracemalloc.get_traced_memory()[1]
        tracemalloc.stop()
        assert peak < 4 << 20, (name, peak)


def test_nan_in_u_and_sxv(tmp_path):
    def u_nan(c, lv):
        return [float("nan"), 1.0] if (c, lv) == (1, 4) else u_dfmf(c, lv)
    chans = [dfmf_channel(c, u=u_nan) for c in range(3)]
    b = open_btf(put(tmp_path, dfmf_bytes(channels=chans)))
    view_np(b, 0)  # view 0 uses rows 0..2: clean
    with pytest.raises(BTFError, match=r"U of channel 1 .*NaN") as e:
        b.view(1)
    assert str(tmp_path) in str(e.value)

    def sxv_inf(c, xy):
        return [float("inf"), 0.0] if xy == 3 else sxv_dfmf(c, xy)
    chans = [dfmf_channel(c, sxv=sxv_inf, ss=4) for c in range(3)]
    b = open_btf(put(tmp_path, dfmf_bytes(channels=chans), "inf.btf"))
    with pytest.raises(BTFError, match="SxV of channel 0 holds NaN or Inf"):
        b.view(0)


@pytest.mark.parametrize("model", [4, 7, 99, -1])
def test_unknown_color_model(tmp_path, model):
    with pytest.raises(BTFError, match=f"colour model {model}.*not supported"):
        open_btf(put(tmp_path, dfmf_bytes(model=model)))


def test_future_fmf_header_version(tmp_path):
    with pytest.raises(BTFError, match="header version 3"):
        open_btf(put(tmp_path, fmf_bytes(header_version=3)))


# ---------------------------------------------------------------------------
# writer
# ---------------------------------------------------------------------------
VD = Directions.from_rings(((0.0, 1, 0.0), (45.0, 2, 0.0)))
LD = Directions.from_rings(((0.0, 1, 0.0), (30.0, 4, 45.0)))
WW, HH = 8, 6
M_ROWS, N_COLS = len(VD) * len(LD), WW * HH


def make_btf(channels, name="gen", cosine=False):
    """channels: array [3, nV*nL, W*H] -> FunctionBTF streaming its views."""
    arr = channels.reshape(3, len(VD), len(LD), HH, WW).transpose(1, 2, 3, 4, 0)
    views = [C.from_numpy(np.ascontiguousarray(arr[v])) for v in range(len(VD))]
    return FunctionBTF(lambda i: views[i], VD, LD, WW, HH, name=name, cosine_included=cosine)


def read_all(path):
    b = open_btf(path)
    out = np.stack([view_np(b, v) for v in range(b.n_views)])  # [nV, nL, H, W, 3]
    return b, out.transpose(4, 0, 1, 2, 3).reshape(3, M_ROWS, N_COLS)


def low_rank(rank, seed=1):
    rng = np.random.default_rng(seed)
    u = rng.uniform(0.2, 1.0, (3, M_ROWS, rank))
    v = rng.uniform(0.0, 2.0, (3, N_COLS, rank))
    return np.einsum("cmk,cnk->cmn", u, v)


@pytest.mark.parametrize("model,k", [("rgb", 2), ("yuv", 6)])
def test_writer_exact_low_rank_roundtrip(tmp_path, model, k):
    a = low_rank(2)  # rank 2 per RGB channel: rank <= 6 in each YUV channel
    p = str(tmp_path / "lr.btf")
    write_btf(make_btf(a, cosine=True), p, components=k, color_model=model)
    b, back = read_all(p)
    assert b.format == "ubo2014-dfmf" and b.meta["signature"] == "!DFMF08FCR"
    assert b.meta["color_model"] == (0 if model == "rgb" else 1)
    assert b.meta["scalar_sizes"] == [2, 2, 2] and b.meta["components"] == [k] * 3
    assert b.cosine_included is True
    assert b.view_dirs.same_as(VD) and b.light_dirs.same_as(LD)
    assert (b.width, b.height) == (WW, HH)
    err = np.max(np.abs(back - a))
    assert err < 2.5e-3 * np.max(np.abs(a)), err  # half precision of U and SxV
    # texel (x=5, y=4) of view 2, light 3 lands where it came from (no flip)
    assert view_np(b, 2)[3, 4, 5, 1] == pytest.approx(a[1, 2 * len(LD) + 3, 4 * WW + 5],
                                                      rel=5e-3)


def test_writer_float32_is_exact_for_low_rank(tmp_path):
    a = low_rank(3, seed=4)
    p = str(tmp_path / "f32.btf")
    write_dfmf(make_btf(a), p, components=3, color_model=0, dtype="float32", progress=False)
    b, back = read_all(p)
    assert b.meta["scalar_sizes"] == [4, 4, 4]
    assert np.max(np.abs(back - a)) < 2e-5 * np.max(np.abs(a))


def test_writer_error_decreases_with_k_and_is_near_optimal(tmp_path):
    rng = np.random.default_rng(7)
    a = rng.uniform(0.0, 1.0, (3, M_ROWS, N_COLS))
    errs = []
    for k in (1, 2, 4, 8, M_ROWS):
        p = str(tmp_path / f"k{k}.btf")
        write_dfmf(make_btf(a), p, components=k, color_model="rgb", dtype="float32",
                   progress=False)
        _, back = read_all(p)
        err = math.sqrt(np.mean((back - a) ** 2))
        s = np.linalg.svd(a, compute_uv=False)  # [3, M_ROWS]
        best = math.sqrt(np.sum(s[:, k:] ** 2) / a.size)
        assert err <= 1.03 * best + 1e-5, (k, err, best)
        errs.append(err)
    assert all(e1 > e2 for e1, e2 in zip(errs, errs[1:])), errs
    assert errs[-1] < 1e-5  # K = rank: exact up to float32


def test_writer_per_channel_components_and_progress(tmp_path):
    a = low_rank(2, seed=9)
    prog = Progress(1, "x", enabled=False)
    p = str(tmp_path / "pc.btf")
    write_dfmf(make_btf(a), p, components=(4, 2, 1), power_iterations=1, progress=prog)
    assert prog.total == 4 * len(VD) and prog.done == prog.total
    b = open_btf(p)
    assert b.meta["components"] == [4, 2, 1]
    assert os.path.getsize(p) == len(open(p, "rb").read())
    calls = []
    write_dfmf(make_btf(a), str(tmp_path / "cb.btf"), components=2, power_iterations=0,
               progress=lambda: calls.append(1))
    assert len(calls) == 2 * len(VD)


def test_writer_bad_options_and_no_partial_output(tmp_path):
    a = low_rank(1)
    p = tmp_path / "o.btf"
    with pytest.raises(BTFError, match="color_model"):
        write_dfmf(make_btf(a), str(p), color_model=11, progress=False)
    with pytest.raises(BTFError, match="dtype"):
        write_dfmf(make_btf(a), str(p), dtype="int8", progress=False)
    with pytest.raises(BTFError, match="components"):
        write_dfmf(make_btf(a), str(p), components=0, progress=False)
    with pytest.raises(BTFError, match="float16 range"):
        write_dfmf(make_btf(a * 1e7), str(p), components=1, progress=False)
    src = make_btf(a)
    bad = FunctionBTF(lambda i: src.view(i) if i < 2 else C.full((len(LD), HH, WW, 3), float("nan")),
                      VD, LD, WW, HH)
    with pytest.raises(BTFError, match="NaN"):
        write_dfmf(bad, str(p), components=1, progress=False)
    assert os.listdir(tmp_path) == []
    with pytest.raises(BTFError, match="does not exist"):
        write_dfmf(src, str(tmp_path / "no" / "o.btf"), progress=False)


def test_dfmf_converts_to_rawbtf_and_never_overwrites_its_input(tmp_path):
    src = put(tmp_path, dfmf_bytes(model=11))
    b = open_btf(src)
    raw = str(tmp_path / "t.rbtf")
    write_btf(b, raw, dtype="float32")
    r = open_btf(raw)
    assert r.meta["color_model"] == 11 and r.cosine_included is True
    for v in range(NV):
        assert np.array_equal(view_np(r, v), view_np(b, v))
    before = open(src, "rb").read()
    with pytest.raises(BTFError, match="overwrite the input"):
        write_btf(b, src, components=2, progress=False)
    assert open(src, "rb").read() == before
