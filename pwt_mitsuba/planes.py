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

Example
-------
>>> spec_names = ("pwt", "ptm-rgb", "ptm-lrgb", "pca")
>>> all(k in spec_names for k in ("pwt", "pca"))
True
"""

from __future__ import annotations

import struct

import drjit as dr

from . import compute as C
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
    if f.kind == "pwt":
        return {"kind": "pwt", "n_basis": f.n_funcs, "n_colour": 3, "n_planes": 3 * f.n_funcs}
    if f.kind == "ptm-rgb":
        return {"kind": "ptm-rgb", "n_basis": 6, "n_colour": 3, "n_planes": 18}
    if f.kind == "ptm-lrgb":
        return {"kind": "ptm-lrgb", "n_basis": 6, "n_colour": 1, "n_planes": 9}
    if f.kind == "pca":
        k = f.components
        return {"kind": "pca", "n_basis": k + 1, "n_colour": 3, "n_planes": 3 * (k + 1)}
    raise BTFError(f.path, f"unknown kind {f.kind!r}")


def _u8(blob, offset, count):
    import numpy as np
    return C.Float(np.frombuffer(blob, dtype=np.uint8, offset=offset, count=count)
                   .astype(np.float32))


def view_planes(f, i: int):
    """Coefficient planes of view ``i``: tensor ``[n_planes, H, W]`` (see module doc).

    Plane order: basis function major, colour channel minor (``k * n_colour + j``).
    """
    hw = f.width * f.height
    lay = plane_layout(f)
    if f.kind == "pwt":
        c = f.coefficients(i)                                # [nb, 3, H, W]
        return C.TensorXf(c.array, shape=(lay["n_planes"], f.height, f.width))
    blob = f._block(i)
    try:
        if f.kind in ("ptm-rgb", "ptm-lrgb"):
            sc = struct.unpack_from("<6f", blob, 0)
            bi = struct.unpack_from("<6i", blob, 24)
            scale, bias = C.Float(sc), C.Float([float(b) for b in bi])
            if f.kind == "ptm-rgb":
                raw = _u8(blob, 48, 18 * hw)                 # [3][hw][6]
                p = dr.arange(C.UInt32, 18 * hw)             # plane-major output [6][3][hw]
                k = p // (3 * hw)
                r = p - k * (3 * hw)
                ch = r // hw
                t = r - ch * hw
                v = dr.gather(C.Float, raw, (ch * hw + t) * 6 + k)
                out = (v - dr.gather(C.Float, bias, k)) * dr.gather(C.Float, scale, k)
                return C.TensorXf(out, shape=(18, f.height, f.width))
            (rgb_scale,) = struct.unpack_from("<f", blob, 48)
            lum = _u8(blob, 52, 6 * hw)                      # [hw][6]
            rgb = _u8(blob, 52 + 6 * hw, 3 * hw)             # [hw][3]
            p = dr.arange(C.UInt32, 6 * hw)
            k = p // hw
            t = p - k * hw
            L = (dr.gather(C.Float, lum, t * 6 + k) - dr.gather(C.Float, bias, k)) \
                * dr.gather(C.Float, scale, k)
            p3 = dr.arange(C.UInt32, 3 * hw)
            ch = p3 // hw
            t3 = p3 - ch * hw
            R = dr.gather(C.Float, rgb, t3 * 3 + ch) * (rgb_scale / 255.0)
            out = dr.zeros(C.Float, 9 * hw)
            dr.scatter(out, L, p)
            dr.scatter(out, R, 6 * hw + p3)
            return C.TensorXf(out, shape=(9, f.height, f.width))
        # pca: mean + K eigen-images, u8 [K+1][row][column][rgb] with scale/bias per image
        (k,) = struct.unpack_from("<I", blob, 0)
        sc = struct.unpack_from(f"<{k + 1}f", blob, 4)
        bi = struct.unpack_from(f"<{k + 1}f", blob, 4 + 4 * (k + 1))
        off = 4 + 8 * (k + 1) + 4 * f.n_lights * k
        raw = _u8(blob, off, (k + 1) * hw * 3)
        p = dr.arange(C.UInt32, (k + 1) * 3 * hw)           # [K+1][3][hw]
        j = p // (3 * hw)
        r = p - j * (3 * hw)
        ch = r // hw
        t = r - ch * hw
        v = dr.gather(C.Float, raw, (j * hw + t) * 3 + ch)
        out = v * dr.gather(C.Float, C.Float(sc), j) + dr.gather(C.Float, C.Float(bi), j)
        return C.TensorXf(out, shape=(3 * (k + 1), f.height, f.width))
    except (struct.error, ValueError) as e:
        raise BTFError(f.path, f"view {i} block is malformed ({e})") from None


def tabulated_functions(f, i: int) -> tuple:
    """The tabulated light functions of view ``i``: ``(K, values flat [light][K])``.

    ``pca`` files: the per-light weights of the eigen-images; ``pwt`` files:
    the view's principal light functions, padded with zeros to the file's
    ``pca_max``; other kinds: ``(0, [])``.
    """
    if f.kind == "pca":
        return f.components, pca_weights(f, i)
    if f.kind == "pwt" and f.pca_max:
        k, funcs = f.pca_functions(i)
        K, L = f.pca_max, f.n_lights
        return K, [funcs[t * L + l] if t < k else 0.0 for l in range(L) for t in range(K)]
    return 0, []


def pca_weights(f, i: int) -> list:
    """PCA only: the per-light weights of view ``i``, flat ``[light][K]``."""
    blob = f._block(i)
    (k,) = struct.unpack_from("<I", blob, 0)
    return list(struct.unpack_from(f"<{f.n_lights * k}f", blob, 4 + 8 * (k + 1)))
