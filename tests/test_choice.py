"""``filter_type`` stochastic (both BSDFs): the shared hash, the selection, and the
expectation over the choices equal to the bilinear value."""

from __future__ import annotations

import math

import drjit as dr
import mitsuba as mi
import pytest

from conftest import make_btf, make_si
from pwt_mitsuba.errors import BTFError
from pwt_mitsuba.formats import write_btf

JIT = "llvm_ad_rgb"

#: lookups (uv, wi, wo) between texels and between measured directions; the last
#: light lies beyond the measured range (clamped onto it, cosine ratio applied)
LOOKUPS = [((0.37, 0.61), (0.3, 0.2, 0.8), (-0.4, 0.35, 0.7)),
           ((0.96, 0.02), (-0.5, 0.1, 0.6), (0.2, -0.1, 0.9)),
           ((0.13, 0.88), (0.05, -0.6, 0.55), (0.9, 0.3, 0.12))]


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    """One small analytic BTF as raw data, a DFMF (YUV: linear), a log-YUV DFMF and an
    FMF with dynamic range reduction (decoded per corner; test_factorstore's builders)
    and every .pwt kind."""
    from encoder.pca import encode_pca
    from encoder.ptm import encode_ptm
    from encoder.pwt import Target, encode_pwt
    from pwt_mitsuba.formats.ubo2014 import write_dfmf
    d = tmp_path_factory.mktemp("filtering")
    b = make_btf(width=8, height=8)
    out = {"raw": str(d / "a.rbtf"), "dfmf-yuv": str(d / "yuv.btf"),
           "dfmf-logyuv": str(d / "logyuv.btf"), "pwt": str(d / "a.pwt"),
           "ptm-rgb": str(d / "ptm-rgb.pwt"), "ptm-lrgb": str(d / "ptm-lrgb.pwt"),
           "pca": str(d / "pca.pwt")}
    write_btf(b, out["raw"], dtype="float32")
    write_dfmf(b, out["dfmf-yuv"], components=6, color_model=1, progress=False)
    from test_factorstore import fmf, log_yuv_dfmf      # built byte by byte
    out["fmf-drr"] = str(d / "fmf-drr.btf")
    for name, data in (("dfmf-logyuv", log_yuv_dfmf()), ("fmf-drr", fmf(1))):
        with open(out[name], "wb") as f:
            f.write(data)
    encode_pwt(b, out["pwt"], target=Target("ratio", 0.5), progress=False)
    for kind in ("ptm-rgb", "ptm-lrgb"):
        encode_ptm(b, out[kind], kind=kind, progress=False)
    encode_pca(b, out["pca"], components=3, progress=False)
    return out


def _spec(files, name, filter_type):
    if name.startswith(("dfmf", "fmf")) or name == "raw":
        store = "auto" if name == "raw" else "factors"
        return {"type": "btf", "filename": files[name], "store": store,
                "filter_type": filter_type}
    return {"type": "pwt", "filename": files[name], "filter_type": filter_type}


def _lanes(uv, wi, n, offset=0):
    """``n`` lanes of one lookup that differ only in ``si.p`` (which enters only the hash)."""
    si = make_si(mi.Point2f(dr.full(mi.Float, uv[0], n), dr.full(mi.Float, uv[1], n)),
                 dr.normalize(mi.Vector3f(dr.full(mi.Float, wi[0], n), wi[1], wi[2])), n)
    k = mi.Float(dr.arange(mi.UInt32, n) + offset)
    si.p = mi.Point3f(k * 1e-3, 0.5 - k * 1e-4, 1.0)
    return si


# -- the shared hash ---------------------------------------------------------------
def test_hash_is_xxhash32_and_the_same_in_every_variant(variant):
    from pwt_mitsuba.plugins.choice import hash_words
    words = [1, 2, 0x3F800000]
    if variant != "scalar_rgb":
        words = [mi.UInt32(w) for w in words]
    h, h7 = hash_words(words), hash_words(words, salt=7)
    h, h7 = (int(x[0]) if hasattr(x, "__len__") else int(x) for x in (h, h7))
    # XXH32 of the 12 bytes 01 00 00 00 02 00 00 00 00 00 80 3f, seeds 0 and 7 (inputs
    # under 16 bytes take XXH32's short path, which hash_words applies to every word)
    assert (h, h7) == (787069735, 1873705878)


