"""Texel-major half-float storage with bilinear, periodic lookups, for both BSDFs.

A ``pwt`` lookup needs *every* coefficient plane of a view at 4 texels (the
bilinear footprint).  Stored as textures of 4 channels each, that is 4 x
``planes`` scalar loads from ``planes / 4`` distant memory regions per view,
and those loads are what a lookup costs.  Here all planes of a texel are
adjacent instead (``[view][level][row][column][channel]``, half floats,
channels padded to an even count), so a corner is ``channels / 2`` 32-bit
words from one or two cache lines, each carrying two planes.  The ``btf``
BSDF keeps its raw images the same way (every view x light image a tile of 3
planes), so the ground truth and the compressed renders share one lookup.

Each mip level ``l`` of a view is an ``(H >> l) x (W >> l)`` tile; lookups
wrap inside the tile (textures tile), so no border texels are stored.  The
texel-centre convention is the usual one (``x = u * w - 0.5``), the same as
Dr.Jit's ``Texture`` with linear filtering (:mod:`~pwt_mitsuba.plugins.footprint`).

JIT variants read a texel's words with Dr.Jit's *packet* gathers (one
vector load of 8, 4, 2 or 1 adjacent 32-bit words per lane and corner, about
3 x faster than as many single-word gathers on CPUs;
:class:`~pwt_mitsuba.plugins.packets.WordParts`), each word a pair of half floats,
and widen the halves with integer shifts
(:func:`~pwt_mitsuba.plugins.halffloat.widen_half`; Dr.Jit's own half-to-float
conversion is several times slower on CPUs; the widened bits are the half value
times 2^-112, and that factor is folded into the caller's coefficients, with the
store's power-of-two ``scale`` that keeps any data units inside half range).  Scalar
variants keep the same half-rounded values in a host ``array('f')`` and slice it.

Stores are built block by block (one view's mip pyramid, or a BTF's
images of one view): only one block is held as float32 at a time.  A BTF's
images go into one host buffer of half bits
(:class:`~pwt_mitsuba.plugins.halffloat.HalfBlocks`), so
building the store of a 256 x 256 x 81 x 81 BTF (3.4 GB of halves) peaks
near its own size.  Mip pyramids (:meth:`TexelStore.from_chains`, the
``pwt`` BSDF) are converted to half bits on the compute backend and
scattered straight into the final packet arrays, each tile with its own
power-of-two scale, so nothing is held twice: building the 4.5 GB store of a
400 x 400 x 151 x 151 file peaks at the store plus one view.

Example
-------
>>> import mitsuba as mi
>>> mi.set_variant("scalar_rgb")
>>> from pwt_mitsuba import compute as C
>>> plane = C.TensorXf(C.Float([0.0, 1.0, 2.0, 3.0]), shape=(1, 2, 2))
>>> store = TexelStore.from_chains([[plane]], height=2, width=2, levels=1)
>>> [round(x, 3) for x in store.fetch(0, 0.0, 0.5, 0.5, True)]    # between all 4 texels
[1.5]
>>> store.channels, store.nbytes()
(2, 16)
"""

from __future__ import annotations

import drjit as dr
import mitsuba as mi

from .. import compute as C
from .footprint import (bilinear_footprint, bilinear_footprint_scalar, stochastic_footprint,
                        stochastic_footprint_scalar)
from .halffloat import HALF_SCALE, HalfBlocks, chain_scale, half_bits, to_words, widen_half
from .packets import WordParts

__all__ = ["TexelStore", "HalfRows"]


