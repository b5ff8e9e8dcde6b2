"""Colour of the measured BSDFs in the active variant's ``Spectrum`` type.

The ``btf`` and ``pwt`` BSDFs compute a linear-sRGB value (``mi.Color3f``);
:func:`from_rgb` turns it into what the variant's integrator expects:

* ``rgb`` variants: the RGB value itself;
* ``mono`` variants: its luminance (``mi.luminance``);
* ``spectral`` variants: Mitsuba's RGB-to-spectrum model (Jakob & Hanika
  2019) at the lookup's wavelengths ``si.wavelengths``, with Mitsuba's
  convention for *unbounded* RGB (its emitters, ``envmap`` and the volume
  grids): ``scale = 2 max(r, g, b)``, coefficients of ``rgb / scale`` (the
  brightest channel at 50 %, a smooth spectrum), the model's value times
  ``scale``.  The conversion is therefore linear in the value (``from_rgb(k
  rgb) = k from_rgb(rgb)``), with no break at 1, so BTF values above 1
  (highlights) need no clamping;
* ``polarized`` variants: the unpolarized value above wrapped as a
  depolarizing Mueller matrix (``mi.depolarizer``).

``mi.srgb_model_fetch`` is scalar-only from Python, so :class:`CoefficientTable`
does its lookup vectorised: Mitsuba's own coefficient table
(``mitsuba/data/srgb.coeff``, 3 x 64^3 entries of 3 coefficients, the nodes
``srgb_model_fetch`` interpolates) is read once per JIT variant into one
``mi.Float`` array and interpolated trilinearly exactly as ``rgb2spec_fetch``
does (same brightest-channel choice, same non-uniform brightness axis, same
weights), so the coefficients agree with ``mi.srgb_model_fetch`` to float
rounding (``tests/test_variants.py`` measures it on random colours); scalar
variants call ``mi.srgb_model_fetch`` itself.

Everything here must be called after ``mi.set_variant``.
"""

from __future__ import annotations

import os

import drjit as dr
import mitsuba as mi

from ..errors import BTFError

__all__ = ["from_rgb", "mode", "CoefficientTable", "coefficient_table", "coefficient_path"]

#: coefficients Mitsuba's ``srgb_model_fetch`` returns for black and for white
_BLACK_Z, _WHITE_Z = -8192.0, 8192.0


def mode() -> str:
    """Colour mode of the active variant: ``rgb``, ``mono`` or ``spectral``."""
    if mi.is_rgb:
        return "rgb"
    if mi.is_monochromatic:
        return "mono"
    if mi.is_spectral:
        return "spectral"
    raise BTFError(None, f"Mitsuba variant {mi.variant()!r}: unknown colour mode")


def coefficient_path() -> str:
    """Path of Mitsuba's RGB-to-spectrum coefficient table (``srgb.coeff``)."""
    import mitsuba
    return os.path.join(os.path.dirname(os.path.abspath(mitsuba.__file__)), "data", "srgb.coeff")


def _read_table(path: str):
    """``(res, scale[res], data[3, res, res, res, 3])`` of an ``rgb2spec`` table (numpy)."""
    import numpy as np
    try:
        with open(path, "rb") as f:
            raw = f.read()
    except OSError as e:
        raise BTFError(path, f"cannot read Mitsuba's RGB-to-spectrum table: {e.strerror}") from None
    if len(raw) < 8 or raw[:4] != b"SPEC":
        raise BTFError(path, "not an RGB-to-spectrum table (no 'SPEC' signature)")
    res = int(np.frombuffer(raw, np.uint32, 1, 4)[0])
    n = 3 * res ** 3 * 3
    if not 2 <= res <= 1024 or len(raw) < 8 + 4 * (res + n):
        raise BTFError(path, f"RGB-to-spectrum table truncated or of a bad resolution ({res})")
    scale = np.frombuffer(raw, np.float32, res, 8).astype(np.float64)
    data = np.frombuffer(raw, np.float32, n, 8 + 4 * res).reshape(3, res, res, res, 3)
    if not (np.all(np.isfinite(data)) and np.all(np.diff(scale) > 0)):
        raise BTFError(path, "RGB-to-spectrum table holds non-finite or unordered values")
    return res, scale, data


