"""Tests of the synthetic BTF generator (encoder.synth, pwt-synth): physics, not just shapes.

Noise budget: every default test uses tiny tiles (2-32 texels), a handful of
directions and 1-16 paths per texel.  Where a result is exact (flat tiles:
next-event estimation to a delta light is noise free and bounces escape) the
tolerance is float rounding; elsewhere it is stated next to the assertion,
at about three times the spread measured over seeds.
"""

from __future__ import annotations

import math
import os

import drjit as dr
import numpy as np
import pytest

from encoder.synth import (MATERIALS, Layer, Material, from_images, generate, material,
                           variant_scope)
from encoder.synth.contact import ContactSheet, write_contact_sheet
from encoder.synth.builtin import corduroy_height, leather_height
from pwt_mitsuba import compute as C
from pwt_mitsuba.directions import Directions
from pwt_mitsuba.errors import BTFError
from pwt_mitsuba.formats import open_btf

HAS_LLVM = dr.has_backend(dr.JitBackend.LLVM)
# Without LLVM the generator runs in scalar_rgb, one Python call per path: correct (see the
# scalar-vs-LLVM test) but far too slow for the larger tiles below.
needs_llvm = pytest.mark.skipif(not HAS_LLVM, reason="thousands of paths: needs the LLVM variant")


def _arr(t):
    return C.to_numpy(t)


def _const(r, g=None, b=None):
    g = r if g is None else g
    b = r if b is None else b
    return lambda u, v, p: (r, g, b)


def _zero(u, v, p):
    return dr.zeros(C.Float, dr.width(u))


def _flat(albedo=(0.5, 0.5, 0.5), layer=None):
    return Material("flat-test", _zero, _const(*albedo), layer or Layer("diffuse"))


def _mean_over_texels(btf, view, light):
    return float(_arr(btf.view(view))[light].mean())


# -- exact references ------------------------------------------------------------

def test_flat_diffuse_tile_is_albedo_cos_over_pi():
    a = (0.2, 0.5, 0.8)
    d = Directions.from_rings(((0.0, 1, 0.0), (30.0, 3, 10.0), (60.0, 3, 50.0), (80.0, 2, 0.0)))
    b = generate(_flat(a), size=4, directions=d, spp=2, depth=3, progress=False)
    for i in range(b.n_views):
        v = _arr(b.view(i))
        for j, th in enumerate(d.theta):
            expect = np.array(a) * math.cos(math.radians(th)) / math.pi
            # noise free (delta light, constant albedo, bounces escape): float rounding only
            np.testing.assert_allclose(v[j], np.broadcast_to(expect, v[j].shape),
                                       rtol=2e-5, atol=1e-7)


def test_flat_plastic_tile_equals_mitsuba_bsdf_eval():
    import mitsuba as mi
    layer = Layer("roughplastic", alpha=0.2, int_ior=1.5)
    views = Directions((0.0, 40.0, 70.0), (0.0, 200.0, 30.0))
    lights = Directions((20.0, 40.0, 65.0), (0.0, 20.0, 210.0))
    b = generate(_flat((0.3, 0.3, 0.3), layer), size=2, directions=views,
                 light_directions=lights, spp=1, depth=2, progress=False)
    with variant_scope():
        bsdf = mi.load_dict({"type": "roughplastic", "distribution": "ggx", "alpha": 0.2,
                             "int_ior": 1.5, "diffuse_reflectance": {"type": "rgb", "value": 0.3}})
        si = dr.zeros(mi.SurfaceInteraction3f)
        si.sh_frame = mi.Frame3f(mi.Vector3f(0, 0, 1))
        for i, (vx, vy, vz) in enumerate(views.xyz()):
            si.wi = mi.Vector3f(vx, vy, vz)
            got = _arr(b.view(i))
            for j, (lx, ly, lz) in enumerate(lights.xyz()):
                ref = bsdf.eval(mi.BSDFContext(), si, mi.Vector3f(lx, ly, lz))
                ref = np.array([ref[0][0], ref[1][0], ref[2][0]]) if HAS_LLVM else np.array(ref)
                assert ref.max() > 0
                # exact up to float rounding: the generator calls the same BSDF.eval
                np.testing.assert_allclose(got[j].reshape(-1, 3).mean(0), ref, rtol=1e-4)
                np.testing.assert_allclose(got[j].std(axis=(0, 1)), 0.0, atol=1e-6)


