"""Wavelet packet transforms: perfect reconstruction, known Haar values, addressing."""

import math

import drjit as dr
import numpy as np
import pytest

from pwt_mitsuba import compute as C
from pwt_mitsuba import wavelets as W
from pwt_mitsuba.errors import BTFError


def _maxabs(a):
    return float(dr.max(dr.abs(a), axis=None)[0])


def _rand(shape, seed=0):
    return C.from_numpy(np.random.default_rng(seed).standard_normal(shape))


@pytest.mark.parametrize("wavelet", W.WAVELETS)
@pytest.mark.parametrize("depth", [1, 2, 3])
def test_perfect_reconstruction(wavelet, depth):
    x = _rand((5, 32, 16, 3), seed=depth)
    c = W.wp_decompose(x, wavelet, depth)
    assert c.shape == (5, 4 ** depth, 32 >> depth, 16 >> depth, 3)
    y = W.wp_reconstruct(c, wavelet)
    assert y.shape == x.shape
    assert _maxabs(y.array - x.array) < 2e-5


def test_haar_level_matches_formula():
    a = np.random.default_rng(3).random((4, 6))
    c = np.asarray(W.wp_decompose(C.from_numpy(a[None, :, :, None]), "haar", 1))[0, :, :, :, 0]
    p00, p01, p10, p11 = a[0::2, 0::2], a[0::2, 1::2], a[1::2, 0::2], a[1::2, 1::2]
    np.testing.assert_allclose(c[0], (p00 + p01 + p10 + p11) / 2, atol=1e-6)      # a
    np.testing.assert_allclose(c[1], (p10 + p11 - p00 - p01) / 2, atol=1e-6)      # h: high along y
    np.testing.assert_allclose(c[2], (p01 + p11 - p00 - p10) / 2, atol=1e-6)      # v: high along x
    np.testing.assert_allclose(c[3], (p00 + p11 - p01 - p10) / 2, atol=1e-6)      # d


def test_haar_is_orthonormal():
    x = _rand((3, 16, 16, 2), seed=7)
    c = W.wp_decompose(x, "haar", 3)
    ex = float(dr.sum(x.array * x.array, axis=None)[0])
    ec = float(dr.sum(c.array * c.array, axis=None)[0])
    assert abs(ec / ex - 1.0) < 1e-5
    assert all(abs(w - 1.0) < 1e-5 for w in W.synthesis_weights("haar", 3))


@pytest.mark.parametrize("wavelet", W.WAVELETS)
def test_constant_image_goes_to_approximation_only(wavelet):
    x = C.full((2, 16, 16, 1), 0.75)
    c = np.asarray(W.wp_decompose(x, wavelet, 2))
    assert np.abs(c[:, 1:]).max() < 1e-5
    # the approximation is a constant: 0.75 times the low-pass DC gain, per axis and level
    assert np.ptp(c[:, 0]) < 1e-5
    if wavelet == "haar":
        np.testing.assert_allclose(c[:, 0], 0.75 * 2.0 ** 2, rtol=1e-5)


@pytest.mark.parametrize("wavelet", ["cdf53", "cdf97"])
def test_periodic_boundary_is_shift_equivariant(wavelet):
    # shifting the image by 2**depth texels (periodically) shifts every subband by one
    a = np.random.default_rng(5).random((16, 16))
    c0 = np.asarray(W.wp_decompose(C.from_numpy(a[None, :, :, None]), wavelet, 2))
    c1 = np.asarray(W.wp_decompose(C.from_numpy(np.roll(a, 4, axis=1)[None, :, :, None]), wavelet, 2))
    np.testing.assert_allclose(np.roll(c0, 1, axis=3), c1, atol=1e-5)


def test_partial_reconstruction_and_subband_addressing():
    x = _rand((2, 16, 16, 3), seed=11)
    c = W.wp_decompose(x, "cdf97", 2)
    part = W.wp_reconstruct(c, "cdf97", levels=1)
    assert part.shape == (2, 4, 8, 8, 3)
    ref = W.wp_decompose(x, "cdf97", 1)
    assert _maxabs(part.array - ref.array) < 1e-5
    paths = W.subband_paths(2)
    assert paths[:5] == ["aa", "ah", "av", "ad", "ha"] and len(paths) == 16
    assert all(W.subband_index(p) == i for i, p in enumerate(paths))
    sb = np.asarray(W.subband(c, "hv"))
    np.testing.assert_allclose(sb, np.asarray(c)[:, W.subband_index("hv")], atol=0)


def test_synthesis_weights_predict_error_energy():
    # an error on one subband becomes weights[s] times its energy in the image
    w = W.synthesis_weights("cdf53", 2)
    c = np.zeros((1, 16, 8, 8, 1), dtype=np.float32)
    e = np.random.default_rng(2).standard_normal((8, 8))
    s = W.subband_index("ah")
    c[0, s, :, :, 0] = e
    img = np.asarray(W.wp_reconstruct(C.from_numpy(c), "cdf53"))
    ratio = (img ** 2).sum() / (e ** 2).sum()
    assert abs(ratio - w[s]) < 0.35 * w[s]      # exact for white noise in expectation
    assert w[0] > 1.5 and math.isfinite(sum(w))


def test_bad_shapes_and_names():
    with pytest.raises(BTFError, match="divisible"):
        W.wp_decompose(C.zeros((1, 12, 12, 1)), "haar", 3)
    with pytest.raises(BTFError, match="unknown wavelet"):
        W.wp_decompose(C.zeros((1, 8, 8, 1)), "db4", 1)
    with pytest.raises(BTFError, match="power of 4"):
        W.wp_reconstruct(C.zeros((1, 3, 2, 2, 1)), "haar")
    assert W.max_depth(64, 48) == 4
