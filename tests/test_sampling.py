"""``sampling="btf"``: the light-sampling table, its storage, and both BSDFs' sampling
(chi^2, btf and pwt sampling the same directions, sample weight = eval / pdf, variance)."""

from __future__ import annotations

import json
import math
import zlib

import drjit as dr
import mitsuba as mi
import pytest

from conftest import join_container, make_btf, split_container
from encoder.pwt import Target, encode_pwt
from pwt_mitsuba import compute as C
from pwt_mitsuba.btf import BTF
from pwt_mitsuba.errors import BTFError
from pwt_mitsuba.formats import open_btf, write_btf
from pwt_mitsuba.formats.ubo2014 import write_dfmf
from pwt_mitsuba.pwtfile import open_pwt
from pwt_mitsuba.sampling import (GRID_RES, Q_MAX, light_table, luminance_row,
                                  texel_subset)

JIT = dr.has_backend(dr.JitBackend.LLVM)
needs_llvm = pytest.mark.skipif(not JIT, reason="needs the llvm variant")

#: views of the chi^2 tests: normal, oblique, grazing
VIEWS = ((0.0, 0.0, 1.0), (0.6, 0.1, 0.79), (0.97, 0.0, 0.243))


@pytest.fixture(scope="module")
def materials(tmp_path_factory):
    """A glossy and a diffuse built-in material (8 x 8 texels, ubo81), raw and encoded."""
    from encoder.synth import generate
    d = tmp_path_factory.mktemp("sampling")
    out = {}
    for name in ("glazed_tiles", "flat"):
        raw = str(d / f"{name}.rbtf")
        write_btf(generate(name, size=8, directions="ubo81", spp=4, progress=False), raw)
        pwt = str(d / f"{name}.pwt")
        with open_btf(raw) as b:        # a quality target: the table is always stored
            encode_pwt(b, pwt, target=Target("psnr", 40.0), progress=False)
        out[name] = (raw, pwt)
    return out


# -- the table ------------------------------------------------------------------------
def test_texel_subset_is_a_regular_grid():
    assert texel_subset(4, 6, side=2) == [7, 10, 19, 22]
    idx = texel_subset(400, 400)
    assert len(idx) == 32 * 32 and len(set(idx)) == len(idx)
    assert texel_subset(3, 5) == list(range(15))          # small images: every texel


def test_luminance_row_log_scale():
    # lights of luminance 1, 1/2, 1/4 and 0 (grey texels)
    vals = [1.0, 0.5, 0.25, 0.0]
    t = C.TensorXf(C.Float([v for v in vals for _ in range(2 * 3)]), shape=(4, 2, 3))
    assert luminance_row(t) == [Q_MAX, Q_MAX - 4, Q_MAX - 8, 0]
    with pytest.raises(ValueError):
        luminance_row(C.TensorXf(C.Float([math.nan] * 6), shape=(1, 2, 3)))


def test_table_is_the_same_from_every_source(tmp_path):
    """rbtf, DFMF (from its factors) and the .pwt's stored copy give one table."""
    b = make_btf(width=16, height=16)
    raw, dfmf, pwt = (str(tmp_path / n) for n in ("a.rbtf", "a.btf", "a.pwt"))
    write_btf(b, raw, dtype="float32")
    write_dfmf(b, dfmf, components=9, dtype="float32", progress=False)
    with open_btf(raw) as r:
        t_raw = light_table(r, progress=False)
        encode_pwt(r, pwt, target=Target("psnr", 40.0), progress=False)
    with open_pwt(pwt) as f:
        assert f.sampling_table().q == t_raw.q
    with open_btf(dfmf) as f:
        t_dfmf = light_table(f, progress=False)
        idx = texel_subset(f.height, f.width)
        # the factor path (U rows x SxV rows of the subset) equals decoding the view
        fast, full = f.texels(2, idx), BTF.texels(f, 2, idx)
        assert float(dr.max(dr.abs(fast.array - full.array), axis=None)[0]) < 1e-5
    # the K = 9 DFMF is exact up to float rounding: at most one log step apart
    assert max(abs(a - c) for a, c in zip(t_raw.q, t_dfmf.q)) <= 1
    assert t_raw.n_views == 9 and max(t_raw.row(0)) == Q_MAX


