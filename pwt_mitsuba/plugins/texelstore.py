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
Dr.Jit's ``Texture`` with linear filtering.

JIT variants read a texel's words with Dr.Jit's *packet* gathers (one
vector load of 8, 4, 2 or 1 adjacent 32-bit words per lane and corner, about
3 x faster than as many single-word gathers on CPUs; see :class:`WordParts`),
each word a pair of half floats, and widen the halves
with integer shifts (Dr.Jit's own half-to-float conversion is several times
slower on CPUs; the widened bits are the half value times 2^-112, and that
factor is folded into the caller's coefficients, with the store's
power-of-two ``scale`` that keeps any data units inside half range).  Scalar
variants keep the same half-rounded values in a host ``array('f')`` and
slice it.

Stores are built block by block (one view's mip pyramid, or a BTF's
images of one view): only one block is held as float32 at a time.  A BTF's
images go into one host buffer of half bits (:class:`_HalfBlocks`), so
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

import array
import math

import drjit as dr
import mitsuba as mi

from .. import compute as C
from .gather import dyn_uint, gather_u

__all__ = ["TexelStore", "HalfRows", "WordParts", "widen_half", "bilinear_footprint",
           "bilinear_footprint_scalar", "stochastic_footprint", "stochastic_footprint_scalar"]

#: a half's bits shifted into a float32's place read as the value times 2^-112
_HALF_SCALE = 2.0 ** 112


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


def widen_half(x, high: bool):
    """The low or high half float of 32-bit words ``x`` as float32 bits, times 2^-112.

    Exact for every finite half whose magnitude is 0 or at least 2^-14 (the
    stores flush smaller values to zero); infinities and NaNs are never stored.
    """
    if high:
        bits = (x & 0x80000000) | ((x >> 3) & 0x0FFFE000)
    else:
        bits = ((x << 16) & 0x80000000) | ((x << 13) & 0x0FFFE000)
    return dr.reinterpret_array(mi.Float, bits)


#: stored magnitudes are scaled into [_HALF_RANGE / 2, _HALF_RANGE] (half floats end at 65504)
_HALF_RANGE = 2.0 ** 14


def _block_scale(flat) -> float | None:
    """The power of two that brings the largest magnitude of ``flat`` into [2^13, 2^14]
    (``None`` for an empty or all-zero block, which any scale stores exactly).

    Non-finite values raise ``ValueError``.
    """
    big = 0.0
    if dr.width(flat):
        m = dr.max(dr.abs(flat), axis=None)
        big = float(m[0] if hasattr(m, "__len__") else m)
        nan = dr.any(dr.isnan(flat), axis=None)
        if bool(nan[0] if hasattr(nan, "__len__") else nan):
            big = math.nan
    if not math.isfinite(big):
        raise ValueError("values to store are not all finite")
    return 2.0 ** math.ceil(math.log2(big / _HALF_RANGE)) if big > 0 else None


class _HalfBlocks:
    """Half-float bits of a long float array, assembled block by block in host memory.

    Values are stored divided by ``scale``, the power of two that brings the
    largest magnitude into [2^13, 2^14]: half floats then cover 28 binary orders
    of magnitude below the maximum whatever the data's units (raw sensor
    counts or tiny radiances alike), and the relative precision (11 bits) is
    unchanged by a power-of-two scale.  Each block is converted with its own
    scale as it arrives (so only one block is ever held as float32); at the end
    blocks with a smaller scale are rescaled to the common one, which for half
    floats only changes exponents and so gives exactly what one conversion of the
    whole array would (values pushed below 2^-14 are flushed to zero in both).
    """

    _SLICE = 1 << 24

    def __init__(self, total: int):
        import numpy as np                                  # host buffer handoff
        self.bits = np.zeros(total + total % 2, dtype=np.uint16)
        self.total, self.pos, self.blocks = total, 0, []

    def add(self, flat, at: int | None = None):
        """Convert the compute-backend floats ``flat`` into positions ``at``, ``at + 1``, ...

        ``at`` defaults to the end of the previous block.
        """
        n = dr.width(flat)
        at = self.pos if at is None else at
        if at + n > self.total:
            raise ValueError(f"texel store: values up to {at + n} given, {self.total} expected")
        scale = _block_scale(flat)
        if scale is not None and scale != 1.0:
            flat = flat * (1.0 / scale)
        flat = dr.select(dr.abs(flat) < 2.0 ** -14, 0.0, flat)
        self.bits[at:at + n] = C.to_numpy(flat, dtype="float16").view("uint16")
        self.blocks.append((at, at + n, scale))
        self.pos = at + n

    def finish(self, per_block: bool = False):
        """``(storage, scale)``: ``UInt32`` words of two halves (JIT variants) or a host
        ``array('f')`` of the half-rounded values (scalar variants).

        ``per_block`` (scalar variants): keep every block's own scale, folded into
        its values (``scale`` 1), as :meth:`TexelStore.from_chains` does on JIT variants.
        """
        import numpy as np
        if per_block:                                       # scalar stores, tile scales
            bits, self.bits = self.bits, None
            vals = bits.view(np.float16).astype(np.float32)
            for b0, b1, sc in self.blocks:
                if sc is not None and sc != 1.0:
                    vals[b0:b1] *= np.float32(sc)
            return array.array("f", vals.tobytes()), 1.0
        # all-zero blocks (scale None) take part neither in the common scale nor in
        # the rescale: their bits are zero whatever the scale
        scale = max((sc for _, _, sc in self.blocks if sc is not None), default=1.0)
        for b0, b1, sc in self.blocks:
            if sc is None or sc == scale:
                continue
            for s0 in range(b0, b1, self._SLICE):           # exact power-of-two rescale
                s1 = min(s0 + self._SLICE, b1)
                x = self.bits[s0:s1].view(np.float16).astype(np.float32) * np.float32(sc / scale)
                x[np.abs(x) < 2.0 ** -14] = 0.0
                self.bits[s0:s1] = x.astype(np.float16).view(np.uint16)
        bits, self.bits = self.bits, None
        if dr.is_jit_v(mi.Float):
            data = mi.UInt32(bits.view(np.uint32))
            del bits
            dr.eval(data)
            return data, scale
        return array.array("f", bits.view(np.float16).astype(np.float32).tobytes()), scale


