"""Gatherable tables in every variant: JIT arrays, or host lists read one lane at a time.

Everything here must be called after ``mi.set_variant``.
"""

from __future__ import annotations

from array import array

import drjit as dr
import mitsuba as mi

__all__ = ["jit", "dyn_float", "dyn_uint", "gather_f", "gather_u"]


def jit() -> bool:
    """Whether the active variant is a JIT (vectorised) one."""
    return dr.is_jit_v(mi.Float)


def dyn_float(values):
    """A float32 table of ``values`` for :func:`gather_f` in the active variant."""
    if dr.is_jit_v(mi.Float):
        return mi.Float(values)
    return [float(x) for x in values]


def dyn_uint(values):
    """A uint32 table of ``values`` for :func:`gather_u` in the active variant."""
    if dr.is_jit_v(mi.Float):
        return mi.UInt32(values)
    return [int(x) for x in values]


def gather_f(table, index):
    """``table[index]`` per lane (JIT variants) or for one lane (scalar variants: a list or
    an ``array``)."""
    if isinstance(table, (list, array)):
        return table[int(index)]
    return dr.gather(mi.Float, table, index)


def gather_u(table, index):
    """Integer version of :func:`gather_f`."""
    if isinstance(table, (list, array)):
        return table[int(index)]
    return dr.gather(mi.UInt32, table, index)
