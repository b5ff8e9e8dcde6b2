"""The ``btf`` BSDF: reproduces stored samples, stays finite, samples correctly, loads from XML."""

from __future__ import annotations

import math
import random
import re

import drjit as dr
import mitsuba as mi
import pytest

from conftest import channel as _c, check_context, make_btf, make_si as _si, \
    sample_weight_is_eval_over_pdf
from pwt_mitsuba.formats import write_btf

@pytest.fixture(scope="module")
def btf_file(tmp_path_factory):
    p = tmp_path_factory.mktemp("btf") / "small.rbtf"
    b = make_btf(width=6, height=4)
    write_btf(b, str(p), dtype="float32")
    return str(p), b


def test_reproduces_stored_samples(variant, btf_file):
    path, b = btf_file
    # bilinear: the stored value itself (stochastic: an unbiased estimate of it)
    bsdf = mi.load_dict({"type": "btf", "filename": path, "filter_type": "bilinear"})
    ctx = mi.BSDFContext()
    d = b.view_dirs.xyz()
    rng = random.Random(3)
    for _ in range(12):
        vi, li = rng.randrange(9), rng.randrange(9)
        x, y = rng.randrange(6), rng.randrange(4)
        val = bsdf.eval(ctx, _si(((x + 0.5) / 6, (y + 0.5) / 4), d[vi]), mi.Vector3f(*d[li]))
        ref = b.view(vi).array
        for c in range(3):
            want = float(ref[((li * 4 + y) * 6 + x) * 3 + c])
            assert abs(_c(val, c) - want) <= 2e-3 * max(1.0, want), (vi, li, x, y, c)


def test_interpolates_between_texels_and_tiles(variant, btf_file):
    path, b = btf_file
    bsdf = mi.load_dict({"type": "btf", "filename": path, "uv_scale": "2",
                         "filter_type": "bilinear"})
    ctx = mi.BSDFContext()
    d = b.view_dirs.xyz()
    ref = b.view(0).array

    def texel(x, y, c=0):
        return float(ref[((0 * 4 + y) * 6 + x) * 3 + c])

    # halfway between texel 5 and (wrapped) texel 0 of row 2, in the second repeat
    u = (1.0 + 6.0 / 6.0) / 2.0     # uv_scale 2: u = 1.0 -> tile-local 0.0, the wrap edge
    val = bsdf.eval(ctx, _si((u, (2 + 0.5) / 4 / 2), d[0]), mi.Vector3f(*d[0]))
    want = 0.5 * (texel(5, 2) + texel(0, 2))
    assert abs(_c(val, 0) - want) < 2e-3


def test_finite_nonnegative_everywhere(variant, btf_file):
    path, _ = btf_file
    # bilinear here; stochastic estimates: tests/test_choice.py
    bsdf = mi.load_dict({"type": "btf", "filename": path, "two_sided": True,
                         "filter_type": "bilinear"})
    ctx = mi.BSDFContext()
    rng = random.Random(7)
    n = 64 if variant == "scalar_rgb" else 1
    for _ in range(n):
        if variant == "scalar_rgb":
            uv = (rng.uniform(-50, 50), rng.uniform(-50, 50))
            wi = [rng.gauss(0, 1) for _ in range(3)]
            wo = [rng.gauss(0, 1) for _ in range(3)]
            wi[2] = abs(wi[2]) * (0.05 if rng.random() < 0.3 else 1.0)
            val = bsdf.eval(ctx, _si(uv, dr.normalize(mi.Vector3f(*wi))),
                            dr.normalize(mi.Vector3f(*wo)))
            assert all(math.isfinite(_c(val, c)) and _c(val, c) >= 0 for c in range(3))
        else:
            N = 20000
            s = mi.PCG32(N)
            si = dr.zeros(mi.SurfaceInteraction3f, N)
            si.uv = mi.Point2f(s.next_float32() * 100 - 50, s.next_float32() * 100 - 50)
            si.wi = mi.warp.square_to_uniform_sphere(mi.Point2f(s.next_float32(), s.next_float32()))
            si.sh_frame = mi.Frame3f(mi.Vector3f(0, 0, 1))
            wo = mi.warp.square_to_uniform_sphere(mi.Point2f(s.next_float32(), s.next_float32()))
            val = bsdf.eval(ctx, si, wo)
            for c in range(3):
                assert dr.all(dr.isfinite(val[c]) & (val[c] >= 0))
            # below the horizon on the view side of a one-sided copy: zero
            one = mi.load_dict({"type": "btf", "filename": path, "filter_type": "bilinear"})
            wo_below = mi.Vector3f(wo.x, wo.y, -dr.abs(wo.z))
            si.wi = mi.Vector3f(si.wi.x, si.wi.y, dr.abs(si.wi.z))
            assert dr.all(one.eval(ctx, si, wo_below)[0] == 0)