def half_bits(x):
    """float32 values -> their half-float bits (round to nearest even) in ``UInt32``.

    For the values the stores keep: finite, magnitudes 0 or in [2^-14, 65504]
    (callers flush smaller ones to zero), where this is exactly NumPy's
    float32 -> float16 conversion.
    """
    b = dr.reinterpret_array(C.UInt32, x)
    a = b & 0x7FFFFFFF
    h = ((a + 0xFFF + ((a >> 13) & 1)) >> 13) - 0x1C000
    return dr.select(a < 0x38800000, 0, ((b >> 16) & 0x8000) | h)


def _chain_scale(chain) -> float | None:
    """:func:`_block_scale` of a whole mip pyramid (list of tensors), one reduction per
    level."""
    big = 0.0
    for t in chain:
        if dr.width(t.array):
            a = dr.abs(t.array)
            m = dr.max(dr.select(dr.isfinite(a), a, math.inf), axis=None)
            big = max(big, float(m[0] if hasattr(m, "__len__") else m))
    if not math.isfinite(big):
        raise ValueError("values to store are not all finite")
    return 2.0 ** math.ceil(math.log2(big / _HALF_RANGE)) if big > 0 else None


def _to_words(flat):
    """Compute-backend floats (even count) -> ``(storage, scale)`` (see :class:`_HalfBlocks`)."""
    blocks = _HalfBlocks(dr.width(flat))
    blocks.add(flat)
    return blocks.finish()


def _pow2_at_least(n: int) -> int:
    p = 1
    while p < n:
        p *= 2
    return p


#: the widest packet gather (32-bit words per lane and load)
_MAX_PACKET = 8


