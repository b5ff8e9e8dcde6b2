"""encoder.pwt.options and the light bases' options: stopping criteria, defaults, checks."""

import math

import pytest

from conftest import RINGS, make_btf
from pwt_mitsuba.btf import FunctionBTF
from pwt_mitsuba.directions import Directions
from pwt_mitsuba.errors import BTFError
from encoder.pwt import BASES, BASIS_MODES, DEFAULT_TARGET, TARGETS, Target, ptm_rgb_bytes
from encoder.pwt.bases import Polynomials, PrincipalFunctions, header_options, size_options
from encoder.pwt.options import check_max_planes, default_depth, resolve_options


def _btf(width=16, height=16, rings=RINGS, n_views=2):
    lights = Directions.from_rings(rings)
    views = Directions(lights.theta[:n_views], lights.phi[:n_views])
    return FunctionBTF(lambda i: None, views, lights, width, height)


@pytest.mark.parametrize("kind,good,bad", [
    ("psnr", [0.1, 40.0], [0.0, -1.0, math.inf]),
    ("rmse", [1e-6, 0.5], [0.0, -0.1, math.nan]),
    ("energy", [0.5, 0.999], [0.0, 1.0, 1.5]),
    ("size", [1, 1e6], [0.5, 0, -3]),
    ("ratio", [0.01, 2.0], [0.0, -0.25, math.inf]),
])
def test_target_ranges(kind, good, bad):
    for v in good:
        assert Target(kind, v).value == v
    for v in bad:
        with pytest.raises(BTFError, match=f"--{kind} .* is out of range"):
            Target(kind, v)


def test_target_kinds_and_budgets():
    assert TARGETS == ("psnr", "rmse", "energy", "size", "ratio")
    with pytest.raises(BTFError, match="unknown stopping criterion 'speed'; use one of psnr"):
        Target("speed", 1)
    assert [Target(k, 0.5 if k in ("energy", "ratio") else 2).is_size for k in TARGETS] == \
        [False, False, False, True, True]
    b = _btf(width=8, height=4, n_views=3)
    assert ptm_rgb_bytes(b) == 18 * 8 * 4 * 3
    assert Target("size", 1234.9).budget(b) == 1234
    assert Target("ratio", 0.25).budget(b) == int(0.25 * 18 * 8 * 4 * 3)
    assert DEFAULT_TARGET == Target("ratio", 0.25)


def test_one_ptm_rgb_size_formula():
    import encoder.compare
    import encoder.evaluate
    import encoder.pca
    import encoder.ptm
    from encoder.pwt import options
    for m in (options, encoder.pca, encoder.compare, encoder.evaluate):
        assert m.ptm_rgb_bytes is encoder.ptm.ptm_rgb_bytes


def test_default_depth():
    assert [default_depth(w, h) for w, h in ((8, 8), (16, 16), (32, 32), (64, 32), (48, 48),
                                             (400, 400))] == [0, 0, 1, 1, 1, 3]


def test_resolve_options_defaults_and_basis_modes():
    b = _btf()
    o = resolve_options(b)
    assert (o.wavelet, o.depth, o.bits, o.basis_mode) == ("cdf97", 0, 16, "auto")
    assert o.sizes == {"poly": 6, "pca": 8}
    assert resolve_options(b, basis="poly", pca_components=40).sizes == {"poly": 6, "pca": 0}
    # principal functions only: the constant is fitted but never stored
    assert resolve_options(b, basis="pca", max_degree=9).sizes == {"poly": 0, "pca": 8}
    small = make_btf()                              # 9 lights: at most 8 functions
    assert resolve_options(small).sizes["pca"] == 8
    tiny = _btf(rings=((0.0, 1, 0.0), (40.0, 4, 0.0)))
    assert resolve_options(tiny).sizes["pca"] == 4  # n_lights - 1


def test_resolve_options_errors_name_the_flag():
    b = _btf()
    cases = [(dict(basis="both"), "unknown --basis 'both'; use one of poly, pca, auto"),
             (dict(pca_components=0), r"--pca-components 0 is out of range \[1, 40\]"),
             (dict(pca_components=41), r"--pca-components 41 is out of range \[1, 40\]"),
             (dict(max_degree=13), r"--max-degree 13 is out of range \[0, 12\]"),
             (dict(max_degree=-1), r"--max-degree -1 is out of range \[0, 12\]"),
             (dict(bits=1), r"--bits 1 is out of range \[2, 24\]"),
             (dict(bits=25), r"--bits 25 is out of range \[2, 24\]"),
             (dict(depth=5), "divisible")]
    for kw, message in cases:
        with pytest.raises(BTFError, match=message):
            resolve_options(b, **kw)
    with pytest.raises(BTFError, match="unknown wavelet 'db4'"):
        resolve_options(b, wavelet="db4")
    with pytest.raises(TypeError, match="unexpected keyword argument 'degree'"):
        resolve_options(b, degree=3)


def test_check_max_planes():
    b = _btf()
    for ok in (None, "auto", 1, 64):
        check_max_planes(b, ok)
    for bad in (0, -2, 2.5, "many"):
        with pytest.raises(BTFError, match="must be 'auto' or at least 1"):
            check_max_planes(b, bad)


def test_registry_and_size_options():
    assert list(BASES) == ["poly", "pca"] and BASIS_MODES == ("poly", "pca", "auto")
    assert BASES["poly"] is Polynomials and BASES["pca"] is PrincipalFunctions
    assert [(c.option, c.flag, c.none) for c in BASES.values()] == [
        ("max_degree", "--max-degree", -1), ("pca_components", "--pca-components", 0)]
    assert size_options({}) == {"max_degree": 6, "pca_components": None}
    assert size_options({"pca_components": 3}) == {"max_degree": 6, "pca_components": 3}
    with pytest.raises(TypeError, match=r"encode_pwt\(\) got an unexpected keyword"):
        size_options({"n_principal": 3})


def test_flags_parse_as_the_cli_documents():
    assert Polynomials.from_cli("auto") == "auto" and Polynomials.from_cli("7") == 7
    with pytest.raises(ValueError, match="--max-degree must be an integer or 'auto', got 'x'"):
        Polynomials.from_cli("x")
    assert PrincipalFunctions.from_cli(5) == 5 and PrincipalFunctions.from_cli(None) is None


def test_plan_chooses_defaults_only_for_selected_bases():
    b = FunctionBTF(lambda i: None, Directions.ubo81(), Directions.ubo81(), 8, 8)
    assert PrincipalFunctions.plan(b, None, Target("ratio", 0.5), True) == (16, {})
    assert PrincipalFunctions.plan(b, None, Target("psnr", 40), False) == (None, {})
    assert PrincipalFunctions.plan(b, 3, Target("psnr", 40), True) == (3, {})
    assert Polynomials.plan(b, 4, DEFAULT_TARGET, True) == (4, {"degree_selection": None})
    assert Polynomials.plan(b, "auto", DEFAULT_TARGET, False) == (
        "auto", {"degree_selection": None})


def test_header_options_reencode_like_the_file():
    assert header_options({"max_degree": 4, "pca_max": 6, "basis_mode": "pca"}) == (
        "pca", {"max_degree": 4, "pca_components": 6})
    # files before basis_mode: auto when they store tabulated functions
    assert header_options({"max_degree": 3, "pca_max": 2}) == (
        "auto", {"max_degree": 3, "pca_components": 2})
    assert header_options({"max_degree": 5}) == ("poly", {"max_degree": 5, "pca_components": 1})