def test_every_encoder_stores_the_table(tmp_path, small_btf):
    from encoder.pca import encode_pca
    from encoder.ptm import encode_ptm
    want = light_table(small_btf, progress=False).q
    for enc, name in ((encode_ptm, "p.pwt"), (encode_pca, "c.pwt")):
        enc(small_btf, str(tmp_path / name), progress=False)
        with open_pwt(str(tmp_path / name)) as f:
            assert f.sampling_table().q == want


def test_small_size_budgets_leave_the_table_out(tmp_path, small_btf):
    """A size target stores the table only while it takes at most 1 % of the budget."""
    from encoder.pwt.pipeline import SAMPLING_TABLE_SHARE
    from pwt_mitsuba.pwtfile import table_bytes
    n = table_bytes(light_table(small_btf, progress=False))
    ptm = 18 * small_btf.width * small_btf.height * small_btf.n_views
    small, big = str(tmp_path / "small.pwt"), str(tmp_path / "big.pwt")
    rep = encode_pwt(small_btf, small, target=Target("ratio", 0.5), progress=False)
    assert n > SAMPLING_TABLE_SHARE * 0.5 * ptm                  # so it is left out
    assert rep["sampling_table"].startswith("omitted") and str(n) in rep["sampling_table"]
    with open_pwt(small) as f:
        assert f.sampling_table() is None
    budget = int(2 * n / SAMPLING_TABLE_SHARE)
    rep = encode_pwt(small_btf, big, target=Target("size", budget), progress=False)
    assert rep["sampling_table"] == f"stored: {n} bytes"
    with open_pwt(big) as f:
        assert f.sampling_table().q == light_table(small_btf, progress=False).q


def _rewrite_header(src, dst, edit):
    data = open(src, "rb").read()
    with open_pwt(src) as f:
        n = f.n_views
    magic, version, header, blocks = split_container(data, n)
    h = json.loads(zlib.decompress(header))
    edit(h)
    open(dst, "wb").write(join_container(magic, version,
                                         zlib.compress(json.dumps(h).encode()), blocks))


@pytest.mark.parametrize("edit, problem", [
    (lambda h: h["sampling"]["q"].pop(), "entries"),
    (lambda h: h["sampling"]["q"].__setitem__(0, 64), "integers in"),
    (lambda h: h["sampling"]["q"].__setitem__(0, 1.5), "integers in"),
    (lambda h: h["sampling"].__setitem__("definition", "other"), "unknown definition"),
    (lambda h: h.__setitem__("sampling", [1, 2]), "object with a list"),
])
def test_malformed_table_is_a_clear_error(tmp_path, materials, edit, problem):
    _, pwt = materials["flat"]
    bad = str(tmp_path / "bad.pwt")
    _rewrite_header(pwt, bad, edit)
    with open_pwt(bad) as f:
        with pytest.raises(BTFError, match=problem) as e:
            f.sampling_table()
    assert "bad.pwt" in str(e.value)


def test_grid_is_positive_and_follows_the_table(materials):
    raw, _ = materials["glazed_tiles"]
    from pwt_mitsuba.dirmap import DirectionMap
    with open_btf(raw) as b:
        t = light_table(b, progress=False)
        g = t.grid(DirectionMap(b.light_dirs), b.cosine_included)
    assert tuple(g.shape) == (t.n_views, GRID_RES, GRID_RES)
    assert float(dr.min(g.array, axis=None)[0]) > 0
    # glossy: each view's density is far from uniform (peak / mean)
    a = C.to_numpy(g).reshape(t.n_views, -1)
    assert float((a.max(axis=1) / a.mean(axis=1)).min()) > 2.0


# -- the BSDFs ----------------------------------------------------------------------------
def test_parameters_are_checked(variant, materials):
    raw, _ = materials["flat"]
    with pytest.raises(Exception, match="sampling must be one of"):
        mi.load_dict({"type": "btf", "filename": raw, "sampling": "ggx"})
    with pytest.raises(Exception, match="sampling_cosine must be in"):
        mi.load_dict({"type": "btf", "filename": raw, "sampling": "btf", "sampling_cosine": 0.0})
    b = mi.load_dict({"type": "btf", "filename": raw, "sampling": "btf"})
    assert "sampling = btf" in str(b)


