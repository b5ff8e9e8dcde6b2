"""Issue 18: the ``btf`` and ``pwt`` BSDFs in every Mitsuba variant.

* which variants register, and the one-line refusal of the others;
* :func:`pwt_mitsuba.plugins.spectrum.from_rgb` per colour mode, and the vectorised
  coefficient lookup against ``mi.srgb_model_fetch`` on random colours;
* the upsampled spectrum of a colour, lit by D65 and integrated with the CIE
  curves, gives the colour back;
* a render matrix (rgb, spectral, mono, polarized; both BSDFs); under a white
  environment the spectral render's RGB matches the rgb render's, the mono
  render matches its luminance and the polarized render equals the spectral one.
"""

from __future__ import annotations

import math
import subprocess
import sys

import drjit as dr
import mitsuba as mi
import numpy as np
import pytest

import pwt_mitsuba
from conftest import make_btf, make_si
from pwt_mitsuba.errors import BTFError
from pwt_mitsuba.formats import write_btf
from pwt_mitsuba.variants import unsupported_reason

HAS_LLVM = dr.has_backend(dr.JitBackend.LLVM)
needs_llvm = pytest.mark.skipif(not HAS_LLVM, reason="Dr.Jit's LLVM backend is not usable")
INSTALLED = set(mi.variants())

#: the render matrix: every colour mode, the scalar and the LLVM backends
MATRIX = [v for v in ("scalar_rgb", "scalar_spectral", "llvm_ad_rgb", "llvm_ad_spectral",
                      "llvm_ad_mono", "llvm_ad_spectral_polarized", "llvm_ad_mono_polarized")
          if v in INSTALLED and (HAS_LLVM or v.startswith("scalar"))]


def _f(x) -> float:
    """One lane of a scalar or JIT value as a Python float."""
    return float(x[0]) if hasattr(x, "__len__") else float(x)


def _use(variant):
    if variant not in INSTALLED:
        pytest.skip(f"Mitsuba variant {variant} is not installed")
    if variant.startswith("llvm") and not HAS_LLVM:
        pytest.skip("Dr.Jit's LLVM backend is not usable")
    mi.set_variant(variant)
    pwt_mitsuba.register()


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    from encoder.pwt import Target, encode_pwt
    d = tmp_path_factory.mktemp("variants")
    b = make_btf(width=8, height=8)
    btf, pwt = str(d / "small.rbtf"), str(d / "small.pwt")
    write_btf(b, btf, dtype="float32")
    encode_pwt(b, pwt, target=Target("ratio", 0.5), progress=False)
    return {"btf": btf, "pwt": pwt}


# -- registration -------------------------------------------------------------------------

def test_supported_variant_names():
    for v in ("scalar_rgb", "scalar_spectral", "scalar_mono_polarized", "llvm_ad_rgb",
              "llvm_rgb", "llvm_ad_mono", "llvm_ad_spectral_polarized", "cuda_ad_spectral",
              "cuda_mono_polarized"):
        assert unsupported_reason(v) is None, v
    for v, word in (("scalar_rgb_double", "single-precision"),
                    ("llvm_ad_spectral_polarized_double", "'llvm_ad_spectral_polarized'"),
                    ("llvm_ad_acoustic", "support the variants"), ("metal_ad_rgb", "support"),
                    ("llvm_ad_polarized_rgb", "support"), ("", "support")):
        why = unsupported_reason(v)
        assert why is not None and word in why and "\n" not in why, (v, why)


def test_register_refuses_unsupported_variants_in_one_line():
    before = mi.variant()
    for v in ("scalar_rgb_double", "llvm_ad_acoustic"):
        with pytest.raises(BTFError) as e:
            pwt_mitsuba.register(v)
        msg = str(e.value)
        assert msg.startswith(f"Mitsuba variant {v!r}: the btf and pwt BSDFs ") and "\n" not in msg
        assert mi.variant() == before                   # refused before switching


def test_register_every_installed_variant_that_can_start():
    from pwt_mitsuba.plugins import registered
    for v in MATRIX:
        mi.set_variant(v)
        assert pwt_mitsuba.register() == ["btf", "pwt"]
        assert registered()[v] == ("btf", "pwt")