class CoefficientTable:
    """Vectorised ``mi.srgb_model_fetch`` over Mitsuba's coefficient table.

    JIT variants: the table as one ``mi.Float`` array (3 x 64^3 records of 3
    coefficients, 9 MiB), read per lane with the 8 trilinear corners gathered
    and weighted exactly as ``rgb2spec_fetch`` weights them (brightest channel,
    then the non-uniform brightness axis found by a fixed binary search over
    its 64 nodes).  Scalar variants call ``mi.srgb_model_fetch`` itself.
    """

    def __init__(self, path: str | None = None):
        self.path = path or coefficient_path()
        res, scale, data = _read_table(self.path)
        self.res = res
        self.jit = dr.is_jit_v(mi.Float)
        self.scale = mi.Float(scale) if self.jit else None
        self.data = mi.Float(data.reshape(-1)) if self.jit else None
        self.nbytes = int(data.size + scale.size) * 4 if self.jit else 0

    def _interval(self, z):
        """Largest ``k <= res - 2`` with ``scale[k] <= z`` (``rgb2spec_find_interval``)."""
        k = mi.UInt32(0)
        step = 1 << ((self.res - 2).bit_length() - 1)
        while step:                       # log2(res) gathers per lane, a loop over bits
            cand = k + step
            ok = (cand <= self.res - 2) & (dr.gather(mi.Float, self.scale,
                                                     dr.minimum(cand, self.res - 1)) <= z)
            k = dr.select(ok, cand, k)
            step >>= 1
        return k

    def fetch(self, rgb):
        """Model coefficients (``mi.Vector3f``) of ``rgb`` (``mi.Color3f``, components in [0, 1]),
        as ``mi.srgb_model_fetch`` computes them."""
        if not self.jit:
            return mi.Vector3f(mi.srgb_model_fetch(mi.ScalarColor3f(
                *(min(max(float(rgb[k]), 0.0), 1.0) for k in range(3)))))
        res = self.res
        r, g, b = (dr.clip(mi.Float(rgb[k]), 0.0, 1.0) for k in range(3))
        # brightest channel i (the last of equal ones, as rgb2spec_fetch); x, y: the next two
        i_b = (b >= g) & (b >= r)
        i_g = (g >= r) & (b < g)
        z = dr.select(i_b, b, dr.select(i_g, g, r))
        x = dr.select(i_b, r, dr.select(i_g, b, g))
        y = dr.select(i_b, g, dr.select(i_g, r, b))
        block = dr.select(i_b, mi.UInt32(2), dr.select(i_g, mi.UInt32(1), mi.UInt32(0)))
        f = (res - 1) / dr.maximum(z, 1e-30)
        x, y = x * f, y * f
        xi = dr.minimum(mi.UInt32(x), res - 2)
        yi = dr.minimum(mi.UInt32(y), res - 2)
        zi = self._interval(z)
        s0 = dr.gather(mi.Float, self.scale, zi)
        s1 = dr.gather(mi.Float, self.scale, zi + 1)
        x1, y1 = x - mi.Float(xi), y - mi.Float(yi)
        z1 = (z - s0) / (s1 - s0)
        x0, y0, z0 = 1.0 - x1, 1.0 - y1, 1.0 - z1
        rec = ((block * res + zi) * res + yi) * res + xi
        dy, dz = res, res * res

        def at(o):
            return dr.gather(mi.Vector3f, self.data, rec + o)

        c = (((at(0) * x0 + at(1) * x1) * y0 + (at(dy) * x0 + at(dy + 1) * x1) * y1) * z0
             + ((at(dz) * x0 + at(dz + 1) * x1) * y0
                + (at(dz + dy) * x0 + at(dz + dy + 1) * x1) * y1) * z1)
        # greys: the constant spectrum exactly, sigmoid(c2) = z (black and white: +-8192),
        # as Mitsuba's srgb_model_fetch special-cases them
        grey = (r == g) & (g == b)
        c2 = dr.select(z <= 0.0, _BLACK_Z, dr.select(
            z >= 1.0, _WHITE_Z, (z - 0.5) * dr.rsqrt(dr.maximum(z * (1.0 - z), 1e-30))))
        return mi.Vector3f(dr.select(grey, 0.0, c.x), dr.select(grey, 0.0, c.y),
                           dr.select(grey, c2, c.z))


_TABLES = {}


def coefficient_table() -> CoefficientTable:
    """The :class:`CoefficientTable` of the active variant (built on first use)."""
    variant = mi.variant()
    t = _TABLES.get(variant)
    if t is None:
        t = _TABLES[variant] = CoefficientTable()
    return t


def _model_eval(coeff, wavelengths):
    """``srgb_model_eval``: the sigmoid of the quadratic at ``wavelengths`` (nm)."""
    v = dr.fma(dr.fma(coeff.x, wavelengths, coeff.y), wavelengths, coeff.z)
    return dr.maximum(0.0, dr.fma(0.5 * v, dr.rsqrt(dr.fma(v, v, 1.0)), 0.5))


def from_rgb(rgb, si):
    """The variant's ``Spectrum`` for the linear-sRGB value ``rgb`` at interaction ``si``.

    ``rgb``: ``mi.Color3f`` (a reflectance-like quantity, any non-negative
    magnitude); ``si``: the lookup's interaction (its ``wavelengths`` are used
    in spectral variants).  See the module docstring for each colour mode.
    """
    m = mode()
    if m == "rgb":
        return rgb
    if m == "mono":
        value = mi.UnpolarizedSpectrum(mi.luminance(rgb))
    else:
        rgb = dr.maximum(mi.Color3f(rgb), 0.0)
        scale = 2.0 * dr.maximum(dr.maximum(rgb[0], rgb[1]), rgb[2])
        coeff = coefficient_table().fetch(rgb / dr.maximum(scale, 1e-8))
        value = _model_eval(coeff, mi.UnpolarizedSpectrum(si.wavelengths)) * scale
    if mi.is_polarized:
        return mi.depolarizer(value)
    return value