def test_continuous_towards_horizon(variant, btf_file):
    # beyond the measured range (75 deg rings... here 60 deg) the value falls smoothly to 0
    path, _ = btf_file
    # bilinear: continuity is a property of the blended value (stochastic estimates jump)
    bsdf = mi.load_dict({"type": "btf", "filename": path, "filter_type": "bilinear"})
    ctx = mi.BSDFContext()
    prev = None
    for k in range(60, 91):
        t = math.radians(min(k, 89.999))
        val = _c(bsdf.eval(ctx, _si((0.3, 0.6), (0, 0, 1)),
                           mi.Vector3f(math.sin(t), 0.0, math.cos(t))), 0)
        if prev is not None:
            assert abs(val - prev) < 0.05
        prev = val
    assert prev < 1e-3


@pytest.mark.parametrize("filter_type", ["bilinear", "stochastic"])
def test_chi2_sampling(variant, btf_file, filter_type):
    if variant == "scalar_rgb":
        pytest.skip("chi2 runs in the vectorised variant")
    from mitsuba.chi2 import BSDFAdapter, ChiSquareTest, SphericalDomain
    path, _ = btf_file
    extra = {"type": "btf", "filename": path, "filter_type": filter_type}
    for wi in ((0.0, 0.0, 1.0), (0.6, 0.1, 0.79)):
        sample_func, pdf_func = BSDFAdapter("btf", extra, wi=list(wi))
        chi2 = ChiSquareTest(domain=SphericalDomain(), sample_func=sample_func,
                             pdf_func=pdf_func, sample_dim=3)
        assert chi2.run(), chi2.messages
    sample_weight_is_eval_over_pdf(extra)


def test_xml_and_errors(variant, btf_file, tmp_path):
    path, _ = btf_file
    xml = tmp_path / "scene.xml"
    xml.write_text(f"""<scene version="3.0.0">
  <shape type="rectangle">
    <bsdf type="btf"><string name="filename" value="{path}"/><float name="scale" value="2"/></bsdf>
  </shape>
</scene>""")
    scene = mi.load_file(str(xml))
    params = mi.traverse(scene)
    key = [k for k in params.keys() if k.endswith("scale")]
    assert key and abs(float(dr.ravel(params[key[0]])[0]) - 2.0) < 1e-6 if variant != "scalar_rgb" \
        else key
    with pytest.raises(Exception, match="missing.rbtf"):
        mi.load_dict({"type": "btf", "filename": str(tmp_path / "missing.rbtf")})
    bad = tmp_path / "corrupt.rbtf"
    bad.write_bytes(b"PWTRBTF\x00\x01\x00\x00\x00garbage")
    with pytest.raises(Exception, match="corrupt.rbtf"):
        mi.load_dict({"type": "btf", "filename": str(bad)})
    with pytest.raises(Exception, match="uv_scale"):
        mi.load_dict({"type": "btf", "filename": path, "uv_scale": "abc"})


def test_duplicate_directions_name_the_file(variant, tmp_path):
    from conftest import make_btf
    from pwt_mitsuba.formats import write_btf
    b = make_btf(width=4, height=4, rings=((0.0, 1, 0.0), (30.0, 4, 0.0), (30.0, 4, 0.0)))
    path = str(tmp_path / "dup.rbtf")
    try:
        write_btf(b, path)
    except Exception as e:                   # the writer refuses them itself: fine too
        assert "dup.rbtf" in str(e) or "coincide" in str(e) or "duplicate" in str(e)
        return
    with pytest.raises(Exception, match=r"dup\.rbtf: .*coincide"):
        mi.load_dict({"type": "btf", "filename": path})


