"""Texel-major 8-bit planes with bilinear, periodic lookups: the principal-plane store.

The ``pwt`` BSDF's default store (:mod:`pwt_mitsuba.principal`) keeps ``k`` planes
per view as 8-bit integers (UNORM levels 0 .. 255), all planes of a texel side by
side, four per 32-bit word: ``[view][level][row][column][word]``, ``k / 4`` words a
texel, read with one packet gather per corner in JIT variants
(:class:`~pwt_mitsuba.plugins.packets.WordParts`) and split into bytes with integer
shifts.  The layout of levels and tiles, the texel-centre convention and the
footprints are the half-float store's (:class:`~pwt_mitsuba.plugins.texelstore.TexelStore`,
:mod:`~pwt_mitsuba.plugins.footprint`).  Scalar variants keep the bytes in a host
``bytes`` object and slice it.

A lookup returns the planes' levels blended over the footprint (floats, 0 .. 255);
the caller's table turns them into values.

Example
-------
>>> import mitsuba as mi
>>> mi.set_variant("scalar_rgb")
>>> from pwt_mitsuba import compute as C
>>> store = ByteStore(n_tiles=1, planes=4, height=2, width=2, levels=1)
>>> q = C.TensorXf(C.Float([0, 10, 20, 30] + [255] * 4 + [1, 2, 3, 4] + [0] * 4), shape=(4, 2, 2))
>>> store.write_tile(0, [q])
>>> [round(x, 3) for x in store.texel(0, 0.0, 0.25, 0.25)]     # texel (0, 0)
[0.0, 255.0, 1.0, 0.0]
>>> [round(x, 3) for x in store.texel(0, 0.0, 0.5, 0.5)]       # between all 4
[15.0, 255.0, 2.5, 0.0]
>>> store.nbytes()
16
"""

from __future__ import annotations

import drjit as dr
import mitsuba as mi

from .. import compute as C
from .packets import WordParts
from .texelstore import TexelStore, level_corners, level_records

__all__ = ["ByteStore"]


