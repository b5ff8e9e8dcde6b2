"""Half-float packing of the stores: values to half bits, and half bits back to float32.

* :class:`HalfBlocks` -- a long float array converted to half bits block by block in
  host memory, each block with its power-of-two scale, rescaled to a common one at the
  end; :func:`to_words` converts one array that way;
* :func:`half_bits` -- float32 to half bits on the compute backend (the ``pwt`` store's
  per-tile conversion), with :func:`chain_scale` the scale of a mip pyramid;
* :func:`widen_half` -- JIT variants read a word's halves with integer shifts, as
  float32 bits of the value times 2^-112 (:data:`HALF_SCALE` undoes it; Dr.Jit's own
  half-to-float conversion is several times slower on CPUs).
"""

from __future__ import annotations

import array
import math

import drjit as dr
import mitsuba as mi

from .. import compute as C

__all__ = ["HALF_SCALE", "widen_half", "half_bits", "chain_scale", "HalfBlocks", "to_words"]


#: a half's bits shifted into a float32's place read as the value times 2^-112
HALF_SCALE = 2.0 ** 112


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


class HalfBlocks:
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


def chain_scale(chain) -> float | None:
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


def to_words(flat):
    """Compute-backend floats (even count) -> ``(storage, scale)`` (see :class:`HalfBlocks`)."""
    blocks = HalfBlocks(dr.width(flat))
    blocks.add(flat)
    return blocks.finish()