# -- general properties -------------------------------------------------------------

@needs_llvm
def test_values_finite_nonnegative_and_deterministic_for_a_seed():
    views = Directions((0.0, 45.0, 70.0), (0.0, 120.0, 300.0))
    lights = Directions((10.0, 50.0, 75.0, 30.0), (90.0, 0.0, 180.0, 270.0))
    kw = dict(size=8, directions=views, light_directions=lights, spp=2, depth=3,
              progress=False)
    for name in ("corduroy", "brushed_metal"):
        a = generate(name, seed=5, **kw)
        b = generate(name, seed=5, **kw)
        c = generate(name, seed=6, **kw)
        for i in range(a.n_views):
            va, vb, vc = _arr(a.view(i)), _arr(b.view(i)), _arr(c.view(i))
            assert np.all(np.isfinite(va)) and va.min() >= 0.0
            assert va.max() > 0.0
            np.testing.assert_array_equal(va, vb)
            assert np.abs(va - vc).max() > 0.0, "another seed must give other noise"
        assert a.meta["material"]["name"] == name and a.meta["spp"] == 2
    # launching the lanes in chunks (2 lights per kernel here) draws the same streams
    chunked = generate("corduroy", seed=5, max_lanes=2 * 8 * 8 * 2, **kw)
    whole = generate("corduroy", seed=5, **kw)
    np.testing.assert_allclose(_arr(chunked.view(1)), _arr(whole.view(1)), rtol=1e-5, atol=1e-7)


def test_every_builtin_material_measures():
    views = Directions((0.0, 60.0), (0.0, 90.0))
    for name in MATERIALS:
        b = generate(name, size=4, directions=views, spp=1, depth=2, progress=False)
        v = _arr(b.view(1))
        assert v.shape == (2, 4, 4, 3) and np.all(np.isfinite(v)) and v.min() >= 0.0
        assert v.mean() > 1e-3, name


@needs_llvm
def test_bumpy_tile_under_grazing_light_is_darker_than_flat():
    p = dict(material("corduroy").params)
    bumpy = Material("bumpy", corduroy_height, _const(0.5), Layer("diffuse"), params=p)
    views = Directions((0.0, 30.0), (0.0, 90.0))
    lights = Directions((75.0,), (0.0,))  # grazing, across the ridges
    flat_value = 0.5 * math.cos(math.radians(75.0)) / math.pi
    b = generate(bumpy, size=16, directions=views, light_directions=lights, spp=4, depth=3,
                 progress=False)
    for i in range(2):
        m = _mean_over_texels(b, i, 0)
        # measured ~0.90 x flat (depth 3); seed spread < 1 %: 0.95 leaves 5x margin
        assert m < 0.95 * flat_value, (i, m / flat_value)
    f = generate(_flat((0.5, 0.5, 0.5)), size=4, directions=views, light_directions=lights,
                 spp=1, depth=1, progress=False)
    assert abs(_mean_over_texels(f, 0, 0) / flat_value - 1.0) < 1e-4


