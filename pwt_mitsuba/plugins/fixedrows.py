"""Tables of rows read a whole row at a time, as 16-bit integers and a scale per row:
:class:`FixedRows`, the principal-plane store's per-light table.

A row of an odd number ``n`` of values is kept as ``round(x / 2^e)`` in signed 16
bits, ``2^e`` the least power of two that brings the row's largest magnitude within
32767, and ``e`` in the 16 bits the odd count leaves free in the row's last word.
Against half floats (:class:`~pwt_mitsuba.plugins.texelstore.HalfRows`) this is the
same size (``(n + 1) / 2`` words: a row of 27 values is 14 words, one 64-byte cache
line, in both), more precise where it matters (every value within ``2^(e-1)`` of the
original, at most 2^-15 of the row's largest, against 2^-12 of each value for halves:
the large weights that dominate a lookup are 8-16 x more precise), and cheaper to
read: an integer is widened with one or two shifts and a conversion, a half float
with four bit operations, and the scale is applied once per row with the row's
blend weight.

Example
-------
>>> import mitsuba as mi
>>> mi.set_variant("scalar_rgb")
>>> from pwt_mitsuba import compute as C
>>> t = FixedRows(C.Float([1.0, -2.0, 3.0, 0.0, 0.0, 0.0]), rows=2, n=3)
>>> [round(float(x), 4) for x in t.blend([(0, 0.5), (1, 0.5)])]
[0.5, -1.0, 1.5]
>>> t.nbytes()                     # two rows of 2 words (3 values and the exponent)
16
"""

from __future__ import annotations

from array import array

import drjit as dr
import mitsuba as mi

from .. import compute as C
from .packets import WordParts

__all__ = ["FixedRows", "FIXED_MAX"]

#: the largest stored integer (the row's largest magnitude is stored as +-FIXED_MAX)
FIXED_MAX = 32767


def _pow2(e, Float, UInt32):
    """``2^e`` for integer ``e`` within float32's normal exponents, from its bits (``Float``,
    ``UInt32``: the array types to build it in)."""
    return dr.reinterpret_array(Float, UInt32(e + 127) << 23)


class FixedRows:
    """A table of ``rows`` x ``n`` values (``n`` odd), 16-bit integers with a power-of-two
    scale per row.

    :meth:`blend` returns ``sum_i w_i * row(r_i)`` for a few (row, weight) pairs per
    lane, as :class:`~pwt_mitsuba.plugins.texelstore.HalfRows` does.  ``values``: the
    compute backend's floats ``[rows * n]``, finite (else ``ValueError``).
    """

    def __init__(self, values, rows: int, n: int):
        if dr.width(values) != rows * n:
            raise ValueError(f"fixed-point table: {dr.width(values)} values, {rows} x {n} "
                             f"expected")
        if n % 2 == 0:
            raise ValueError(f"fixed-point table: rows of {n} values (an odd count leaves "
                             f"the exponent its 16 bits)")
        self.rows, self.n = rows, n
        #: 32-bit words per row: the values two to a word, the exponent in the last half
        self.words = (n + 1) // 2
        if rows and not bool(dr.all(dr.isfinite(values), axis=None)):
            raise ValueError("fixed-point table: values are not all finite")
        big = dr.block_reduce(dr.ReduceOp.Max, dr.abs(values), n) if rows else C.Float()
        # e = ceil(log2(big / FIXED_MAX)), within float32's normal exponents; rounding
        # in log2 is caught by the clip below (at most one unit off for the largest)
        e = dr.select(big > 0, dr.ceil(dr.log2(dr.maximum(big, 1e-37) * (1.0 / FIXED_MAX))),
                      0.0)
        e = C.Int32(dr.clip(e, -126.0, 127.0))
        idx = dr.arange(C.UInt32, rows * n)
        row = idx // n
        e_of = dr.gather(C.Int32, e, row)
        q = C.Int32(dr.clip(dr.round(values * _pow2(-e_of, C.Float, C.UInt32)),
                            -FIXED_MAX, FIXED_MAX))
        self.jit = dr.is_jit_v(mi.Float)
        if not self.jit:
            # scalar variants: the values as the JIT read gives them, q * 2^e in float32
            unit = _pow2(e_of, C.Float, C.UInt32)
            self.data = array("f", C.to_numpy(C.Float(q) * unit, "float32").tobytes())
            return
        widx = dr.arange(C.UInt32, rows * self.words)
        r, w = widx // self.words, widx % self.words
        ql = dr.gather(C.Int32, q, r * n + 2 * w)
        hi = 2 * w + 1
        qh = dr.select(hi < n, dr.gather(C.Int32, q, r * n + dr.minimum(hi, n - 1)),
                       dr.gather(C.Int32, e, r))
        words = (dr.reinterpret_array(C.UInt32, ql) & 0xFFFF) | \
            (dr.reinterpret_array(C.UInt32, qh) << 16)
        dr.eval(words)
        # compute backend -> the variant's arrays (a host hand-off when they differ)
        data = (mi.UInt32(words) if dr.backend_v(words) == dr.backend_v(mi.UInt32)
                else mi.UInt32(C.to_numpy(words, "uint32")))
        self.data = WordParts(data, rows, self.words)

    def nbytes(self) -> int:
        return self.data.nbytes() if self.jit else self.rows * self.words * 4

    def blend(self, pairs, active=True):
        """``[sum_i w_i * table[r_i][k] for k < n]`` for ``pairs = [(r_i, w_i), ...]``."""
        n = self.n
        out = [None] * n
        for r, w in pairs:
            if self.jit:
                words = self.data.read(mi.UInt32(r), lambda g: True, active)
                vals, e = [], None
                for g in range(self.words):
                    x = dr.reinterpret_array(mi.Int32, words[g])
                    vals.append(mi.Float((x << 16) >> 16))
                    if 2 * g + 1 < n:
                        vals.append(mi.Float(x >> 16))
                    else:                      # the last half: the row's exponent
                        e = x >> 16
                ws = _pow2(e, mi.Float, mi.UInt32) * w
            else:
                i = int(r) * n
                ws = w
                vals = self.data[i:i + n]
            for k in range(n):
                out[k] = vals[k] * ws if out[k] is None else (
                    dr.fma(vals[k], ws, out[k]) if self.jit else out[k] + vals[k] * ws)
        return out