@needs_llvm
@pytest.mark.parametrize("kind", ["btf", "pwt"])
@pytest.mark.parametrize("name", ["glazed_tiles", "flat"])
def test_chi2(materials, kind, name):
    from mitsuba.chi2 import BSDFAdapter, ChiSquareTest, SphericalDomain
    mi.set_variant("llvm_ad_rgb")
    import pwt_mitsuba
    pwt_mitsuba.register()
    raw, pwt = materials[name]
    spec = {"type": kind, "filename": raw if kind == "btf" else pwt, "sampling": "btf"}
    for wi in VIEWS:
        _, pdf_func = BSDFAdapter(kind, spec, wi=list(wi))

        def sample_func(sample, wi=wi):
            # Mitsuba's adapter drops samples of zero weight; the directions do not depend
            # on the value here (a lossy file's value clamped to 0 somewhere would drop its
            # samples there), so every sample with a density counts
            n = dr.width(sample)
            si = dr.zeros(mi.SurfaceInteraction3f, n)
            si.wi, si.uv = mi.Vector3f(*wi), mi.Point2f(0.5, 0.5)
            bs, _ = mi.load_dict(spec).sample(mi.BSDFContext(), si, sample[0],
                                              mi.Vector2f(sample[1], sample[2]))
            return bs.wo, dr.select(bs.pdf > 0, mi.Float(1.0), 0.0)
        # ires 32: the glossy lobe at grazing views is too narrow for the default
        # quadrature of the density over a histogram cell (4 x 4 points)
        chi2 = ChiSquareTest(domain=SphericalDomain(), sample_func=sample_func,
                             pdf_func=pdf_func, sample_dim=3, ires=32)
        assert chi2.run(), (wi, chi2.messages)


def _lanes(n=4096, seed=7):
    s = mi.PCG32(n, seed)
    si = dr.zeros(mi.SurfaceInteraction3f, n)
    si.uv = mi.Point2f(s.next_float32() * 3, s.next_float32() * 3)
    si.wi = mi.warp.square_to_uniform_hemisphere(mi.Point2f(s.next_float32(), s.next_float32()))
    si.sh_frame = mi.Frame3f(mi.Vector3f(0, 0, 1))
    si.p = mi.Point3f(s.next_float32(), s.next_float32(), 0.0)
    return si, s.next_float32(), mi.Point2f(s.next_float32(), s.next_float32())


@needs_llvm
def test_btf_and_pwt_sample_the_same_directions(materials):
    mi.set_variant("llvm_ad_rgb")
    import pwt_mitsuba
    pwt_mitsuba.register()
    raw, pwt = materials["glazed_tiles"]
    ctx = mi.BSDFContext()
    si, s1, s2 = _lanes()
    out = []
    for kind, f in (("btf", raw), ("pwt", pwt)):
        b = mi.load_dict({"type": kind, "filename": f, "sampling": "btf"})
        bs, weight = b.sample(ctx, si, s1, s2)
        out.append((bs, weight, b.eval_pdf(ctx, si, bs.wo)))
    (a, wa, (va, pa)), (c, wc, (vc, pc)) = out
    assert float(dr.max(dr.norm(a.wo - c.wo))[0]) < 1e-6
    assert dr.all(dr.abs(a.pdf - c.pdf) <= 1e-5 * a.pdf)
    for bs, weight, (val, pdf) in out:           # weight = eval / pdf, pdf = bs.pdf
        ok = bs.pdf > 1e-3
        assert dr.count(ok)[0] > 3000
        assert dr.all(dr.abs(pdf - bs.pdf) <= 1e-4 * pdf)
        for k in range(3):
            want = val[k] / dr.maximum(pdf, 1e-12)
            assert dr.all(dr.select(ok, dr.abs(weight[k] - want) <= 1e-4 * dr.abs(want) + 1e-6,
                                    True))


def test_scalar_sample_matches_pdf(variant, materials):
    raw, _ = materials["glazed_tiles"]
    b = mi.load_dict({"type": "btf", "filename": raw, "sampling": "btf", "two_sided": True})
    ctx = mi.BSDFContext()
    from conftest import make_si
    checked = 0
    for k in range(6):
        wi = (0.5 * math.sin(k), 0.3, -0.8 if k % 2 else 0.8)     # both sides
        si = make_si((0.2 * k, 0.4), wi)
        bs, _ = b.sample(ctx, si, (k + 0.5) / 6, mi.Point2f(0.3 + 0.1 * k, 0.7 - 0.1 * k))
        pdf = b.pdf(ctx, si, bs.wo)
        p0 = bs.pdf if not dr.is_jit_v(mi.Float) else float(bs.pdf[0])
        p1 = pdf if not dr.is_jit_v(mi.Float) else float(pdf[0])
        wz = bs.wo.z if not dr.is_jit_v(mi.Float) else float(bs.wo.z[0])
        assert wz * wi[2] > 0                                 # on the side of the view
        assert abs(p0 - p1) <= 1e-4 * p1 and p1 > 0
        checked += 1
    assert checked == 6