@needs_llvm
def test_import_after_set_variant_registers(files):
    """A fresh process: ``mi.set_variant`` then ``import pwt_mitsuba`` is enough."""
    code = ("import sys, drjit as dr, mitsuba as mi\n"
            "mi.set_variant('llvm_ad_spectral')\n"
            "import pwt_mitsuba\n"
            "b = mi.load_dict({'type': 'btf', 'filename': sys.argv[1]})\n"
            "si = dr.zeros(mi.SurfaceInteraction3f)\n"
            "si.wi = mi.Vector3f(0, 0, 1); si.sh_frame = mi.Frame3f(mi.Vector3f(0, 0, 1))\n"
            "si.uv = mi.Point2f(0.3, 0.6); si.wavelengths = mi.UnpolarizedSpectrum(450, 520, 600, 680)\n"
            "v = b.eval(mi.BSDFContext(), si, mi.Vector3f(0, 0, 1))\n"
            "print(type(v).__name__, len(v), float(dr.min(v)[0]) > 0)\n")
    r = subprocess.run([sys.executable, "-c", code, files["btf"]], capture_output=True,
                       text=True, timeout=120)
    assert r.returncode == 0, r.stderr[-2000:]
    assert r.stdout.split() == ["Spectrum", "4", "True"]


# -- the conversion ------------------------------------------------------------------------

def _spectral_variant():
    return "llvm_ad_spectral" if HAS_LLVM and "llvm_ad_spectral" in INSTALLED else "scalar_spectral"


