"""Mipmapped coefficient atlases for the ``pwt`` BSDF.

All views' coefficient planes go into **one** half-float texture: mip level
``l`` of every view is a tile of ``(H >> l) x (W >> l)`` texels plus a
one-texel periodic border, the tiles of one level form a grid (``cols``
views per row), and the levels' grids are stacked vertically.  One texture
lookup then reads any view at any level, with bilinear filtering that wraps
inside the tile.

The coarse levels are **partial reconstructions of the wavelet tree**: level
``l`` is the low-pass band of ``l`` analysis steps of the file's own wavelet,
divided by 2**l.  For a perfect-reconstruction wavelet this equals
reconstructing only the top of the stored packet tree (analysis undoes
synthesis exactly), and it is a better minification than box-filtered
mipmaps; PTM and PCA files (no wavelet) use Haar, i.e. box filtering.

Example
-------
>>> lay = MipLayout(n_views=5, height=8, width=4, levels=3)
>>> lay.cols, lay.level_h, lay.atlas_w, lay.atlas_h
(3, [8, 4, 2], 18, 40)
"""

from __future__ import annotations

import math

import drjit as dr

from .. import compute as C
from .. import wavelets

__all__ = ["MipLayout", "mip_chain", "build_mip_atlas", "max_levels"]


def max_levels(height: int, width: int) -> int:
    """Number of mip levels down to a 1-texel side (sizes halve while even)."""
    n = 1
    h, w = height, width
    while h % 2 == 0 and w % 2 == 0 and h > 1 and w > 1:
        h, w = h // 2, w // 2
        n += 1
    return n


class MipLayout:
    """Where each (view, level) tile lies in the atlas."""

    def __init__(self, n_views: int, height: int, width: int, levels: int):
        self.n_views, self.height, self.width, self.levels = n_views, height, width, levels
        self.cols = int(math.ceil(math.sqrt(n_views)))
        self.rows = int(math.ceil(n_views / self.cols))
        self.level_h = [max(height >> l, 1) for l in range(levels)]
        self.level_w = [max(width >> l, 1) for l in range(levels)]
        self.level_y0 = []
        y = 0
        for l in range(levels):
            self.level_y0.append(y)
            y += self.rows * (self.level_h[l] + 2)
        self.atlas_h = y
        self.atlas_w = self.cols * (width + 2)

    def tile_origin(self, view: int, level: int):
        r, c = divmod(view, self.cols)
        return (self.level_y0[level] + r * (self.level_h[level] + 2),
                c * (self.level_w[level] + 2))


def mip_chain(planes, levels: int, wavelet: str):
    """``[P, H, W]`` planes -> list of ``levels`` tensors ``[P, H >> l, W >> l]``."""
    out = [planes]
    cur = planes
    for _ in range(1, levels):
        p, h, w = cur.shape
        c = wavelets.wp_decompose(C.TensorXf(cur.array, shape=(p, h, w, 1)), wavelet, 1)
        # subband 0 of each plane ([P, 4, h/2, w/2, 1]) is the low-pass band; /2 keeps the mean
        n = (h // 2) * (w // 2)
        idx = dr.arange(C.UInt32, p * n)
        k = idx // n
        low = dr.gather(C.Float, c.array, k * (4 * n) + (idx - k * n)) * 0.5
        cur = C.TensorXf(low, shape=(p, h // 2, w // 2))
        dr.eval(cur)
        out.append(cur)
    return out


def build_mip_atlas(layout: MipLayout, chains, channels: int):
    """Assemble the atlas (flat, row-major ``[atlas_h][atlas_w][channels]``).

    ``chains[v][l]`` is the ``[P, h_l, w_l]`` tensor of view ``v`` at level
    ``l``; planes beyond ``P`` (padding up to ``channels``) stay zero.
    """
    total = dr.zeros(C.Float, layout.atlas_h * layout.atlas_w * channels)
    for v, chain in enumerate(chains):
        for l, t in enumerate(chain):
            p, h, w = t.shape
            ph, pw = h + 2, w + 2
            y0, x0 = layout.tile_origin(v, l)
            idx = dr.arange(C.UInt32, ph * pw * p)
            k = idx % p
            col = (idx // p) % pw
            row = idx // (p * pw)
            x = C.UInt32((C.Int32(col) - 1 + w) % w)
            y = C.UInt32((C.Int32(row) - 1 + h) % h)
            val = dr.gather(C.Float, t.array, (k * h + y) * w + x)
            dst = ((y0 + row) * layout.atlas_w + x0 + col) * channels + k
            dr.scatter(total, val, dst)
        dr.eval(total)
    return total