@needs_llvm
@pytest.mark.parametrize("name, at_most", [("glazed_tiles", 0.2), ("flat", 1.05)])
@pytest.mark.parametrize("wi", VIEWS)
def test_variance_under_uniform_light(materials, name, at_most, wi):
    """At one texel, sample weights under a uniform sky estimate its albedo; with
    ``sampling="btf"`` their variance is at most ``at_most`` x cosine sampling's (glossy:
    measured 0.01-0.09 x; diffuse: the same), and the mean is the same albedo."""
    mi.set_variant("llvm_ad_rgb")
    import pwt_mitsuba
    pwt_mitsuba.register()
    raw, _ = materials[name]
    ctx = mi.BSDFContext()
    si, s1, s2 = _lanes(1 << 18, seed=3)
    si.uv = mi.Point2f(0.37, 0.61)     # one texel: its albedo does not vary between lanes
    si.wi = mi.Vector3f(*wi)
    var, mean = {}, {}
    for mode in ("cosine", "btf"):
        # bilinear: every lane reads the same value (stochastic would add the texel and
        # view choices' noise to both modes' weights)
        b = mi.load_dict({"type": "btf", "filename": raw, "sampling": mode,
                          "filter_type": "bilinear"})
        _, w = b.sample(ctx, si, s1, s2)
        y = 0.2126 * w[0] + 0.7152 * w[1] + 0.0722 * w[2]
        mean[mode] = dr.mean(y)[0]
        var[mode] = dr.mean(dr.square(y - mean[mode]))[0]
    # the same albedo, within 4 standard errors of the cosine estimate
    assert abs(mean["btf"] - mean["cosine"]) <= 4 * math.sqrt(var["cosine"] / (1 << 18)) + 1e-4
    # (a Lambertian tile's weights are nearly constant in both modes: below a relative
    # standard deviation of 1 % the ratio is noise, hence the floor)
    assert var["btf"] <= at_most * var["cosine"] + (0.01 * mean["cosine"]) ** 2, var


def test_file_without_table_still_samples(variant, tmp_path, materials):
    _, pwt = materials["glazed_tiles"]
    old = str(tmp_path / "old.pwt")
    _rewrite_header(pwt, old, lambda h: h.pop("sampling"))
    with open_pwt(old) as f:
        assert f.sampling_table() is None
    b = mi.load_dict({"type": "pwt", "filename": old, "sampling": "btf"})
    assert "sampling = btf" in str(b)
    # computed from the decoded views
    with open_pwt(old) as f:
        assert b.sampler_table.q == light_table(f, progress=False).q


@needs_llvm
@pytest.mark.parametrize("kind", ["btf", "pwt"])
def test_render_cli_sampling(materials, tmp_path, kind, capsys):
    """``pwt-render --sampling btf`` on the all-BTF scene: the same image as cosine sampling
    on average (both unbiased), far less noise on the glossy material."""
    import os
    from encoder.cli import render
    from conftest import ROOT
    raw, pwt = materials["glazed_tiles"]
    imgs = {}
    for mode in ("cosine", "btf"):
        out = tmp_path / f"{kind}-{mode}.exr"
        with pytest.raises(SystemExit) as e:
            render.main([os.path.join(ROOT, "scenes", "all_btf.xml"), "-D",
                         f"btf={raw if kind == 'btf' else pwt}", "-D", f"bsdf_type={kind}",
                         "-D", "width=48", "-D", "height=36", "--spp", "32",
                         "--variant", "llvm_ad_rgb", "--sampling", mode,
                         # bilinear: only the sampling's noise differs between the renders
                         "--filter-type", "bilinear", "-o", str(out)])
        assert e.value.code == 0
        mi.set_variant("llvm_ad_rgb")
        import numpy as np                      # the EXR as a host array (I/O boundary)
        imgs[mode] = np.array(mi.Bitmap(str(out)), dtype=np.float64)
    cos, btf = imgs["cosine"], imgs["btf"]
    assert abs(float(btf.mean()) - float(cos.mean())) <= 0.03 * float(cos.mean())
    # noise: the pixel-to-pixel roughness of the two renders (same scene, same spp)
    rough = {m: float(((x[1:, :] - x[:-1, :]) ** 2).mean()) for m, x in imgs.items()}
    assert rough["btf"] < 0.7 * rough["cosine"], rough
