"""Procedural patterns of the built-in materials, as Dr.Jit arrays over all texels.

Periodic over the unit tile (``u, v`` in [0, 1)): lattices and bilinear
lookups (:func:`lattice`, :func:`sample`), deterministic hashes
(:func:`rand`, :func:`rand_scalar`), jittered-grid Voronoi cells
(:func:`cells`), sums of cosines (:func:`waves`) and blends.

>>> u, v = lattice(2, 2, 0.5)
>>> C.to_numpy(u).tolist(), C.to_numpy(v).tolist()
([0.25, 0.75, 0.25, 0.75], [0.25, 0.25, 0.75, 0.75])
>>> float(rand(1, 2)[0]) == rand_scalar(1, 2)
True
"""

from __future__ import annotations

import math

import drjit as dr

from pwt_mitsuba import compute as C

__all__ = ["lattice", "sample", "hash32", "rand", "rand_scalar", "frac", "cells", "waves",
           "smoothstep", "mix"]


def lattice(rows: int, cols: int, offset: float):
    """u, v of a rows x cols lattice (row-major, v along rows), as Floats."""
    k = dr.arange(C.UInt32, rows * cols)
    i = k % cols
    j = k // cols
    return (C.Float(i) + offset) / cols, (C.Float(j) + offset) / rows


def sample(tensor, u, v, channels: int):
    """Bilinear, periodic lookup of a [rows, cols(, channels)] tensor at (u, v)."""
    rows, cols = tensor.shape[0], tensor.shape[1]
    flat = tensor.array
    x = u * cols
    y = v * rows
    x0f = dr.floor(x)
    y0f = dr.floor(y)
    fx = x - x0f
    fy = y - y0f
    x0 = C.Int32(x0f)
    y0 = C.Int32(y0f)

    def wrap(a, n):
        return C.UInt32(((a % n) + n) % n)

    xa, xb = wrap(x0, cols), wrap(x0 + 1, cols)
    ya, yb = wrap(y0, rows), wrap(y0 + 1, rows)
    out = []
    for c in range(channels):
        def g(yy, xx):
            return dr.gather(C.Float, flat, (yy * cols + xx) * channels + c)
        out.append((g(ya, xa) * (1 - fx) + g(ya, xb) * fx) * (1 - fy)
                   + (g(yb, xa) * (1 - fx) + g(yb, xb) * fx) * fy)
    return out


def hash32(x):
    """32-bit integer hash (lowbias32) of UInt32 arrays."""
    x = C.UInt32(x)
    x ^= x >> 16
    x *= 0x7FEB352D
    x ^= x >> 15
    x *= 0x846CA68B
    x ^= x >> 16
    return x


def rand(*keys):
    """Deterministic uniform [0, 1) Floats from integer keys (arrays or ints)."""
    h = C.UInt32(0x9E3779B9)
    for k in keys:
        h = hash32(h ^ C.UInt32(k))
    return C.Float(h >> 8) * (1.0 / (1 << 24))


def rand_scalar(*keys) -> float:
    """:func:`rand` for Python ints (same hash), returning a Python float."""
    def h32(x):
        x &= 0xFFFFFFFF
        x ^= x >> 16
        x = (x * 0x7FEB352D) & 0xFFFFFFFF
        x ^= x >> 15
        x = (x * 0x846CA68B) & 0xFFFFFFFF
        x ^= x >> 16
        return x
    h = 0x9E3779B9
    for k in keys:
        h = h32(h ^ (int(k) & 0xFFFFFFFF))
    return (h >> 8) / float(1 << 24)


def frac(x):
    return x - dr.floor(x)


def cells(u, v, n: int, seed: int, jitter: float = 0.8):
    """Periodic jittered-grid Voronoi on an n x n lattice.

    Returns (F1, F2, cell_id, dx, dy): nearest and second-nearest feature
    distances (in tile widths), the nearest cell's index (cy * n + cx) and the
    offset from the nearest feature point.
    """
    gx = u * n
    gy = v * n
    cx = dr.floor(gx)
    cy = dr.floor(gy)
    big = C.Float(1e9)
    f1 = dr.zeros(C.Float, dr.width(u)) + big
    f2 = dr.zeros(C.Float, dr.width(u)) + big
    cid = dr.zeros(C.UInt32, dr.width(u))
    ddx = dr.zeros(C.Float, dr.width(u))
    ddy = dr.zeros(C.Float, dr.width(u))
    for oy in (-1, 0, 1):
        for ox in (-1, 0, 1):
            nx = cx + ox
            ny = cy + oy
            wx = C.UInt32(nx - dr.floor(nx / n) * n)
            wy = C.UInt32(ny - dr.floor(ny / n) * n)
            px = nx + 0.5 + jitter * (rand(seed, wx, wy, 1) - 0.5)
            py = ny + 0.5 + jitter * (rand(seed, wx, wy, 2) - 0.5)
            dx = (gx - px) / n
            dy = (gy - py) / n
            d = dr.sqrt(dx * dx + dy * dy)
            nearer = d < f1
            f2 = dr.select(nearer, f1, dr.minimum(f2, d))
            f1 = dr.select(nearer, d, f1)
            cid = dr.select(nearer, wy * n + wx, cid)
            ddx = dr.select(nearer, dx, ddx)
            ddy = dr.select(nearer, dy, ddy)
    return f1, f2, cid, ddx, ddy


def waves(coord, count: int, fmin: int, fmax: int, seed: int):
    """Sum of ``count`` periodic cosines with integer frequencies in [fmin, fmax]
    and 1/f amplitudes; normalised to a peak of about 1."""
    acc = dr.zeros(C.Float, dr.width(coord))
    norm = 0.0
    for k in range(count):
        f = fmin + int(rand_scalar(seed, k, 7) * (fmax - fmin + 1))
        ph = rand_scalar(seed, k, 8) * 2.0 * math.pi
        a = 1.0 / f
        acc += a * dr.cos(2.0 * math.pi * f * coord + ph)
        norm += a
    return acc / norm


def smoothstep(e0, e1, x):
    t = dr.clip((x - e0) / (e1 - e0), 0.0, 1.0)
    return t * t * (3.0 - 2.0 * t)


def mix(a, b, t):
    return a + (b - a) * t
