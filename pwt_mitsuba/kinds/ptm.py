"""Kinds ``ptm-rgb`` and ``ptm-lrgb``: Polynomial Texture Maps (Malzbender 2001).

Their header (:func:`ptm_header`), view blocks (:func:`ptm_block`) and the classes
that read them.
"""

from __future__ import annotations

import struct

import drjit as dr

from .. import compute as C
from ..errors import BTFError
from .base import Kind, _u8, base_header


class _PTMKind(Kind):
    """The PTM kinds: Malzbender's biquadratic in the light vector's (x, y);
    block ``f32 scale[6], i32 bias[6]``, coefficient = scale[k] * (byte - bias[k])."""

    layout = ""

    def _scale_bias(self, blob):
        return struct.unpack_from("<6f", blob, 0), struct.unpack_from("<6i", blob, 24)

    def render_basis(self, u, v):
        import mitsuba as mi
        # back to the unit vector's (x, y) for Malzbender's basis
        r2 = u * u + v * v
        x, y = 2 * u / (1 + r2), 2 * v / (1 + r2)
        return [x * x, y * y, x * y, x, y, mi.Float(1.0)]


class PTMRGBKind(_PTMKind):
    """``ptm-rgb``: 6 coefficient bytes per texel and channel (18 B/texel)."""

    name = "ptm-rgb"
    layout = "f32 scale[6], i32 bias[6], u8 coefficients[channel][row][column][6]"

    def block_size(self):
        return 48 + 18 * self.width * self.height

    def n_basis_planes(self):
        return 6, 3

    def eval_view(self, i, blob, lights):
        hw = self.height * self.width
        sc, bi = self._scale_bias(blob)
        Q = self.light_matrix(lights)                                   # [n, 6]
        n = len(lights)
        raw = _u8(blob, 48)
        k = dr.arange(C.UInt32, 18 * hw) % 6
        coef = (raw - dr.gather(C.Float, C.Float(bi), k)) * dr.gather(C.Float, C.Float(sc), k)
        # [3][hw][6] -> [6, 3*hw]
        p = dr.arange(C.UInt32, 18 * hw)
        kk = p // (3 * hw)
        t = p - kk * (3 * hw)
        cm = dr.gather(C.Float, coef, t * 6 + kk)
        y = dr.matmul(Q, C.TensorXf(cm, shape=(6, 3 * hw)))             # [n, 3(ch) * hw]
        p = dr.arange(C.UInt32, n * hw * 3)
        c = p % 3
        q = p // 3
        l = q // hw
        tt = q - l * hw
        out = dr.gather(C.Float, y.array, l * (3 * hw) + c * hw + tt)
        return C.TensorXf(out, shape=(n, self.height, self.width, 3))

    def view_planes(self, i):
        hw = self.width * self.height
        blob = self.payload(i)
        sc, bi = self._scale_bias(blob)
        scale, bias = C.Float(sc), C.Float([float(b) for b in bi])
        raw = _u8(blob, 48, 18 * hw)                                    # [3][hw][6]
        p = dr.arange(C.UInt32, 18 * hw)                                # plane-major [6][3][hw]
        k = p // (3 * hw)
        r = p - k * (3 * hw)
        ch = r // hw
        t = r - ch * hw
        v = dr.gather(C.Float, raw, (ch * hw + t) * 6 + k)
        out = (v - dr.gather(C.Float, bias, k)) * dr.gather(C.Float, scale, k)
        return C.TensorXf(out, shape=(18, self.height, self.width))