def test_raw_store_larger_than_memory_is_refused(variant, btf_file, monkeypatch):
    from pwt_mitsuba import limits
    path, _ = btf_file
    monkeypatch.setattr(limits, "available_bytes", lambda: 4096)
    out = path[:-len(".rbtf")] + ".btf"
    with pytest.raises(Exception, match=r"raw texel store .* needs .* bytes.*4096 bytes\) of "
                                        r"memory is available; convert to a factorised DFMF "
                                        r"with `pwt-convert " + re.escape(path) + " -o "
                                        + re.escape(out) + r" --components K` \(e.g. K = 48\) "
                                        r"and render " + re.escape(out)):
        mi.load_dict({"type": "btf", "filename": path})


def _sphere_scene(path, store):
    return {
        "type": "scene",
        "integrator": {"type": "path", "max_depth": 3},
        "sensor": {"type": "perspective", "fov": 35,
                   "to_world": mi.ScalarTransform4f().look_at(origin=[0, -3.2, 2.0],
                                                              target=[0, 0, 0], up=[0, 0, 1]),
                   "film": {"type": "hdrfilm", "width": 16, "height": 16,
                            "rfilter": {"type": "box"}},
                   "sampler": {"type": "independent", "sample_count": 4}},
        "sphere": {"type": "sphere",
                   "bsdf": {"type": "btf", "filename": path, "store": store, "uv_scale": "3",
                            "filter_type": "bilinear"}},
        "sun": {"type": "directional", "direction": [-0.4, 0.5, -0.75],
                "irradiance": {"type": "rgb", "value": [3.0, 3.0, 3.0]}},
        "sky": {"type": "constant", "radiance": {"type": "rgb", "value": [0.3, 0.35, 0.4]}},
    }


def test_render_factors_equals_raw(variant, tmp_path):
    """A DFMF rendered from its factors and from the raw store of the same file: the same
    paths (cosine sampling does not depend on the value), values equal to half rounding."""
    if variant == "scalar_rgb":
        pytest.skip("the render comparison runs in the vectorised variant")
    import numpy as np
    from pwt_mitsuba.formats.ubo2014 import write_dfmf
    path = str(tmp_path / "sphere.btf")
    write_dfmf(make_btf(width=8, height=6), path, components=6, color_model=1, progress=False)
    imgs = []
    for store in ("factors", "raw"):
        scene = mi.load_dict(_sphere_scene(path, store))
        imgs.append(np.array(mi.render(scene, seed=3), dtype=np.float64)[..., :3])
    f, r = imgs
    assert f.shape == (16, 16, 3) and np.all(np.isfinite(f))
    lit = r > 1e-3
    sphere = np.any(np.abs(r - np.array([0.3, 0.35, 0.4])) > 1e-4, axis=-1)
    assert sphere.mean() > 0.3                   # the sphere fills a good part of the frame
    assert np.array_equal(f > 0, r > 0)          # same pixels hit, same paths
    rel = np.abs(f - r)[lit] / r[lit]
    assert rel.max() < 1e-3 and np.median(rel) < 2e-4, (rel.max(), np.median(rel))


# -- the BSDFContext ----------------------------------------------------------------
@pytest.mark.parametrize("store", ["raw", "factors"])
def test_context_without_diffuse_gives_zero(variant, btf_file, tmp_path, store):
    spec = {"type": "btf", "filename": btf_file[0], "sampling": "cosine",
            "filter_type": "bilinear"}
    if store == "factors":                          # and the other options' other values
        from pwt_mitsuba.formats.ubo2014 import write_dfmf
        spec = {"type": "btf", "filename": str(tmp_path / "small.btf"), "sampling": "btf",
                "filter_type": "stochastic", "two_sided": True, "store": "factors"}
        write_dfmf(make_btf(width=6, height=4), spec["filename"], components=4,
                   color_model=1, progress=False)
    check_context(spec)
