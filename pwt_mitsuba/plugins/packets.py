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
    per record).  When the parts add up to a multiple of 8 words (a record of
    9-16 words padded to 16, e.g. a principal table row of 14), they are kept
    side by side in *one* array instead, a record per 64-byte cache line: the
    same bytes, but a record read touches one line, not one per part (the parts'
    arrays would put them in two lines far apart).  In the all-BTF scene this
    measured no faster: there a table read costs its instructions, not its misses
    (a table 16 x smaller measured the same).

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
        self._setup(records, words)
        # every part is a copy Dr.Jit allocates itself, even a part that is the whole
        # record: gathers from the array made from the host buffer were measured
        # 1.5-2.5 x slower (same values, same indices)
        if self.one_array:
            # one array: the parts' words are the record's words in order, then padding
            idx = dr.arange(mi.UInt32, records * self.stride)
            r = idx // self.stride
            w = idx - r * self.stride
            flat = dr.gather(mi.UInt32, data, r * words + dr.minimum(w, words - 1))
            self.flat = dr.select(w < words, flat, 0)
            dr.eval(self.flat)
            return
        for part in self.parts:
            idx = dr.arange(mi.UInt32, records * part.width)
            r = idx // part.width
            w = idx - r * part.width + part.offset
            part.data = dr.gather(mi.UInt32, data, r * words + dr.minimum(w, words - 1))
            part.data = dr.select(w < words, part.data, 0)
            dr.eval(part.data)

    def _setup(self, records: int, words: int):
        self.records, self.words = records, words
        self.parts = self.plan(words)
        #: words per record, padding included
        self.stride = sum(p.width for p in self.parts)
        #: the single array of :meth:`plan`'s parts side by side (see the class doc), or
        #: None (each part in its own ``part.data``); set by the constructors
        self.flat = None
        self.one_array = len(self.parts) > 1 and self.stride % _MAX_PACKET == 0

    @classmethod
    def zeros(cls, records: int, words: int) -> "WordParts":
        """All-zero parts, to be filled with :meth:`write` (no host copy)."""
        self = cls.__new__(cls)
        self._setup(records, words)
        if self.one_array:
            self.flat = dr.zeros(mi.UInt32, records * self.stride)
            dr.eval(self.flat)
            return self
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
            if self.flat is not None:
                dr.scatter(self.flat, val, (first + r) * self.stride + w)
            else:
                dr.scatter(part.data, val, (first + r) * part.width + j)
        dr.eval(self.flat if self.flat is not None else [part.data for part in self.parts])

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
                if self.flat is not None:
                    # the record's packets in the one array (offsets are multiples of the
                    # packet, and so is the stride)
                    src = self.flat
                    index = record * (self.stride // part.packet) + first // part.packet
                else:
                    src = part.data
                    index = record * n + j if n > 1 else record
                if part.packet == 1:
                    out[first] = dr.gather(mi.UInt32, src, index, active)
                    continue
                vals = dr.gather(mi.ArrayXu, src, index, active,
                                 shape=(part.packet, dr.width(index)))
                for w in ws:
                    out[w] = vals[w - first]
        return out
