"""The texel corners of a periodic lookup, the same in every store of both BSDFs.

:func:`bilinear_footprint` gives the 4 texels of a bilinear lookup and their weights,
:func:`stochastic_footprint` one of them chosen by its weight (``filter_type``
stochastic); the ``_scalar`` versions compute one lane with Python numbers.  Texel
centres at ``x = u * w - 0.5`` (Dr.Jit's ``Texture`` convention), wrapping at the
edges.  Must be called after ``mi.set_variant``.
"""

from __future__ import annotations

import drjit as dr
import mitsuba as mi

__all__ = ["bilinear_footprint", "bilinear_footprint_scalar", "stochastic_footprint",
           "stochastic_footprint_scalar"]


def bilinear_footprint(u, v, w, h, base=0):
    """The 4 texels of a periodic bilinear lookup and their weights (JIT variants).

    ``(u, v)`` in [0, 1)^2 on a ``w`` x ``h`` image (ints or per-lane ``UInt32``)
    whose texel ``(x, y)`` is record ``base + y * w + x``; texel centres at
    ``x = u * w - 0.5`` (Dr.Jit's ``Texture`` convention), wrapping at the edges.
    Returns ``((index, weight), ...)`` for the corners (x0, y0), (x1, y0),
    (x0, y1), (x1, y1).  Both stores of the ``btf`` BSDF (raw texels and
    factors) and the ``pwt`` store use it, so they read the same corners with
    the same weights.
    """
    x = u * mi.Float(w) - 0.5
    y = v * mi.Float(h) - 0.5
    xf, yf = dr.floor(x), dr.floor(y)
    fx, fy = x - xf, y - yf
    wi, hi = mi.Int32(w), mi.Int32(h)
    x0, y0 = mi.Int32(xf), mi.Int32(yf)
    x0 = dr.select(x0 < 0, x0 + wi, dr.select(x0 >= wi, x0 - wi, x0))
    y0 = dr.select(y0 < 0, y0 + hi, dr.select(y0 >= hi, y0 - hi, y0))
    x1 = dr.select(x0 + 1 >= wi, 0, x0 + 1)
    y1 = dr.select(y0 + 1 >= hi, 0, y0 + 1)
    base = mi.UInt32(base)
    r0, r1 = base + mi.UInt32(y0) * w, base + mi.UInt32(y1) * w
    c0, c1 = mi.UInt32(x0), mi.UInt32(x1)
    gx, gy = 1.0 - fx, 1.0 - fy
    return ((r0 + c0, gx * gy), (r0 + c1, fx * gy), (r1 + c0, gx * fy), (r1 + c1, fx * fy))


def bilinear_footprint_scalar(u, v, w: int, h: int, base: int = 0):
    """:func:`bilinear_footprint` for one lane (scalar variants): Python ints and floats."""
    u, v = float(u), float(v)
    x, y = u * w - 0.5, v * h - 0.5
    xf, yf = int(dr.floor(x)), int(dr.floor(y))
    fx, fy = x - xf, y - yf
    x0, y0 = xf % w, yf % h
    x1, y1 = (x0 + 1) % w, (y0 + 1) % h
    gx, gy = 1.0 - fx, 1.0 - fy
    return ((base + y0 * w + x0, gx * gy), (base + y0 * w + x1, fx * gy),
            (base + y1 * w + x0, gx * fy), (base + y1 * w + x1, fx * fy))


def stochastic_footprint(u, v, w, h, base, rnd):
    """One corner of :func:`bilinear_footprint`, chosen with its bilinear weight (JIT).

    ``rnd = (rx, ry)``: uniform numbers in [0, 1); the column is x1 with
    probability fx (else x0), the row y1 with probability fy, so corner (x, y)
    is chosen with exactly its bilinear weight and the estimate weighs 1 (the
    expectation is the bilinear value).  Returns ``((index, 1.0),)``.
    """
    rx, ry = rnd
    x = u * mi.Float(w) - 0.5
    y = v * mi.Float(h) - 0.5
    xf, yf = dr.floor(x), dr.floor(y)
    wi, hi = mi.Int32(w), mi.Int32(h)
    xs = mi.Int32(xf) + dr.select(rx < x - xf, 1, 0)
    ys = mi.Int32(yf) + dr.select(ry < y - yf, 1, 0)
    xs = dr.select(xs < 0, xs + wi, dr.select(xs >= wi, xs - wi, xs))
    ys = dr.select(ys < 0, ys + hi, dr.select(ys >= hi, ys - hi, ys))
    return ((mi.UInt32(base) + mi.UInt32(ys) * w + mi.UInt32(xs), 1.0),)


def stochastic_footprint_scalar(u, v, w: int, h: int, base: int, rnd):
    """:func:`stochastic_footprint` for one lane (scalar variants)."""
    rx, ry = (float(r) for r in rnd)
    x, y = float(u) * w - 0.5, float(v) * h - 0.5
    xf, yf = int(dr.floor(x)), int(dr.floor(y))
    xs = (xf + (1 if rx < x - xf else 0)) % w
    ys = (yf + (1 if ry < y - yf else 0)) % h
    return ((base + ys * w + xs, 1.0),)