class ByteStore:
    """``n_tiles`` tiles of ``planes`` 8-bit planes at ``levels`` mip levels.

    Create it empty, then :meth:`write_tile` every tile (one view's levels at a time:
    only one tile is held as float32).
    """

    def __init__(self, n_tiles: int, planes: int, height: int, width: int, levels: int):
        self.n_tiles, self.planes, self.levels = n_tiles, planes, levels
        (_, self.level_h, self.level_w, self.level_offset, self.tile_texels,
         self.texels) = TexelStore.layout(n_tiles, planes, height, width, levels)
        self.words = (planes + 3) // 4
        self.jit = dr.is_jit_v(mi.Float)
        if self.jit:
            self.data = WordParts.zeros(self.texels, self.words)
        else:
            self.data = bytearray(self.texels * self.words * 4)
        self.lvl_rec = level_records(self)

    def write_tile(self, tile: int, levels) -> None:
        """Tile ``tile`` from ``levels[l]``: ``[planes, h_l, w_l]`` tensors of integer
        levels 0 .. 255 (float32, :func:`pwt_mitsuba.principal.quantise`)."""
        if not 0 <= tile < self.n_tiles:
            raise ValueError(f"byte store: tile {tile} of {self.n_tiles}")
        if len(levels) != self.levels:
            raise ValueError(f"byte store: {len(levels)} levels given, {self.levels} expected")
        k = self.planes
        for l, t in enumerate(levels):
            if tuple(t.shape) != (k, self.level_h[l], self.level_w[l]):
                raise ValueError(f"byte store: tile {tile} level {l} of shape "
                                 f"{tuple(t.shape)}, expected "
                                 f"{(k, self.level_h[l], self.level_w[l])}")
        for l, t in enumerate(levels):
            m = self.level_h[l] * self.level_w[l]
            vals = C.UInt32(dr.clip(t.array, 0.0, 255.0))
            first = tile * self.tile_texels + self.level_offset[l]
            if self.jit:
                def word(r, w, vals=vals, m=m):
                    r, w = C.UInt32(r), C.UInt32(w)
                    out = C.UInt32(0)
                    for b in range(4):
                        j = 4 * w + b
                        x = dr.gather(C.UInt32, vals, dr.minimum(j, k - 1) * m + r, j < k)
                        out = out | (dr.select(j < k, x, 0) << (8 * b))
                    return mi.UInt32(out)
                self.data.write(dr.opaque(mi.UInt32, first), m, word)
            else:
                n = self.words * 4
                idx = dr.arange(C.UInt32, m * n)
                texel, j = idx // n, idx % n
                x = dr.gather(C.UInt32, vals, dr.minimum(j, k - 1) * m + texel, j < k)
                x = dr.select(j < k, x, 0)
                self.data[first * n:(first + m) * n] = C.to_numpy(x, "uint8").tobytes()

    def write_tiles(self, tile: int, levels) -> None:
        """Tiles ``tile .. tile + n - 1`` from ``levels[l]``: ``[n, planes, h_l * w_l]``
        tensors of integer levels 0 .. 255 (float32,
        :func:`pwt_mitsuba.principal.quantise_views`); what :meth:`write_tile` writes
        for each tile, in one kernel (JIT variants) whatever ``n`` (the first tile is
        opaque, so every run of tiles reuses it)."""
        if len(levels) != self.levels:
            raise ValueError(f"byte store: {len(levels)} levels given, {self.levels} expected")
        n, k = levels[0].shape[0], self.planes
        if tile < 0 or tile + n > self.n_tiles:
            raise ValueError(f"byte store: tiles {tile} .. {tile + n - 1} of {self.n_tiles}")
        for l, t in enumerate(levels):
            m = self.level_h[l] * self.level_w[l]
            if tuple(t.shape) != (n, k, m):
                raise ValueError(f"byte store: tiles {tile} .. {tile + n - 1} level {l} of "
                                 f"shape {tuple(t.shape)}, expected {(n, k, m)}")
        if not self.jit:
            for i in range(n):
                self.write_tile(tile + i, [
                    C.TensorXf(dr.gather(C.Float, t.array, i * k * t.shape[2]
                                         + dr.arange(C.UInt32, k * t.shape[2])),
                               shape=(k, self.level_h[l], self.level_w[l]))
                    for l, t in enumerate(levels)])
            return
        per = self.tile_texels

        def word(r, w):
            r, w = C.UInt32(r), C.UInt32(w)
            t = r // per
            rem = r - t * per                        # the texel within its tile
            out = C.UInt32(0)
            for l, q in enumerate(levels):
                m = self.level_h[l] * self.level_w[l]
                at = rem - self.level_offset[l]
                inside = (rem >= self.level_offset[l]) & (rem < self.level_offset[l] + m)
                for b in range(4):
                    j = 4 * w + b
                    x = dr.gather(C.Float, q.array, (t * k + dr.minimum(j, k - 1)) * m + at,
                                  inside & (j < k))
                    out = out | (C.UInt32(dr.clip(x, 0.0, 255.0)) << (8 * b))
            return mi.UInt32(out)
        self.data.write(dr.opaque(mi.UInt32, tile * per), n * per, word)

    def nbytes(self) -> int:
        """Render-time bytes (with the packet padding)."""
        return self.data.nbytes() if self.jit else len(self.data)

    def texel(self, view, level, u, v, active=True, rnd=None) -> list:
        """The ``planes`` levels of ``view`` at ``(u, v)`` in [0, 1)^2, bilinear and
        periodic (or, with ``rnd = (rx, ry)``, one texel chosen by its bilinear weight);
        ``level`` (integral float) picks the mip level."""
        k = self.planes
        out = [None] * k
        for texel, wc in level_corners(self, view, level, u, v, rnd):
            if self.jit:
                words = self.data.read(texel, lambda w: True, active)
                vals = []
                for g in range(self.words):
                    x = words[g]
                    for b in range(4):
                        if 4 * g + b < k:
                            vals.append(mi.Float((x >> (8 * b)) & 255))
            else:
                t = int(texel) * self.words * 4
                vals = [float(x) for x in self.data[t:t + k]]
            for j in range(k):
                out[j] = vals[j] * wc if out[j] is None else (
                    dr.fma(vals[j], wc, out[j]) if self.jit else out[j] + vals[j] * wc)
        return out
