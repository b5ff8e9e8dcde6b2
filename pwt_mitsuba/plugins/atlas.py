"""Tiled texture atlases with a one-texel periodic border.

Both plugins keep many small images (BTF images, coefficient planes) in one
texture: tile ``k`` of a ``rows x cols`` grid holds an ``h x w`` image plus a
one-texel border copied from the opposite edge, so hardware-style bilinear
filtering inside a tile wraps periodically (textures tile) without bleeding
into the neighbouring tile.

:func:`build_atlas` assembles the atlas from ``[n, h, w, c]`` tensors with
one gather per row of tiles (no loops over texels); :func:`tile_coords` gives
the atlas coordinates of a texture coordinate inside a tile.
"""

from __future__ import annotations

import drjit as dr

from .. import compute as C

__all__ = ["build_atlas", "tile_coords", "padded"]


def padded(h: int, w: int):
    """Size of a tile with its border."""
    return h + 2, w + 2


def atlas_row(images, h: int, w: int, c: int):
    """One row of tiles from a compute-backend tensor ``[n, h, w, c]``.

    Returns a flat float array of ``(h + 2) * n * (w + 2) * c`` values, row-major
    ``[row][column][channel]``.
    """
    n = images.shape[0]
    ph, pw = padded(h, w)
    W = n * pw
    idx = dr.arange(C.UInt32, ph * W * c)
    ch = idx % c
    col = (idx // c) % W
    row = idx // (c * W)
    k = col // pw
    x = (C.Int32(col % pw) - 1 + w) % w
    y = (C.Int32(row) - 1 + h) % h
    src = ((k * h + C.UInt32(y)) * w + C.UInt32(x)) * c + ch
    return dr.gather(C.Float, images.array, src)


def build_atlas(rows, h: int, w: int, c: int):
    """Stack rows of tiles (an iterable of ``[n, h, w, c]`` tensors, same n).

    Returns ``(flat_values, atlas_height, atlas_width)`` on the compute backend.
    """
    blocks = []
    n = None
    for r in rows:
        if n is None:
            n = r.shape[0]
        elif r.shape[0] != n:
            raise ValueError("atlas rows of different lengths")
        blk = atlas_row(r, h, w, c)
        dr.eval(blk)
        blocks.append(blk)
    ph, pw = padded(h, w)
    total = dr.zeros(C.Float, len(blocks) * ph * n * pw * c)
    size = ph * n * pw * c
    for i, b in enumerate(blocks):
        dr.scatter(total, b, i * size + dr.arange(C.UInt32, size))
    dr.eval(total)
    return total, len(blocks) * ph, n * pw


def tile_coords(u, v, row, col, h: int, w: int, atlas_h: int, atlas_w: int):
    """Normalised atlas coordinates of tile-local (u, v) in [0, 1) of tile (row, col).

    Works on any Dr.Jit float/uint types (the active variant's inside plugins).
    """
    ph, pw = padded(h, w)
    x = (col * pw + 1 + u * w) / atlas_w
    y = (row * ph + 1 + v * h) / atlas_h
    return x, y
