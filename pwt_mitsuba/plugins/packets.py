"""Records of 32-bit words read with Dr.Jit's packet gathers (:class:`WordParts`, JIT
variants): one vector load of 8, 4, 2 or 1 adjacent words per lane, about 3 x faster
than as many single-word gathers on CPUs."""

from __future__ import annotations

import drjit as dr
import mitsuba as mi

__all__ = ["WordParts"]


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