@needs_llvm
def test_parallax_shift_of_a_raised_block_matches_geometry():
    h0 = 0.125

    def inside(u, v):
        return (dr.abs(u - 0.5) < 0.15) & (dr.abs(v - 0.5) < 0.15)

    block = Material("block", lambda u, v, p: dr.select(inside(u, v), h0, 0.0),
                     lambda u, v, p: (dr.select(inside(u, v), 0.9, 0.05),) * 3,
                     Layer("diffuse"))
    theta = 45.0
    views = Directions((0.0, theta, theta), (0.0, 0.0, 90.0))
    lights = Directions((0.0,), (0.0,))
    n = 32
    b = generate(block, size=n, directions=views, light_directions=lights, spp=16, depth=1,
                 progress=False)
    ground, top = 0.05 / math.pi, 0.9 / math.pi
    ys, xs = np.mgrid[0:n, 0:n]
    cent = []
    for i in range(3):
        img = _arr(b.view(i))[0, :, :, 0]
        assert abs(img.max() - top) < 1e-4  # the block top is lit head-on, unshadowed
        w = np.clip((img - ground) / (top - ground), 0.0, 1.0)
        cent.append(((w * xs).sum() / w.sum(), (w * ys).sum() / w.sum()))
    # a point at height h seen along v appears at (x, y) - h tan(theta) (cos phi, sin phi)
    expect = h0 * math.tan(math.radians(theta)) * n  # = 4 texels
    # tolerance 0.25 texel: the block edge is a one-lattice-cell ramp (1/128 tile)
    assert abs((cent[1][0] - cent[0][0]) + expect) < 0.25, cent
    assert abs(cent[1][1] - cent[0][1]) < 0.25, cent
    # phi = 90: the shift runs along the rows (+y = increasing row index)
    assert abs((cent[2][1] - cent[0][1]) + expect) < 0.25, cent
    assert abs(cent[2][0] - cent[0][0]) < 0.25, cent


@needs_llvm
def test_tile_average_is_reciprocal():
    # the macro BRDF A(v, l) / cos(theta_l) of a periodic Lambertian tile is reciprocal
    p = dict(material("leather").params, depth=0.06)
    bumps = Material("bumps", leather_height, _const(0.5), Layer("diffuse"), params=p)
    d = Directions((20.0, 60.0), (0.0, 130.0))
    b = generate(bumps, size=32, directions=d, spp=8, depth=1, seed=1, progress=False)
    r01 = _mean_over_texels(b, 0, 1) / math.cos(math.radians(60.0))
    r10 = _mean_over_texels(b, 1, 0) / math.cos(math.radians(20.0))
    # spread over seeds at spp 4-32: 0.1-0.9 %; 3 % tolerance
    assert abs(r01 / r10 - 1.0) < 0.03, (r01, r10)


@needs_llvm
def test_inter_reflection_adds_light():
    p = dict(material("corduroy").params, depth=0.12)
    deep = Material("deep", corduroy_height, _const(0.8), Layer("diffuse"), params=p)
    d = Directions((0.0, 40.0), (0.0, 0.0))
    one = generate(deep, size=16, directions=d, spp=4, depth=1, seed=2, progress=False)
    three = generate(deep, size=16, directions=d, spp=4, depth=3, seed=2, progress=False)
    a1, a3 = _arr(one.view(0)), _arr(three.view(0))
    # same seed: the first vertex and its direct light are identical, later bounces only add
    assert np.all(a3 >= a1 - 1e-6)
    assert a3.mean() > 1.05 * a1.mean()


@pytest.mark.skipif(not HAS_LLVM, reason="compares the LLVM kernel with the scalar fallback")
def test_scalar_fallback_matches_llvm_and_variant_is_restored():
    import mitsuba as mi
    before = mi.variant()
    mi.set_variant("scalar_rgb")
    try:
        _compare_scalar_and_llvm(mi)
    finally:
        if before is not None:
            mi.set_variant(before)


def _compare_scalar_and_llvm(mi):
    views = Directions((35.0,), (20.0,))
    lights = Directions((0.0, 60.0), (0.0, 200.0))
    kw = dict(size=2, directions=views, light_directions=lights, spp=2, depth=2, seed=3,
              progress=False)
    fast = _arr(generate("pebbles", variant="llvm_ad_rgb", **kw).view(0))
    assert mi.variant() == "scalar_rgb", "generate must restore the caller's variant"
    slow = _arr(generate("pebbles", variant="scalar_rgb", **kw).view(0))
    assert mi.variant() == "scalar_rgb"
    # the same random streams in both: equal up to float rounding of the two code paths
    np.testing.assert_allclose(slow, fast, rtol=1e-3, atol=1e-5)


