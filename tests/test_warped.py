"""encoder.synth.warped: non-periodic real-size test captures from a DFMF tile (and pwt-convert --size)."""

import lzma
import math
import os

import drjit as dr
import numpy as np
import pytest

from conftest import cli
from pwt_mitsuba import compute as C
from pwt_mitsuba.btf import FunctionBTF
from pwt_mitsuba.directions import Directions
from pwt_mitsuba.errors import BTFError
from pwt_mitsuba.formats import open_btf, write_btf
from pwt_mitsuba.formats.ubo2014 import UBO2014BTF
from encoder.synth.tiled import tile_dfmf
from encoder.synth.warped import Warp, warp_dfmf

TW, TH = 8, 6                      # the source tile
IDENTITY = dict(strength=0.0, rotation=0.0, scale=1.0, offset=(0.0, 0.0))


def _textured(nv=3):
    """A small BTF with smooth texel-varying colours (a rank-few SVD keeps them)."""
    d = Directions.from_rings(((0.0, 1, 0.0), (45.0, 4, 0.0)))
    views = Directions(d.theta[:nv], d.phi[:nv])
    nl = len(d)

    def view(i):
        p = dr.arange(C.UInt32, nl * TH * TW * 3)
        c = C.Float(p % 3)
        x = C.Float((p // 3) % TW)
        y = C.Float((p // (3 * TW)) % TH)
        l_ = C.Float(p // (3 * TW * TH))
        tex = 0.5 + 0.3 * dr.sin(2 * math.pi * x / TW + c) * dr.cos(2 * math.pi * y / TH)
        v = tex * (0.6 + 0.1 * l_ + 0.05 * i) + 0.02 * c
        return C.TensorXf(v, shape=(nl, TH, TW, 3))

    return FunctionBTF(view, views, d, TW, TH)


@pytest.fixture(scope="module", params=[1, 0], ids=["yuv", "rgb"])
def tile(request, tmp_path_factory):
    path = str(tmp_path_factory.mktemp("warp") / f"tile{request.param}.btf")
    write_btf(_textured(), path, components=4, color_model=request.param, progress=False)
    return path


def _texel_rows(path):
    """[texels, sum of K] float32: each texel's SxV rows of the three channels."""
    with UBO2014BTF(path) as b:
        return np.concatenate([C.to_numpy(sxv) for _, sxv in b.factors()["factors"]], axis=1)


def _sxv_bytes(path):
    with UBO2014BTF(path) as b:
        out = []
        for f in b._factors:
            b._fh.seek(f["sxv"])
            out.append(b._fh.read(f["cols"] * f["k"] * f["ss"]))
    return b"".join(out)


def test_identity_warp_is_the_tiled_file(tile, tmp_path):
    """strength 0, no rotation, scale 1, offset 0: exactly tile_dfmf's bytes, values = source."""
    tiled, warped = str(tmp_path / "t.btf"), str(tmp_path / "w.btf")
    tile_dfmf(tile, tiled, 19, 13)
    used = warp_dfmf(tile, warped, 19, 13, seed=5, **IDENTITY)
    assert used["strength"] == 0.0 and used["rotation"] == 0.0
    assert open(tiled, "rb").read() == open(warped, "rb").read()
    with open_btf(tile) as s, open_btf(warped) as w:
        for v in range(s.n_views):
            a, b = C.to_numpy(s.view(v)), C.to_numpy(w.view(v))
            rep = np.tile(a, (1, 3, 3, 1))[:, :13, :19]
            assert np.array_equal(rep, b)


def test_rows_distinct_and_not_periodic(tile, tmp_path):
    out = str(tmp_path / "w.btf")
    warp_dfmf(tile, out, 48, 40, seed=0)
    rows = _texel_rows(out)
    assert len(np.unique(rows, axis=0)) == 48 * 40           # no two texels alike
    tiled = str(tmp_path / "t.btf")
    tile_dfmf(tile, tiled, 48, 40)
    raw_w, raw_t = _sxv_bytes(out), _sxv_bytes(tiled)
    ratio_w = len(lzma.compress(raw_w, preset=6)) / len(raw_w)
    ratio_t = len(lzma.compress(raw_t, preset=6)) / len(raw_t)
    assert ratio_t < 0.1 and ratio_w > 4 * ratio_t, (ratio_w, ratio_t)


def test_seeds_differ_and_repeat(tile, tmp_path):
    a, b, c = (str(tmp_path / f"{n}.btf") for n in "abc")
    pa = warp_dfmf(tile, a, 24, 24, seed=0)
    pb = warp_dfmf(tile, b, 24, 24, seed=1)
    warp_dfmf(tile, c, 24, 24, seed=0)
    assert pa != pb
    assert open(a, "rb").read() == open(c, "rb").read()       # deterministic
    ra, rb = _texel_rows(a), _texel_rows(b)
    assert np.mean(np.all(ra == rb, axis=1)) < 0.01
    # a parameter set by hand leaves the seed's others
    pr = warp_dfmf(tile, c, 24, 24, seed=1, rotation=10.0)
    assert pr["rotation"] == 10.0 and pr["scale"] == pb["scale"]
    assert pr["offset"] == pb["offset"]


def test_readable_and_within_the_source_range(tile, tmp_path):
    """Linear colour models (0, 1): each value is a convex combination of source texels'."""
    out = str(tmp_path / "w.btf")
    warp_dfmf(tile, out, 20, 17, seed=2)
    with open_btf(tile) as s, open_btf(out) as w:
        assert (w.format, w.width, w.height) == ("ubo2014-dfmf", 20, 17)
        assert (w.n_views, w.n_lights) == (s.n_views, s.n_lights)
        assert w.components == s.components and w.color_model == s.color_model
        for v in range(s.n_views):
            a = C.to_numpy(s.view(v))                 # [nl, h, w, 3]
            b = C.to_numpy(w.view(v))
            lo, hi = a.min(axis=(1, 2)), a.max(axis=(1, 2))
            tol = 2e-3 * np.abs(a).max()              # half-float rows
            assert np.all(b >= lo[:, None, None] - tol) and np.all(b <= hi[:, None, None] + tol)
            assert np.ptp(b, axis=(1, 2)).min() > 0.1 * np.ptp(a, axis=(1, 2)).min()


def test_warp_is_fold_free():
    """Each output step moves between s (1 - strength) and s (1 + strength) source texels."""
    for seed in range(4):
        wp = Warp(32, 32, seed, strength=0.4)
        s = wp.params["scale"]
        x, y = dr.meshgrid(dr.arange(C.Float, 0, 400, 7), dr.arange(C.Float, 0, 400, 7))
        u, v = wp(x, y)
        ux, vx = wp(x + 1, y)
        uy, vy = wp(x, y + 1)
        j = [C.to_numpy(C.TensorXf(t)) for t in (ux - u, vx - v, uy - u, vy - v)]
        det = j[0] * j[3] - j[1] * j[2]
        assert det.min() > 0
        step = np.hypot(j[0], j[1])
        assert step.min() > s * 0.55 and step.max() < s * 1.45


def test_bad_input(tile, tmp_path):
    from test_ubo2014 import fmf_bytes
    out = str(tmp_path / "o.btf")
    fmf = tmp_path / "f.btf"
    fmf.write_bytes(fmf_bytes())
    with pytest.raises(BTFError, match="takes a DFMF file") as e:
        warp_dfmf(str(fmf), out, 4, 4)
    assert e.value.path == str(fmf) and "\n" not in str(e.value)
    junk = tmp_path / "junk.btf"
    junk.write_bytes(b"not a btf at all" * 8)
    with pytest.raises(BTFError) as e:
        warp_dfmf(str(junk), out, 4, 4)
    assert e.value.path == str(junk)
    with pytest.raises(BTFError, match="empty") as e:
        warp_dfmf(tile, out, 0, 4)
    assert e.value.path == out
    for bad in (dict(scale=0.0), dict(strength=-1.0), dict(wavelength=0.0),
                dict(rotation=float("nan")), dict(offset=(1.0,))):
        with pytest.raises(BTFError):
            warp_dfmf(tile, out, 4, 4, **bad)
    with pytest.raises(BTFError, match="input"):
        warp_dfmf(tile, tile, 4, 4)                  # never overwrites its input
    assert not os.path.exists(out)


def test_convert_size_cli(tile, tmp_path, capsys):
    w, t = str(tmp_path / "w.btf"), str(tmp_path / "t.btf")
    rc, err = cli("convert", [tile, "-o", w, "--size", "12x9", "--seed", "3", "-q"], capsys)
    assert rc == 0, err
    ref = str(tmp_path / "ref.btf")
    warp_dfmf(tile, ref, 12, 9, seed=3)
    assert open(w, "rb").read() == open(ref, "rb").read()
    rc, err = cli("convert", [tile, "-o", t, "--size", "10", "--layout", "tiled", "-q"], capsys)
    assert rc == 0, err
    with open_btf(t) as b:
        assert (b.width, b.height) == (10, 10)
    for args, msg in ((["--size", "0x3"], "expected W or WxH"),
                      (["--size", "4", "--components", "2"], "takes no --components"),
                      (["--size", "4", "--layout", "tiled", "--seed", "1"], "--layout warped"),
                      (["--seed", "1"], "apply to --size")):
        rc, err = cli("convert", [tile, "-o", str(tmp_path / "x.btf"), *args], capsys)
        assert rc != 0 and msg in err and err.count("\n") == 1, err
    rc, err = cli("convert", [tile, "-o", str(tmp_path / "x.rbtf"), "--size", "4"], capsys)
    assert rc != 0 and "name a .btf output" in err