def test_lookup_random_is_a_function_of_the_inputs(variant):
    from pwt_mitsuba.plugins.choice import lookup_random
    wo = dr.normalize(mi.Vector3f(-0.4, 0.35, 0.7))
    if variant == "scalar_rgb":
        a = lookup_random(make_si((0.3, 0.4), (0.0, 0.0, 1.0)), wo)
        b = lookup_random(make_si((0.3, 0.4), (0.0, 0.0, 1.0)), wo)
        c = lookup_random(make_si((0.3, 0.4 + 1e-6), (0.0, 0.0, 1.0)), wo)
        assert a == b and a != c and all(0.0 <= x < 1.0 for x in a + c)
        return
    n = 1 << 16
    si = _lanes((0.3, 0.4), (0.1, 0.2, 0.9), n)
    r = lookup_random(si, wo)
    again = lookup_random(_lanes((0.3, 0.4), (0.1, 0.2, 0.9), n), wo)
    for x, y in zip(r, again):
        assert dr.all(x == y)                       # deterministic
    tol = 5 / math.sqrt(n)
    for k, x in enumerate(r):
        assert dr.all((x >= 0) & (x < 1))
        assert abs(dr.mean(x)[0] - 0.5) < tol * math.sqrt(1 / 12), k
        assert abs(dr.mean(dr.square(x))[0] - 1 / 3) < tol * 0.3, k
    for i in range(4):                              # the 4 numbers are uncorrelated
        for j in range(i + 1, 4):
            cov = dr.mean(r[i] * r[j])[0] - dr.mean(r[i])[0] * dr.mean(r[j])[0]
            assert abs(cov) < tol / 12, (i, j, cov)
    # the same lanes in the scalar variant: the same numbers (scalar and JIT agree)
    picks = [0, 17, n - 1]
    jit_vals = [[float(x[p]) for x in r] for p in picks]
    inputs = [((float(si.uv.x[p]), float(si.uv.y[p])),
               (float(si.wi.x[p]), float(si.wi.y[p]), float(si.wi.z[p])),
               (float(si.p.x[p]), float(si.p.y[p]), float(si.p.z[p]))) for p in picks]
    wo_s = (float(wo.x[0]), float(wo.y[0]), float(wo.z[0]))
    mi.set_variant("scalar_rgb")
    try:
        for (uv, wi, p), want in zip(inputs, jit_vals):
            s = make_si(uv, wi)
            s.p = mi.Point3f(*p)
            assert lookup_random(s, mi.Vector3f(*wo_s)) == want
    finally:
        mi.set_variant(variant)


def test_lookup_random_view_and_texel_numbers_ignore_wo(variant):
    """The lookups of one path vertex (same site, two light directions) choose the same
    view and texel, so the second reads its record from cache; only the light number
    changes with wo."""
    from pwt_mitsuba.plugins.choice import LIGHT_NUMBER, lookup_random
    wo_a = dr.normalize(mi.Vector3f(-0.4, 0.35, 0.7))
    wo_b = dr.normalize(mi.Vector3f(0.5, 0.1, 0.6))
    if variant == "scalar_rgb":
        si = make_si((0.3, 0.4), (0.0, 0.0, 1.0))
        a, b = lookup_random(si, wo_a, 6), lookup_random(si, wo_b, 6)
        assert [x for k, x in enumerate(a) if k != LIGHT_NUMBER] == \
            [x for k, x in enumerate(b) if k != LIGHT_NUMBER]
        assert a[LIGHT_NUMBER] != b[LIGHT_NUMBER]
        return
    n = 1 << 14
    si = _lanes((0.3, 0.4), (0.1, 0.2, 0.9), n)
    a, b = lookup_random(si, wo_a, 6), lookup_random(si, wo_b, 6)
    for k in range(6):
        same = dr.all(a[k] == b[k])
        assert same == (k != LIGHT_NUMBER), k
    # the light numbers of the two directions are independent of each other
    la, lb = a[LIGHT_NUMBER], b[LIGHT_NUMBER]
    cov = dr.mean(la * lb)[0] - dr.mean(la)[0] * dr.mean(lb)[0]
    assert abs(cov) < 5 / math.sqrt(n) / 12