# -- inputs, outputs, errors -----------------------------------------------------------

def test_bad_inputs_raise_btferror():
    with pytest.raises(BTFError, match="unknown material"):
        material("velvet")
    with pytest.raises(BTFError, match="no parameter"):
        material("corduroy", colour=3)
    with pytest.raises(BTFError, match="alpha"):
        Layer("roughplastic", alpha=0.0)
    with pytest.raises(BTFError, match="layer kind"):
        Layer("glass")
    with pytest.raises(BTFError, match="horizon"):
        generate("flat", size=2, directions=Directions((90.0,), (0.0,)), progress=False)
    with pytest.raises(BTFError, match="spp"):
        generate("flat", size=2, directions="fast13", spp=0, progress=False)
    nan = Material("nan", lambda u, v, p: u * float("nan"), _const(0.5))
    with pytest.raises(BTFError, match="NaN"):
        generate(nan, size=2, directions="fast13", progress=False)


def test_user_height_and_albedo_images(tmp_path):
    import mitsuba as mi
    n = 8
    h = np.zeros((n, n, 1), np.float32)
    h[4:6] = 1.0  # a ridge along x: lattice rows 4, 5 raised (ramps over rows 3-4, 5-6)
    hp = str(tmp_path / "h.exr")
    mi.Bitmap(h).write(hp)
    a = np.full((n, n, 3), 0.25, np.float32)
    a[0:3] = (0.9, 0.1, 0.1)  # rows 0-2: the v = 0 edge of the tile
    ap = str(tmp_path / "a.exr")
    mi.Bitmap(a).write(ap)
    m = from_images(hp, ap, height_scale=0.08, name="mine")
    hm = _arr(m.height_map(n))
    np.testing.assert_allclose(hm, h[..., 0] * 0.08, atol=1e-6)
    d = Directions((0.0,), (0.0,))
    b = generate(m, size=n, directions=d, spp=4, depth=1, progress=False)
    img = _arr(b.view(0))[0]
    # flat, unshadowed texels show albedo / pi under head-on light (the bilinear albedo
    # filter reads only rows 0-2 for texel row 1 and rows 5-7 for row 6): exact
    red, grey = np.array([0.9, 0.1, 0.1]) / math.pi, np.full(3, 0.25) / math.pi
    np.testing.assert_allclose(img[1], np.broadcast_to(red, (n, 3)), rtol=1e-4)
    np.testing.assert_allclose(img[6], np.broadcast_to(grey, (n, 3)), rtol=1e-4)
    np.testing.assert_allclose(img[4], np.broadcast_to(grey, (n, 3)), rtol=1e-4)  # ridge top
    assert img[3].mean() < grey[0] * 0.999  # the sloped flank faces away from the light
    bad = np.full((n, n, 3), 1.5, np.float32)
    bp = str(tmp_path / "bad.exr")
    mi.Bitmap(bad).write(bp)
    with pytest.raises(BTFError, match="albedo values"):
        from_images(albedo=bp)
    with pytest.raises(BTFError, match="does not exist"):
        from_images(height=str(tmp_path / "missing.png"))
    junk = tmp_path / "junk.png"
    junk.write_bytes(b"not an image")
    with pytest.raises(BTFError, match="cannot read"):
        from_images(height=str(junk))


def test_contact_sheet_layout(tmp_path):
    import mitsuba as mi
    d = Directions((0.0, 45.0), (0.0, 0.0))
    lights = Directions((0.0, 30.0, 60.0), (0.0, 0.0, 0.0))
    views = [C.from_numpy(np.stack([np.full((4, 4, 3), 0.1 * (1 + j + 3 * i), np.float32)
                                    for j in range(3)])) for i in range(2)]
    from pwt_mitsuba.btf import TensorBTF
    b = TensorBTF(views, d, lights)
    p = str(tmp_path / "s.png")
    sheet = write_contact_sheet(b, p, max_side=64)
    assert (sheet.rows, sheet.cols) == (2 * 5 + 1, 3 * 5 + 1)
    img = np.array(mi.Bitmap(p))
    assert img.shape == (11, 16, 3)
    assert img[0].max() == 0 and img[:, 0].max() == 0  # gutters are black
    cells = [img[1 + 5 * i + 1, 1 + 5 * j + 1, 0] for i in range(2) for j in range(3)]
    assert all(x < y for x, y in zip(cells, cells[1:])), cells  # brighter as values grow
    with pytest.raises(BTFError, match="shape"):
        ContactSheet(2, 3, 4, 4).add(0, C.zeros((3, 4, 2, 3)))