def _random_colours(n, seed=1):
    rng = np.random.default_rng(seed)
    c = rng.random((n, 3)).astype(np.float32)
    c[: n // 4] /= 2 * c[: n // 4].max(axis=1, keepdims=True)         # brightest at 0.5, as used
    c[n // 4: n // 2] **= 4                                              # dark and saturated
    special = np.array([[0, 0, 0], [1, 1, 1], [0.5, 0.5, 0.5], [1, 0, 0], [0, 1, 0], [0, 0, 1],
                        [0.5, 0.5, 0], [0, 0.25, 0.5], [1e-4, 0, 0], [0.3, 0.3, 0.3]], np.float32)
    return np.concatenate([special, c])


def _sigmoid_model(coeff, wl):
    v = coeff[:, :1] * wl ** 2 + coeff[:, 1:2] * wl + coeff[:, 2:3]
    return 0.5 * v / np.sqrt(v * v + 1) + 0.5


def test_coefficient_lookup_matches_srgb_model_fetch():
    """The vectorised lookup over Mitsuba's table against the scalar ``mi.srgb_model_fetch``
    (same table, same trilinear weights, greys special-cased alike): measured identical
    coefficients on 20 000 random colours in llvm_ad_spectral except greys (1e-8 in the
    spectrum, float rounding of the closed form)."""
    from pwt_mitsuba.plugins.spectrum import coefficient_table
    v = _spectral_variant()
    _use(v)
    c = _random_colours(4000 if v.startswith("llvm") else 400)
    ref = np.array([list(mi.srgb_model_fetch(mi.ScalarColor3f(*map(float, x)))) for x in c])
    table = coefficient_table()
    assert table.res == 64
    if dr.is_jit_v(mi.Float):
        got = np.array(table.fetch(mi.Color3f(c[:, 0], c[:, 1], c[:, 2]))).reshape(3, -1).T
    else:
        got = np.array([list(table.fetch(mi.Color3f(*map(float, x)))) for x in c])
    assert np.array_equal(got[:2], ref[:2])                   # black and white: Mitsuba's +-8192
    np.testing.assert_allclose(got, ref, rtol=1e-5, atol=1e-9)
    wl = np.linspace(mi.MI_CIE_MIN, mi.MI_CIE_MAX, 95)
    err = np.abs(_sigmoid_model(got.astype(np.float64), wl) - _sigmoid_model(ref, wl))
    assert err.max() < 1e-6, err.max()


def _si_at(wavelengths, n=None):
    si = make_si((0.5, 0.5), (0.0, 0.0, 1.0), n)
    if mi.is_spectral:
        si.wavelengths = wavelengths
    return si


@pytest.mark.parametrize("variant", MATRIX)
def test_from_rgb_per_colour_mode(variant):
    from pwt_mitsuba.plugins.spectrum import from_rgb
    _use(variant)
    rgb = mi.Color3f(0.8, 1.7, 0.3)                            # above 1: no clamping
    si = _si_at(mi.UnpolarizedSpectrum(400.0, 500.0, 600.0, 700.0) if mi.is_spectral else None)
    s = from_rgb(rgb, si)
    assert type(s) is mi.Spectrum
    u = mi.unpolarized_spectrum(s)
    vals = [_f(u[k]) for k in range(len(u))]
    if mi.is_rgb:
        assert vals == pytest.approx([0.8, 1.7, 0.3], rel=1e-6)
    elif mi.is_monochromatic:
        assert vals == pytest.approx([0.212671 * 0.8 + 0.715160 * 1.7 + 0.072169 * 0.3], rel=1e-5)
    else:
        # Mitsuba's unbounded convention: the model of rgb / (2 max) times 2 max
        coeff = mi.srgb_model_fetch(mi.ScalarColor3f(0.8 / 3.4, 0.5, 0.3 / 3.4))
        want = _sigmoid_model(np.array([list(coeff)], np.float64), np.array([400, 500, 600, 700.0]))
        assert vals == pytest.approx(list(want[0] * 3.4), rel=2e-4)
        # linear in the value
        s2 = mi.unpolarized_spectrum(from_rgb(rgb * 0.01, si))
        assert [_f(s2[k]) for k in range(4)] == pytest.approx(
            [0.01 * x for x in vals], rel=1e-4)
        assert all(_f(x) == 0 for x in mi.unpolarized_spectrum(
            from_rgb(mi.Color3f(0.0), si)))
    if mi.is_polarized:
        # a depolarizer: only the (0, 0) entry of the Mueller matrix is set
        m = [_f(s[i][j][k]) for i in range(4) for j in range(4) for k in range(len(u))]
        assert np.count_nonzero(m) == np.count_nonzero(vals) == len(u)


@needs_llvm
def test_upsampled_colour_round_trip():
    """The spectrum of a colour under D65 (the white environment of spectral renders),
    through the CIE 1931 curves back to linear sRGB: the colour within 0.2 % of its
    brightest channel (measured 0.06 % at most), for colours up to 3 (BTF highlights
    exceed 1)."""
    from pwt_mitsuba.plugins.spectrum import from_rgb
    _use("llvm_ad_spectral")
    n_wl = 2000
    wl = dr.linspace(mi.Float, mi.MI_CIE_MIN, mi.MI_CIE_MAX, n_wl)
    d65 = mi.cie_d65(wl)
    cmf = mi.cie1931_xyz(wl)
    norm = dr.sum(cmf.y * d65)
    for rgb in ((0.2, 0.5, 0.9), (0.9, 0.1, 0.05), (0.4, 0.4, 0.4), (3.0, 1.2, 0.6),
                (0.05, 0.3, 0.02), (1.0, 1.0, 1.0)):
        s = from_rgb(mi.Color3f(*rgb), _si_at(mi.UnpolarizedSpectrum(wl, wl, wl, wl), n_wl))[0]
        xyz = mi.Color3f(dr.sum(cmf.x * s * d65), dr.sum(cmf.y * s * d65),
                         dr.sum(cmf.z * s * d65)) / norm
        back = [_f(x) for x in mi.xyz_to_srgb(xyz)]
        assert back == pytest.approx(list(rgb), abs=0.002 * max(rgb)), (rgb, back)


# -- renders --------------------------------------------------------------------------------

def _scene(bsdf_type, path, res, spp, **bsdf):
    return {"type": "scene", "integrator": {"type": "path", "max_depth": 2},
            "emitter": {"type": "constant", "radiance": {"type": "rgb", "value": [1.0, 1.0, 1.0]}},
            "shape": {"type": "sphere", "bsdf": {"type": bsdf_type, "filename": path, **bsdf}},
            "sensor": {"type": "perspective", "fov": 30,
                       "to_world": mi.ScalarTransform4f().look_at(origin=[0, 0, 5], target=[0, 0, 0],
                                                                  up=[0, 1, 0]),
                       "sampler": {"type": "independent", "sample_count": spp},
                       "film": {"type": "hdrfilm", "width": res, "height": res,
                                "rfilter": {"type": "box"}}}}


def _object_mask(res):
    """Pixels lying wholly on the unit sphere seen from distance 5 with a 30 degree fov."""
    r = math.tan(math.asin(1 / 5)) / math.tan(math.radians(15))
    c = np.arange(res + 1) / res * 2 - 1
    inside = (c[None, :] ** 2 + c[:, None] ** 2) < r * r
    return inside[:-1, :-1] & inside[1:, :-1] & inside[:-1, 1:] & inside[1:, 1:]


def _background_mask(res):
    """Pixels wholly outside the sphere of :func:`_object_mask`."""
    r = math.tan(math.asin(1 / 5)) / math.tan(math.radians(15))
    c = np.arange(res) / res * 2 - 1
    lo = np.minimum(np.abs(c), np.abs(c + 2 / res))                 # nearest edge to the centre
    lo = np.where(c * (c + 2 / res) < 0, 0.0, lo)
    return (lo[None, :] ** 2 + lo[:, None] ** 2) > r * r


def _render(variant, bsdf_type, path, res, spp, seed=1, **bsdf):
    _use(variant)
    img = np.array(mi.render(mi.load_dict(_scene(bsdf_type, path, res, spp, **bsdf)), seed=seed))
    return img


@pytest.mark.parametrize("bsdf_type", ["btf", "pwt"])
@pytest.mark.parametrize("variant", MATRIX)
def test_render_matrix(variant, bsdf_type, files):
    """8 x 8 pixels, 4 spp: finite, non-negative, the object lit and coloured as the rgb
    variant shows it (blue > green > red for the analytic BTF), background white."""
    img = _render(variant, bsdf_type, files[bsdf_type], 8, 4)
    mono = "mono" in variant
    assert img.shape == (8, 8, 1 if mono else 3)
    assert np.all(np.isfinite(img)) and img.min() >= 0
    m = _object_mask(8)
    obj = img[m].mean(axis=0)
    assert np.all(obj > 0.5), obj
    if not mono:
        assert obj[2] > obj[1] > obj[0], obj
    # the environment: white (spectral: 4 wavelengths a sample, so colour noise per pixel)
    bg = img[_background_mask(8)].mean(axis=0)
    assert bg == pytest.approx([1.0] * img.shape[-1], abs=0.1 if mi.is_spectral else 1e-3)
    # eval_diffuse_reflectance gives the variant's Spectrum too
    bsdf = mi.load_dict({"type": bsdf_type, "filename": files[bsdf_type]})
    si = _si_at(mi.UnpolarizedSpectrum(450.0, 520.0, 600.0, 680.0) if mi.is_spectral else None)
    rho = bsdf.eval_diffuse_reflectance(si)
    assert type(rho) is mi.Spectrum
    assert _f(mi.unpolarized_spectrum(rho)[0]) > 0


@needs_llvm
@pytest.mark.parametrize("bsdf_type", ["btf", "pwt"])
def test_spectral_mono_polarized_match_rgb(bsdf_type, files):
    """16 x 16 pixels, 64 spp, one seed: per-channel means over the object.
    Measured, seeds 1 / 2: spectral vs rgb (R, G, B) btf -0.38/-0.55/-0.17 % and
    -0.40/-0.25/+1.22 %, pwt -0.30/-0.46/-0.10 % and -0.36/-0.22/+1.30 % (noise: the
    colour itself round-trips within 0.06 %); mono = rgb luminance within 2.4e-7 (same
    samples); polarized = spectral within 2.4e-7."""
    needed = {"llvm_ad_rgb", "llvm_ad_spectral", "llvm_ad_mono", "llvm_ad_spectral_polarized"}
    if not needed <= INSTALLED:
        pytest.skip("the LLVM rgb / spectral / mono / polarized variants are not all installed")
    m = _object_mask(16)
    path = files[bsdf_type]
    ft = {"filter_type": "bilinear"}       # as measured: no texel-choice noise in the means
    rgb = _render("llvm_ad_rgb", bsdf_type, path, 16, 64, **ft)[m].mean(axis=0)
    spec_img = _render("llvm_ad_spectral", bsdf_type, path, 16, 64, **ft)
    spec = spec_img[m].mean(axis=0)
    assert np.all(np.abs(spec / rgb - 1) < 0.05), (spec, rgb)
    assert np.all(np.abs(spec / rgb - 1) < 0.02), (spec, rgb)        # measured 1.3 % at most
    mono = _render("llvm_ad_mono", bsdf_type, path, 16, 64, **ft)[m].mean(axis=0)
    lum = 0.212671 * rgb[0] + 0.715160 * rgb[1] + 0.072169 * rgb[2]
    assert abs(float(mono[0]) / lum - 1) < 0.02, (mono, lum)
    pol_img = _render("llvm_ad_spectral_polarized", bsdf_type, path, 16, 64, **ft)
    assert np.allclose(pol_img, spec_img, rtol=1e-4, atol=1e-5)