def test_choose_by_weight(variant):
    from pwt_mitsuba.plugins.choice import choose
    weights = (0.2, 0.0, 0.8 - 1e-7)               # rounding slack: never the zero corner
    if variant == "scalar_rgb":
        got = [choose((0, 1, 2), weights, (k + 0.5) / 100) for k in range(100)]
        assert got.count(0) == 20 and got.count(1) == 0 and got.count(2) == 80
        assert choose((0, 1, 2), (0.5, 0.5, 0.0), 0.9999999) == 1
        return
    m = 1000
    rnd = (mi.Float(dr.arange(mi.UInt32, m)) + 0.5) / m       # stratified
    got = choose((mi.UInt32(0), mi.UInt32(1), mi.UInt32(2)),
                 tuple(mi.Float(w) for w in weights), rnd)
    counts = [dr.count(got == k)[0] for k in range(3)]
    assert counts == [200, 0, 800]
    last = choose((mi.UInt32(0), mi.UInt32(1), mi.UInt32(2)),
                  (mi.Float(0.5), mi.Float(0.5), mi.Float(0.0)), mi.Float(0.99999994))
    assert dr.all(last == 1)


def test_stochastic_footprint_picks_corners_by_bilinear_weight(variant):
    from pwt_mitsuba.plugins.footprint import (bilinear_footprint, bilinear_footprint_scalar,
                                               stochastic_footprint,
                                               stochastic_footprint_scalar)
    w, h, base = 6, 4, 100
    for u, v in ((0.37, 0.61), (0.01, 0.99), (0.999, 0.05)):   # inside and across the wrap
        if variant == "scalar_rgb":
            want = {}
            for t, wt in bilinear_footprint_scalar(u, v, w, h, base):
                want[t] = want.get(t, 0.0) + wt
            m = 40
            got = {}
            for i in range(m):
                for j in range(m):
                    ((t, one),) = stochastic_footprint_scalar(u, v, w, h, base,
                                                              ((i + 0.5) / m, (j + 0.5) / m))
                    assert one == 1.0
                    got[t] = got.get(t, 0) + 1.0 / (m * m)
            assert set(got) <= set(want)
            assert all(abs(got.get(t, 0.0) - wt) <= 2.0 / m for t, wt in want.items())
            continue
        m = 256
        idx = dr.arange(mi.UInt32, m * m)
        rx = (mi.Float(idx % m) + 0.5) / m                    # stratified over both axes
        ry = (mi.Float(idx // m) + 0.5) / m
        uu, vv = dr.full(mi.Float, u, m * m), dr.full(mi.Float, v, m * m)
        ((t, one),) = stochastic_footprint(uu, vv, w, h, base, (rx, ry))
        assert one == 1.0
        corners = bilinear_footprint(mi.Float(u), mi.Float(v), w, h, base)
        total = 0.0
        for ti, wt in corners:
            ti, wt = int(ti[0]), float(wt[0])
            freq = dr.count(t == ti)[0] / (m * m)
            total += freq
            # stratified: each axis' frequency is within 1/m of its weight
            assert abs(freq - wt) <= 2.0 / m + 1e-6, (u, v, ti, freq, wt)
        assert abs(total - 1.0) < 1e-9


# -- the BSDFs: expectation over the choices = the bilinear value --------------------
KINDS = ["raw", "dfmf-yuv", "dfmf-logyuv", "fmf-drr", "pwt", "ptm-rgb", "ptm-lrgb", "pca"]


@pytest.mark.parametrize("name", KINDS)
def test_expectation_equals_bilinear(variant, files, name):
    """Many lanes of one lookup whose hashes differ (only ``si.p`` varies): their mean is
    the bilinear value within 5 standard errors (N = 2^17; scalar: 256 lanes, 2 kinds)."""
    if variant == "scalar_rgb" and name not in ("raw", "pwt"):
        pytest.skip("scalar variant: the raw store and pwt only (one lane at a time)")
    ctx = mi.BSDFContext()
    bil = mi.load_dict(_spec(files, name, "bilinear"))
    sto = mi.load_dict(_spec(files, name, "stochastic"))
    assert "filter_type = stochastic" in str(sto)
    lookups = LOOKUPS if variant != "scalar_rgb" else LOOKUPS[:1]
    for uv, wi, wo in lookups:
        wo_v = dr.normalize(mi.Vector3f(*wo))
        if variant == "scalar_rgb":
            n = 256
            si = make_si(uv, dr.normalize(mi.Vector3f(*wi)))
            ref = [float(x) for x in bil.eval(ctx, si, wo_v)]
            s1, s2 = [0.0] * 3, [0.0] * 3
            for k in range(n):
                si.p = mi.Point3f(k * 1e-3, 0.5 - k * 1e-4, 1.0)
                val = sto.eval(ctx, si, wo_v)
                for c in range(3):
                    s1[c] += float(val[c]) / n
                    s2[c] += float(val[c]) ** 2 / n
            mean = s1
            sd = [math.sqrt(max(s2[c] - s1[c] ** 2, 0.0)) for c in range(3)]
        else:
            n = 1 << 17
            si = _lanes(uv, wi, n)
            ref = [float(x[0]) for x in bil.eval(ctx, _lanes(uv, wi, 1), wo_v)]
            val = sto.eval(ctx, si, wo_v)
            mean = [dr.mean(val[c])[0] for c in range(3)]
            sd = [math.sqrt(max(dr.mean(dr.square(val[c]))[0] - mean[c] ** 2, 0.0))
                  for c in range(3)]
        for c in range(3):
            assert ref[c] > 0.01
            assert sd[c] > 1e-3 * ref[c], (name, uv, c)       # the choices do vary
            tol = 5.0 * sd[c] / math.sqrt(n) + 2e-5 * ref[c]
            assert abs(mean[c] - ref[c]) < tol, (name, uv, c, mean[c], ref[c], tol)


def test_btf_and_pwt_make_the_same_choices(files):
    """For the same lookups the ground truth and the compressed file choose the same
    view and texel: the difference of their estimates keeps little of the choices'
    noise, while with independent choices (other hashes) it keeps all of it."""
    import pwt_mitsuba
    mi.set_variant(JIT)
    pwt_mitsuba.register()
    ctx = mi.BSDFContext()
    n = 1 << 14
    s = mi.PCG32(n)
    si = make_si(mi.Point2f(s.next_float32(), s.next_float32()),
                 mi.warp.square_to_cosine_hemisphere(mi.Point2f(s.next_float32(),
                                                                s.next_float32())), n)
    si.p = mi.Point3f(s.next_float32(), s.next_float32(), s.next_float32())
    # lights at measured directions: the ground truth's light choice is then certain
    # (a pwt file's polynomial light basis involves no choice), views and texels vary
    lights = make_btf().light_dirs.xyz()
    k = dr.minimum(mi.UInt32(s.next_float32() * len(lights)), len(lights) - 1)
    wo = mi.Vector3f(*(dr.gather(mi.Float, mi.Float([d[j] for d in lights]), k)
                       for j in range(3)))
    other = dr.zeros(mi.SurfaceInteraction3f, n)
    other.uv, other.wi, other.sh_frame, other.n = si.uv, si.wi, si.sh_frame, si.n
    other.p = si.p + mi.Vector3f(1.0, 0.0, 0.0)                  # other hashes
    out = {}
    for key, spec_name in (("btf", "raw"), ("pwt", "pwt")):
        for ft in ("bilinear", "stochastic"):
            bsdf = mi.load_dict(_spec(files, spec_name, ft))
            out[key, ft] = bsdf.eval(ctx, si, wo)
            if ft == "stochastic":
                out[key, "other"] = bsdf.eval(ctx, other, wo)

    def rms(*terms):
        """RMS over lanes and channels of sum(sign * value) for (sign, value) terms."""
        tot = 0.0
        for c in range(3):
            x = sum(sg * v[c] for sg, v in terms)
            tot += dr.mean(dr.square(x))[0]
        return math.sqrt(tot / 3)

    # the choices' own noise, and what of it the btf - pwt difference keeps
    noise = rms((1, out["btf", "stochastic"]), (-1, out["btf", "bilinear"]))
    same = rms((1, out["btf", "stochastic"]), (-1, out["pwt", "stochastic"]),
               (-1, out["btf", "bilinear"]), (1, out["pwt", "bilinear"]))
    independent = rms((1, out["btf", "stochastic"]), (-1, out["pwt", "other"]),
                      (-1, out["btf", "bilinear"]), (1, out["pwt", "bilinear"]))
    assert noise > 0.02
    assert same < 0.25 * noise and independent > noise, (same, noise, independent)


def test_filter_type_parameter(variant, files):
    """The default is stochastic in both BSDFs and in every scene of ``scenes/``;
    ``bilinear`` is asked for by name."""
    import glob
    import os
    import xml.etree.ElementTree as ET
    from conftest import ROOT
    from pwt_mitsuba.plugins.options import DEFAULT_FILTER_TYPE, FILTER_TYPES
    assert DEFAULT_FILTER_TYPE == "stochastic" and FILTER_TYPES == ("bilinear", "stochastic")
    for t, name in (("btf", "raw"), ("pwt", "pwt")):
        b = mi.load_dict({"type": t, "filename": files[name]})
        assert b.filter_type == "stochastic" and "filter_type = stochastic" in str(b)
        b = mi.load_dict({"type": t, "filename": files[name], "filter_type": "Bilinear"})
        assert b.filter_type == "bilinear" and "filter_type = bilinear" in str(b)
        b = mi.load_dict({"type": t, "filename": files[name], "filter_type": "Stochastic"})
        assert b.filter_type == "stochastic"
        with pytest.raises(Exception, match=r"filter_type must be one of bilinear, "
                                            r"stochastic, not 'trilinear'"):
            mi.load_dict({"type": t, "filename": files[name], "filter_type": "trilinear"})
    from pwt_mitsuba.plugins.options import filter_type
    with pytest.raises(BTFError, match="x.pwt"):
        filter_type({"filter_type": "box"}, "pwt", "x.pwt")
    scenes = sorted(glob.glob(os.path.join(ROOT, "scenes", "*.xml")))
    assert len(scenes) >= 4
    for sc in scenes:
        defaults = {e.get("name"): e.get("value") for e in ET.parse(sc).getroot().iter("default")}
        assert defaults.get("filter_type") == DEFAULT_FILTER_TYPE, sc


def test_stochastic_values_are_finite_and_nonnegative(variant, files):
    """Random lookups everywhere (beyond the measured range, below the horizon, far
    uv): finite, non-negative, zero below the horizon as in bilinear mode."""
    if variant == "scalar_rgb":
        pytest.skip("vectorised variant")
    ctx = mi.BSDFContext()
    n = 1 << 14
    s = mi.PCG32(n)
    si = dr.zeros(mi.SurfaceInteraction3f, n)
    si.uv = mi.Point2f(s.next_float32() * 100 - 50, s.next_float32() * 100 - 50)
    si.wi = mi.warp.square_to_uniform_sphere(mi.Point2f(s.next_float32(), s.next_float32()))
    si.sh_frame = mi.Frame3f(mi.Vector3f(0, 0, 1))
    si.p = mi.Point3f(s.next_float32(), s.next_float32(), s.next_float32())
    wo = mi.warp.square_to_uniform_sphere(mi.Point2f(s.next_float32(), s.next_float32()))
    for name in KINDS:
        spec = _spec(files, name, "stochastic")
        val = mi.load_dict(spec).eval(ctx, si, wo)
        bil = mi.load_dict(dict(spec, filter_type="bilinear")).eval(ctx, si, wo)
        for c in range(3):
            assert dr.all(dr.isfinite(val[c]) & (val[c] >= 0)), name
            assert dr.all(dr.select(bil[c] == 0, val[c] == 0, True)), name