def test_cli_writes_btf_and_contact_sheet(tmp_path):
    from encoder.cli.common import run
    from encoder.cli.synth import _main
    out = str(tmp_path / "flat.rbtf")
    rc = run(_main, ["flat", "-o", out, "--size", "4", "--directions", "fast13", "--spp", "1",
                     "--depth", "1", "--param", "albedo=0.4", "-q"])
    assert rc == 0
    assert os.path.getsize(out + ".contact.png") > 0
    b = open_btf(out)
    assert (b.n_views, b.n_lights, b.width) == (13, 13, 4)
    v = _arr(b.view(5))
    cos_l = np.cos(np.radians(np.array(b.light_dirs.theta)))
    # float16 storage: 1e-3 relative
    np.testing.assert_allclose(v[:, 0, 0, 0], 0.4 * cos_l / math.pi, rtol=1e-3)
    assert b.meta["generator"] == "pwt-synth" and b.meta["material"]["params"]["albedo"] == 0.4
    assert run(_main, ["velvet", "-o", str(tmp_path / "x.rbtf"), "-q"]) == 2
    assert run(_main, ["flat", "-o", str(tmp_path / "no" / "x.rbtf"), "-q"]) == 2
    assert run(_main, ["corduroy", "--param", "wales=many", "-o", out + "2.rbtf", "-q"]) == 2
    assert not os.path.exists(out + "2.rbtf")


# -- slow checks ---------------------------------------------------------------------

@pytest.mark.slow
@needs_llvm
def test_white_furnace_bumpy_tile_reflects_everything():
    # albedo 1, deep paths: all the light a tile receives (cos theta_l) leaves it:
    # integral over the hemisphere of B(v, l) cos(theta_v) d omega_v = cos(theta_l).
    p = dict(material("corduroy").params, depth=0.1)
    white = Material("white", corduroy_height, _const(1.0), Layer("diffuse"), params=p)
    rings, nphi = 12, 16
    th, ph = [], []
    for k in range(rings):  # equal solid angle rings (midpoints in cos theta)
        t = math.degrees(math.acos((k + 0.5) / rings))
        for j in range(nphi):
            th.append(t)
            ph.append((360.0 * (j + 0.5 * (k % 2)) / nphi) % 360.0)
    views = Directions(tuple(th), tuple(ph))
    lights = Directions((0.0, 60.0), (0.0, 0.0))
    b = generate(white, size=16, directions=views, light_directions=lights, spp=4, depth=32,
                 progress=False)
    w = 2.0 * math.pi / (rings * nphi)
    total = np.zeros(2)
    for i in range(b.n_views):
        cos_v = math.cos(math.radians(th[i]))
        total += _arr(b.view(i)).mean(axis=(1, 2, 3)) * cos_v * w
    expect = np.cos(np.radians([0.0, 60.0]))
    # quadrature (12 rings) + MC: about 2 %; 4 % tolerance
    np.testing.assert_allclose(total, expect, rtol=0.04)


@pytest.mark.slow
@needs_llvm
def test_fast_path_32_texels_reduced_directions():
    b = generate("pebbles", size=32, directions="fast25", spp=4, depth=3, progress=False)
    s = 0.0
    for i, v in b.views():
        a = _arr(v)
        assert np.all(np.isfinite(a)) and a.min() >= 0.0
        s += a.mean()
    assert s > 0.0