class WordParts:
    """Records of ``words`` 32-bit words (JIT variants), read with packet gathers.

    A packet gather loads ``P`` adjacent words per lane (``P`` a power of two)
    from an index in units of ``P`` words, so a record must start at a multiple
    of ``P``.  A record of ``words`` words is therefore split into parts, each
    kept in its own array: ``8 * (words // 8)`` words read as packets of 8,
    then the remainder padded to a power of two (at most 3 words of padding
    per record).

    >>> [(p.offset, p.width, p.packet) for p in WordParts.plan(9)]
    [(0, 8, 8), (8, 1, 1)]
    >>> [(p.offset, p.width, p.packet) for p in WordParts.plan(19)]
    [(0, 16, 8), (16, 4, 4)]
    """

    class Part:
        def __init__(self, offset, width, packet):
            self.offset, self.width, self.packet = offset, width, packet
            self.data = None

    @staticmethod
    def plan(words: int) -> list:
        """The parts ``(offset, width, packet)`` of a record of ``words`` words."""
        parts = []
        full = _MAX_PACKET * (words // _MAX_PACKET)
        if full:
            parts.append(WordParts.Part(0, full, _MAX_PACKET))
        rest = words - full
        if rest:
            p = _pow2_at_least(rest)
            parts.append(WordParts.Part(full, p, p))
        return parts

    def __init__(self, data, records: int, words: int):
        """``data``: ``UInt32`` words ``[record][words]``."""
        self.records, self.words = records, words
        self.parts = self.plan(words)
        # every part is a copy Dr.Jit allocates itself, even a part that is the whole
        # record: gathers from the array made from the host buffer were measured
        # 1.5-2.5 x slower (same values, same indices)
        for part in self.parts:
            idx = dr.arange(mi.UInt32, records * part.width)
            r = idx // part.width
            w = idx - r * part.width + part.offset
            part.data = dr.gather(mi.UInt32, data, r * words + dr.minimum(w, words - 1))
            part.data = dr.select(w < words, part.data, 0)
            dr.eval(part.data)

    @classmethod
    def zeros(cls, records: int, words: int) -> "WordParts":
        """All-zero parts, to be filled with :meth:`write` (no host copy)."""
        self = cls.__new__(cls)
        self.records, self.words = records, words
        self.parts = cls.plan(words)
        for part in self.parts:
            part.data = dr.zeros(mi.UInt32, records * part.width)
            dr.eval(part.data)
        return self

    def write(self, first, count: int, word):
        """Records ``first .. first + count - 1`` from ``word(record, w)``: the ``UInt32``
        words ``w`` (per lane) of records ``record`` (0-based within the range).

        ``first`` may be an opaque ``UInt32`` so that one kernel serves every range.
        """
        for part in self.parts:
            idx = dr.arange(mi.UInt32, count * part.width)
            r = idx // part.width
            j = idx - r * part.width
            w = j + part.offset
            val = dr.select(w < self.words, word(r, dr.minimum(w, self.words - 1)), 0)
            dr.scatter(part.data, val, (first + r) * part.width + j)
        dr.eval(*[part.data for part in self.parts])

    def nbytes(self) -> int:
        return self.records * sum(p.width for p in self.parts) * 4

    def read(self, record, want, active=True) -> dict:
        """``{word: UInt32}`` for the words ``w`` of ``record`` with ``want(w)`` true.

        Packets without a wanted word are not loaded.
        """
        out = {}
        for part in self.parts:
            n = part.width // part.packet
            for j in range(n):
                first = part.offset + j * part.packet
                ws = [w for w in range(first, min(first + part.packet, self.words)) if want(w)]
                if not ws:
                    continue
                index = record * n + j if n > 1 else record
                if part.packet == 1:
                    out[first] = dr.gather(mi.UInt32, part.data, index, active)
                    continue
                vals = dr.gather(mi.ArrayXu, part.data, index, active,
                                 shape=(part.packet, dr.width(index)))
                for w in ws:
                    out[w] = vals[w - first]
        return out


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
        self.data, self.scale = _to_words(values)
        if self.jit:
            self.data = WordParts(self.data, rows, self.words)
        # what a widened word (JIT) or a stored value (scalar) is multiplied by
        self.unit = self.scale * (_HALF_SCALE if self.jit else 1.0)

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


def _even(n: int) -> int:
    return 2 * ((n + 1) // 2)


class TexelStore:
    """Images of ``P`` planes ("tiles": views, or view x light pairs) at every mip level.

    Texel-major, half floats.  Build one with :meth:`from_chains` (mip
    pyramids of plane images) or :meth:`from_texel_images` (single-level
    images already texel-major, e.g. a BTF's RGB images).  Values are stored
    scaled by a power of two (``scale``, see :class:`_HalfBlocks`); those more than
    2^28 below the largest magnitude are flushed to zero.
    """

    def __init__(self, blocks, n_tiles: int, planes: int, height: int, width: int, levels: int,
                 tile_scales=None):
        """``blocks``: a :class:`_HalfBlocks` (not yet finished) of ``[tile][level][row]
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
            self.unit = self.scale * (_HALF_SCALE if self.jit else 1.0)
        else:
            self.data = blocks
            #: per tile: stored values are the data's divided by ``tile_scales[tile]``
            self.tile_scales = list(tile_scales)
            self.scale = max(self.tile_scales, default=1.0)
            self.unit = _HALF_SCALE if self.jit else 1.0
            if self.jit:
                self.tile_unit = mi.Float(self.tile_scales)
        self.lvl_w = dyn_uint(self.level_w)
        self.lvl_h = dyn_uint(self.level_h)
        self.lvl_off = dyn_uint(self.level_offset)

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
        scale (``tile_scales``, see :class:`_HalfBlocks`), so a tile is final once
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
            blocks = _HalfBlocks(n * cp)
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
                sc = _chain_scale(chain)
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
        blocks = _HalfBlocks(n * cp)                 # one image block as float32 at a time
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

    def _footprint(self, view, level, u, v, rnd=None):
        """Texel indices and bilinear weights of the 4 corners (JIT variants); with
        ``rnd`` one corner chosen by its weight (:func:`stochastic_footprint`)."""
        lvl = mi.UInt32(level)
        base = mi.UInt32(view) * self.tile_texels + gather_u(self.lvl_off, lvl)
        w, h = gather_u(self.lvl_w, lvl), gather_u(self.lvl_h, lvl)
        if rnd is not None:
            return stochastic_footprint(u, v, w, h, base, rnd)
        return bilinear_footprint(u, v, w, h, base)

    def _footprint_scalar(self, view, level, u, v, rnd=None):
        level = int(level)
        base = int(view) * self.tile_texels + self.level_offset[level]
        w, h = self.level_w[level], self.level_h[level]
        if rnd is not None:
            return stochastic_footprint_scalar(u, v, w, h, base, rnd)
        return bilinear_footprint_scalar(u, v, w, h, base)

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
        if self.jit:
            corners = self._footprint(view, level, u, v, rnd)
        else:
            corners = self._footprint_scalar(view, level, u, v, rnd)
        q = self.channels // 2
        if self.tile_unit is not None:               # each tile's own scale (from_chains)
            weight = weight * dr.gather(mi.Float, self.tile_unit, mi.UInt32(view))
        # widened halves are value * 2^-112 / scale (see module doc and _HalfBlocks)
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
