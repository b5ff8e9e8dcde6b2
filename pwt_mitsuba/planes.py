"""Coefficient planes of a compressed BTF view, in one form for every ``.pwt`` kind.

Every kind stored in a ``.pwt`` file is linear in a small set of light basis
functions: for view ``i``,

    value(x, y, light)[c] = sum_j M[c][j] * sum_k b_k(light) * P[k, j](x, y)

where ``P`` are the **coefficient planes** (images in the file's colour space),
``b_k`` the light basis (bivariate polynomials in the paraboloid light
coordinates for ``pwt``, Malzbender's biquadratic in the light's (x, y) for
PTM, tabulated per-light weights for per-view PCA) and ``M`` the colour matrix
to linear RGB.  ``ptm-lrgb`` multiplies a luminance polynomial by per-texel RGB
instead: ``value[c] = (sum_k b_k L_k(x, y)) * rgb_c(x, y)``.

:func:`view_planes` returns ``P`` (dequantised and, for ``pwt``, wavelet
reconstructed: the inverse transform precomputed on the polynomial
coefficients) as a compute-backend tensor ``[n_planes, H, W]``, which is what
the ``pwt`` plugin turns into mipmapped textures.

Every function here asks the file's kind (:mod:`pwt_mitsuba.kinds`, ``f.kind``):
a new kind only has to implement ``plane_layout``, ``view_planes`` and
``tabulated_functions`` there.

Example
-------
>>> from pwt_mitsuba.kinds import PTMRGBKind
>>> PTMRGBKind().plane_layout()["n_planes"]
18
"""

from __future__ import annotations

import struct

from .errors import BTFError

__all__ = ["view_planes", "plane_layout", "tabulated_functions", "pca_weights"]


def plane_layout(f) -> dict:
    """How the planes of file ``f`` (a :class:`~pwt_mitsuba.pwtfile.PWTBTF`) are ordered.

    Returns a dict with ``kind``, ``n_basis`` (light basis functions),
    ``n_colour`` (colour channels per basis function) and ``n_planes``.
    For ``ptm-lrgb`` the last 3 planes are the RGB planes; for ``pca`` basis
    function 0 is the mean (b_0 = 1); for ``pwt`` the ``n_basis`` polynomials
    come first, then the file's ``pca_max`` tabulated functions (per view).
    """
    return f.kind.plane_layout()


def view_planes(f, i: int):
    """Coefficient planes of view ``i``: tensor ``[n_planes, H, W]`` (see module doc).

    Plane order: basis function major, colour channel minor (``k * n_colour + j``).
    """
    try:
        return f.kind.view_planes(i)
    except (struct.error, ValueError) as e:
        raise BTFError(f.path, f"view {i} block is malformed ({e})") from None


def tabulated_functions(f, i: int) -> tuple:
    """The tabulated light functions of view ``i``: ``(K, values flat [light][K])``.

    ``pca`` files: the per-light weights of the eigen-images; ``pwt`` files:
    the view's principal light functions, padded with zeros to the file's
    ``pca_max``; other kinds: ``(0, [])``.
    """
    return f.kind.tabulated_functions(i)


def pca_weights(f, i: int) -> list:
    """PCA only: the per-light weights of view ``i``, flat ``[light][K]``."""
    return f.kind.weights(f.kind.payload(i))