class HalfRows:
    """A table of ``rows`` x ``n`` values in half floats, read a whole row at a time.

    :meth:`blend` returns ``sum_i w_i * row(r_i)`` for a few (row, weight)
    pairs per lane, e.g. a view's tabulated light functions at the 3 lights of
    a triangle.

    >>> import mitsuba as mi
    >>> mi.set_variant("scalar_rgb")
    >>> from pwt_mitsuba import compute as C
    >>> t = HalfRows(C.Float([1.0, 2.0, 3.0, 4.0, 5.0, 6.0]), rows=2, n=3)
    >>> [float(x) for x in t.blend([(0, 0.5), (1, 0.5)])]
    [2.5, 3.5, 4.5]
    """

    def __init__(self, values, rows: int, n: int):
        self.rows, self.n, self.words = rows, n, (n + 1) // 2
        if dr.width(values) != rows * n:
            raise ValueError(f"half table: {dr.width(values)} values, {rows} x {n} expected")
        if n % 2:
            idx = dr.arange(C.UInt32, rows * n)
            padded = dr.zeros(C.Float, rows * (n + 1))
            dr.scatter(padded, values, idx + idx // n)
            values = padded
        self.jit = dr.is_jit_v(mi.Float)
        self.data, self.scale = to_words(values)
        if self.jit:
            self.data = WordParts(self.data, rows, self.words)
        # what a widened word (JIT) or a stored value (scalar) is multiplied by
        self.unit = self.scale * (HALF_SCALE if self.jit else 1.0)

    def nbytes(self) -> int:
        return self.data.nbytes() if self.jit else self.rows * self.words * 4

    def blend(self, pairs, active=True):
        """``[sum_i w_i * table[r_i][k] for k < n]`` for ``pairs = [(r_i, w_i), ...]``."""
        out = [None] * self.n
        for r, w in pairs:
            ws = w * self.unit
            if self.jit:
                words = self.data.read(mi.UInt32(r), lambda g: True, active)
                vals = []
                for g in range(self.words):
                    vals.append(widen_half(words[g], False))
                    vals.append(widen_half(words[g], True))
            else:
                i = int(r) * 2 * self.words
                vals = self.data[i:i + self.n]
            for k in range(self.n):
                out[k] = vals[k] * ws if out[k] is None else dr.fma(vals[k], ws, out[k])
        return out


def level_records(store):
    """The level table of a store with the :meth:`TexelStore.layout` as 4-word records
    ``(offset, width, height, 0)`` per level, read with one packet gather by
    :func:`level_corners` (JIT variants; ``None`` in scalar variants)."""
    if not dr.is_jit_v(mi.Float):
        return None
    words = [x for l in range(len(store.level_offset))
             for x in (store.level_offset[l], store.level_w[l], store.level_h[l], 0)]
    return WordParts(mi.UInt32(words), len(store.level_offset), 4)


def level_corners(store, view, level, u, v, rnd=None):
    """Texel indices and bilinear weights of the 4 corners of ``(u, v)`` in ``view``'s tile
    at mip ``level`` of a store with the :meth:`TexelStore.layout` (``tile_texels``, the
    level tables); with ``rnd`` one corner chosen by its weight
    (:func:`stochastic_footprint`).  JIT variants per lane, scalar variants one lane."""
    if dr.is_jit_v(mi.Float):
        lvl = mi.UInt32(level)
        rec = store.lvl_rec.read(lvl, lambda w: w < 3)        # one packet: offset, w, h
        base = mi.UInt32(view) * store.tile_texels + rec[0]
        w, h = rec[1], rec[2]
        if rnd is not None:
            return stochastic_footprint(u, v, w, h, base, rnd)
        return bilinear_footprint(u, v, w, h, base)
    level = int(level)
    base = int(view) * store.tile_texels + store.level_offset[level]
    w, h = store.level_w[level], store.level_h[level]
    if rnd is not None:
        return stochastic_footprint_scalar(u, v, w, h, base, rnd)
    return bilinear_footprint_scalar(u, v, w, h, base)


def _even(n: int) -> int:
    return 2 * ((n + 1) // 2)


class TexelStore:
    """Images of ``P`` planes ("tiles": views, or view x light pairs) at every mip level.

    Texel-major, half floats.  Build one with :meth:`from_chains` (mip
    pyramids of plane images) or :meth:`from_texel_images` (single-level
    images already texel-major, e.g. a BTF's RGB images).  Values are stored
    scaled by a power of two (``scale``, see :class:`HalfBlocks`); those more than
    2^28 below the largest magnitude are flushed to zero.
    """

    def __init__(self, blocks, n_tiles: int, planes: int, height: int, width: int, levels: int,
                 tile_scales=None):
        """``blocks``: a :class:`HalfBlocks` (not yet finished) of ``[tile][level][row]
        [column][channel]`` values with ``channels`` = ``planes`` rounded up to even (see
        :meth:`layout`), or (with ``tile_scales``, one power of two per tile) the finished
        storage: :class:`WordParts` (JIT variants) or an ``array('f')`` of values with
        the tile scales applied (scalar variants); use :meth:`from_chains` or
        :meth:`from_texel_images`."""
        self.n_tiles, self.planes, self.levels = n_tiles, planes, levels
        (self.channels, self.level_h, self.level_w, self.level_offset, self.tile_texels,
         self.texels) = self.layout(n_tiles, planes, height, width, levels)
        self.jit = dr.is_jit_v(mi.Float)
        self.tile_unit = None
        if tile_scales is None:
            if blocks.total != self.texels * self.channels:
                raise ValueError(f"texel store: {blocks.total} values given, "
                                 f"{self.texels * self.channels} expected")
            self.data, self.scale = blocks.finish()
            if self.jit:
                self.data = WordParts(self.data, self.texels, self.channels // 2)
            self.unit = self.scale * (HALF_SCALE if self.jit else 1.0)
        else:
            self.data = blocks
            #: per tile: stored values are the data's divided by ``tile_scales[tile]``
            self.tile_scales = list(tile_scales)
            self.scale = max(self.tile_scales, default=1.0)
            self.unit = HALF_SCALE if self.jit else 1.0
            if self.jit:
                self.tile_unit = mi.Float(self.tile_scales)
        self.lvl_rec = level_records(self)

    @staticmethod
    def layout(n_tiles: int, planes: int, height: int, width: int, levels: int):
        """``(channels, level_h, level_w, level_offset in texels within a tile,
        texels per tile, total texels)``."""
        level_h = [max(height >> l, 1) for l in range(levels)]
        level_w = [max(width >> l, 1) for l in range(levels)]
        offset, per_tile = [], 0
        for l in range(levels):
            offset.append(per_tile)
            per_tile += level_h[l] * level_w[l]
        return _even(planes), level_h, level_w, offset, per_tile, n_tiles * per_tile

    @classmethod
    def from_chains(cls, chains, height: int, width: int, levels: int,
                    n_tiles: int | None = None, planes: int | None = None, progress=None):
        """``chains[t][l]``: the ``[P, H >> l, W >> l]`` planes of tile ``t`` at level ``l``.

        ``chains`` may be any iterable (e.g. a generator that decodes one view at a
        time: only one tile's pyramid is then held as float32); give ``n_tiles`` and
        ``planes`` when it is not a sequence.  Each tile gets its own power-of-two
        scale (``tile_scales``, see :class:`HalfBlocks`), so a tile is final once
        written: JIT variants convert it to half bits on the backend and scatter
        them into the preallocated packet arrays, with one kernel for every tile
        (offsets and scales opaque).  ``progress`` is called once per tile.
        """
        if n_tiles is None:
            n_tiles = len(chains)
        if planes is None:
            planes = chains[0][0].shape[0]
        cp, level_h, level_w, offset, per_tile, n = cls.layout(n_tiles, planes, height, width,
                                                               levels)
        jit = dr.is_jit_v(mi.Float)
        q = cp // 2
        if jit:
            sink = WordParts.zeros(n, q)
        else:
            blocks = HalfBlocks(n * cp)
        scales = []
        count = 0
        for v, chain in enumerate(chains):
            if v >= n_tiles:
                raise ValueError(f"texel store: more than {n_tiles} tiles given")
            for l in range(levels):
                if tuple(chain[l].shape) != (planes, level_h[l], level_w[l]):
                    raise ValueError(f"tile {v} level {l}: planes of shape "
                                     f"{tuple(chain[l].shape)}, expected "
                                     f"{(planes, level_h[l], level_w[l])}")
            if jit:
                sc = chain_scale(chain)
                scales.append(1.0 if sc is None else sc)
                inv = dr.opaque(C.Float, 1.0 / scales[-1])
                for l in range(levels):
                    m = level_h[l] * level_w[l]
                    vals = chain[l].array

                    def word(r, w, vals=vals, m=m):
                        r, k = C.UInt32(r), 2 * C.UInt32(w)
                        lo = dr.gather(C.Float, vals, k * m + r) * inv
                        hi = dr.gather(C.Float, vals, (k + 1) * m + r, k + 1 < planes) * inv
                        lo = dr.select(dr.abs(lo) < 2.0 ** -14, 0.0, lo)
                        hi = dr.select(dr.abs(hi) < 2.0 ** -14, 0.0, hi)
                        return mi.UInt32(half_bits(lo) | (half_bits(hi) << 16))
                    sink.write(dr.opaque(mi.UInt32, v * per_tile + offset[l]), m, word)
            else:
                flat = dr.zeros(C.Float, per_tile * cp)
                for l in range(levels):
                    h, w = level_h[l], level_w[l]
                    idx = dr.arange(C.UInt32, planes * h * w)
                    k = idx // (h * w)
                    texel = idx - k * (h * w)
                    dr.scatter(flat, chain[l].array, (offset[l] + texel) * cp + k)
                blocks.add(flat, v * per_tile * cp)
                sc = blocks.blocks[-1][2]
                scales.append(1.0 if sc is None else sc)
            count += 1
            if progress is not None:
                progress()
        if count != n_tiles:
            raise ValueError(f"texel store: {count} tiles given, {n_tiles} expected")
        if jit:
            dr.flush_malloc_cache()          # the per-tile temporaries
            return cls(sink, n_tiles, planes, height, width, levels, tile_scales=scales)
        data, _ = blocks.finish(per_block=True)
        return cls(data, n_tiles, planes, height, width, levels, tile_scales=scales)

    @classmethod
    def from_texel_images(cls, images, n_tiles: int, planes: int, height: int, width: int):
        """One level from ``images``: tensors ``[tiles, H, W, P]``, in tile order."""
        cp, _, _, _, _, n = cls.layout(n_tiles, planes, height, width, 1)
        blocks = HalfBlocks(n * cp)                 # one image block as float32 at a time
        t0 = 0
        for img in images:
            m = img.shape[0] * height * width
            if tuple(img.shape[1:]) != (height, width, planes) or t0 + img.shape[0] > n_tiles:
                raise ValueError(f"texel store: image block of shape {tuple(img.shape)} "
                                 f"does not fit {n_tiles} tiles of {(height, width, planes)}")
            if cp == planes:
                flat = img.array
            else:
                idx = dr.arange(C.UInt32, m * planes)
                texel = idx // planes
                flat = dr.zeros(C.Float, m * cp)
                dr.scatter(flat, img.array, texel * cp + (idx - texel * planes))
            blocks.add(flat, t0 * height * width * cp)
            t0 += img.shape[0]
        if t0 != n_tiles:
            raise ValueError(f"texel store: {t0} tiles given, {n_tiles} expected")
        return cls(blocks, n_tiles, planes, height, width, 1)

    def nbytes(self) -> int:
        """Render-time bytes of the store (half floats, with the packet padding)."""
        return self.data.nbytes() if self.jit else self.texels * self.channels * 2

    def fetch(self, view, level, u, v, active=True):
        """The ``P`` planes of ``view`` at ``(u, v)`` in [0, 1)^2, bilinear and periodic.

        ``level`` (float, integral values) picks the mip level.
        """
        out = [mi.Float(0.0) for _ in range(self.planes)]
        return self.accumulate(out, view, level, u, v, 1.0,
                               [(k, 1.0) for k in range(self.planes)], active)

    def accumulate(self, acc, view, level, u, v, weight, coef, active=True, rnd=None):
        """``acc[i] += weight * sum of coef_k * plane_k(u, v)`` over planes ``k`` with ``coef[k] = (i, coef_k)``.

        ``coef[k]`` is ``None`` for a plane that does not contribute.  Each
        corner's dot product is formed as its planes arrive, so only ``len(acc)``
        sums stay live rather than 4 x ``P`` plane values.  ``rnd = (rx, ry)``
        (``filter_type`` stochastic): one texel chosen by its bilinear weight
        instead of the 4 (:func:`stochastic_footprint`).  Returns ``acc``.
        """
        corners = level_corners(self, view, level, u, v, rnd)
        q = self.channels // 2
        if self.tile_unit is not None:               # each tile's own scale (from_chains)
            weight = weight * dr.gather(mi.Float, self.tile_unit, mi.UInt32(view))
        # widened halves are value * 2^-112 / scale (see module doc and HalfBlocks)
        coef = [None if c is None else (c[0], c[1] * self.unit) for c in coef]
        used = [coef[2 * g] is not None or (2 * g + 1 < self.planes and coef[2 * g + 1] is not None)
                for g in range(q)]
        for texel, wc in corners:
            dot = [None] * len(acc)
            if self.jit:
                words = self.data.read(texel, used.__getitem__, active)
                for g in range(q):
                    lo, hi = 2 * g, 2 * g + 1
                    use_lo = coef[lo] is not None
                    use_hi = hi < self.planes and coef[hi] is not None
                    if not (use_lo or use_hi):
                        continue
                    x = words[g]
                    for k, use in ((lo, use_lo), (hi, use_hi)):
                        if not use:
                            continue
                        i, c = coef[k]
                        val = widen_half(x, k == hi)
                        dot[i] = val * c if dot[i] is None else dr.fma(val, c, dot[i])
            else:
                t = int(texel) * self.channels
                vals = self.data[t:t + self.planes]
                for k, x in enumerate(vals):
                    if coef[k] is not None:
                        i, c = coef[k]
                        dot[i] = x * c if dot[i] is None else dot[i] + x * c
            wcw = wc * weight
            for i, d in enumerate(dot):
                if d is not None:
                    acc[i] = dr.fma(wcw, d, acc[i]) if self.jit else acc[i] + wcw * d
        return acc