class PTMLRGBKind(_PTMKind):
    """``ptm-lrgb``: a luminance PTM times a per-texel RGB colour (9 B/texel);
    planes: 6 luminance coefficients, then the 3 RGB planes (always stored)."""

    name = "ptm-lrgb"
    layout = "f32 scale[6], i32 bias[6], f32 rgb_scale, u8 luminance[row][column][6], " \
             "u8 rgb[row][column][3]"
    always_stored = (6, 7, 8)
    #: luminance (accumulator 0) times RGB (1-3): independent texels when stochastic
    stochastic_groups = ((0,), (1, 2, 3))

    def block_size(self):
        return 52 + 9 * self.width * self.height

    def n_basis_planes(self):
        return 6, 1

    def plane_layout(self):
        return {"kind": self.name, "n_basis": 6, "n_colour": 1, "n_planes": 9}

    def eval_view(self, i, blob, lights):
        hw = self.height * self.width
        sc, bi = self._scale_bias(blob)
        Q = self.light_matrix(lights)                                   # [n, 6]
        n = len(lights)
        (rgb_scale,) = struct.unpack_from("<f", blob, 48)
        lum = _u8(blob, 52, 6 * hw)
        rgb = _u8(blob, 52 + 6 * hw, 3 * hw) * (rgb_scale / 255.0)
        k = dr.arange(C.UInt32, 6 * hw) % 6
        coef = (lum - dr.gather(C.Float, C.Float(bi), k)) * dr.gather(C.Float, C.Float(sc), k)
        p = dr.arange(C.UInt32, 6 * hw)
        kk = p // hw
        cm = dr.gather(C.Float, coef, (p - kk * hw) * 6 + kk)
        lm = dr.matmul(Q, C.TensorXf(cm, shape=(6, hw)))                # [n, hw]
        p = dr.arange(C.UInt32, n * hw * 3)
        q = p // 3
        out = dr.gather(C.Float, lm.array, q) * dr.gather(C.Float, rgb, p % (3 * hw))
        return C.TensorXf(out, shape=(n, self.height, self.width, 3))

    def view_planes(self, i):
        hw = self.width * self.height
        blob = self.payload(i)
        sc, bi = self._scale_bias(blob)
        scale, bias = C.Float(sc), C.Float([float(b) for b in bi])
        (rgb_scale,) = struct.unpack_from("<f", blob, 48)
        lum = _u8(blob, 52, 6 * hw)                                     # [hw][6]
        rgb = _u8(blob, 52 + 6 * hw, 3 * hw)                            # [hw][3]
        p = dr.arange(C.UInt32, 6 * hw)
        k = p // hw
        t = p - k * hw
        lv = (dr.gather(C.Float, lum, t * 6 + k) - dr.gather(C.Float, bias, k)) \
            * dr.gather(C.Float, scale, k)
        p3 = dr.arange(C.UInt32, 3 * hw)
        ch = p3 // hw
        t3 = p3 - ch * hw
        rv = dr.gather(C.Float, rgb, t3 * 3 + ch) * (rgb_scale / 255.0)
        out = dr.zeros(C.Float, 9 * hw)
        dr.scatter(out, lv, p)
        dr.scatter(out, rv, 6 * hw + p3)
        return C.TensorXf(out, shape=(9, self.height, self.width))

    def plane_factors(self, plane_ids, b):
        """Accumulator 0: the luminance polynomial; 1-3: the RGB planes (factor 1)."""
        return [(0, b[k]) if k < 6 else (k - 5, 1.0) for k in plane_ids]

    def texel_value(self, views, b, accumulate, tabulated):
        """Luminance polynomial times RGB, per view (not linear across views)."""
        import mitsuba as mi
        result = mi.Color3f(0.0)
        for vi, wv in views:
            acc = [mi.Float(0.0) for _ in range(4)]
            accumulate(acc, vi, 1.0, b)
            result += wv * acc[0] * mi.Color3f(acc[1], acc[2], acc[3])
        return result


# -- writing ------------------------------------------------------------------------
def ptm_header(*, name, width, height, view_dirs, light_dirs, kind="ptm-rgb",
               cosine_included=True, meta=None, sampling=None):
    """Header of a ``ptm-rgb`` / ``ptm-lrgb`` file."""
    spec = {c.name: c for c in (PTMRGBKind, PTMLRGBKind)}.get(kind)
    if spec is None:
        raise BTFError(None, f"unknown PTM kind {kind!r}")
    h = base_header(kind, name, width, height, view_dirs, light_dirs, cosine_included, meta,
                    sampling)
    h.update({"light_coords": "ptm-xy", "codec": "none", "layout": spec.layout})
    return h


def ptm_block(scales, biases, coeff_bytes: bytes, rgb_scale=None, rgb_bytes: bytes = b"") -> bytes:
    """One PTM view block (``ptm-lrgb`` when ``rgb_scale`` is given)."""
    out = struct.pack("<6f6i", *[float(s) for s in scales], *[int(b) for b in biases])
    if rgb_scale is not None:
        out += struct.pack("<f", float(rgb_scale))
    return out + bytes(coeff_bytes) + bytes(rgb_bytes)
