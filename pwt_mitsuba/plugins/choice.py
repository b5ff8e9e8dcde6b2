"""Stochastic filtering's random numbers and choices, the same in both BSDFs.

:func:`lookup_random` hashes a lookup's inputs (:func:`hash_words`, xxHash32's
short-input path in uint32 arithmetic in every variant), so the ``btf`` and ``pwt``
BSDFs make the same choices for the same lookup; :func:`choose` selects one corner by
its weight.  Everything here must be called after ``mi.set_variant``.
"""

from __future__ import annotations

import struct

import drjit as dr
import mitsuba as mi

from .gather import jit

__all__ = ["LIGHT_NUMBER", "lookup_random", "hash_words", "choose"]

# xxHash32's primes; the mixing is xxHash32's short-input path (a round per 32-bit
# word, then its avalanche), evaluated in uint32 arithmetic in every variant
_P1, _P2, _P3, _P4, _P5 = 0x9E3779B1, 0x85EBCA77, 0xC2B2AE3D, 0x27D4EB2F, 0x165667B1
_M32 = 0xFFFFFFFF


def _wrap(x):
    """uint32 wrap-around (JIT ``UInt32`` wraps by itself; scalar variants use ints)."""
    return x if jit() else x & _M32


def _rotl(x, r: int):
    return _wrap(x << r) | (x >> (32 - r))


def _avalanche(h):
    h = h ^ (h >> 15)
    h = _wrap(h * _P2)
    h = h ^ (h >> 13)
    h = _wrap(h * _P3)
    return h ^ (h >> 16)


def _float_bits(x):
    """The IEEE bits of float32 values ``x`` (``UInt32`` per lane, or an int)."""
    if jit():
        return dr.reinterpret_array(mi.UInt32, dr.detach(mi.Float(x)))
    return struct.unpack("<I", struct.pack("<f", float(x)))[0]


def hash_words(words, salt: int = 0):
    """xxHash32-style hash of 32-bit words (``UInt32`` per lane, or ints) with seed ``salt``."""
    h = (salt + _P5 + 4 * len(words)) & _M32
    for w in words:
        h = _wrap(h + _wrap(w * _P3))
        h = _wrap(_rotl(h, 17) * _P4)
    return _avalanche(h)


#: the index of :func:`lookup_random`'s number that also hashes ``wo`` (the light choice)
LIGHT_NUMBER = 1


def lookup_random(si, wo, count: int = 4, salt: int = 0):
    """``count`` uniform numbers in [0, 1) per lane, a hash of the lookup's inputs.

    The float bits of ``si.p``, ``si.wi`` and ``si.uv`` (as the BSDF receives them:
    local ``wi``, the mesh's uv) are hashed once (:func:`hash_words`), the *site*
    hash; number ``k`` is the avalanche of that hash plus ``(k + 1) * 0x9E3779B1``,
    its top 24 bits over 2^24.  Number :data:`LIGHT_NUMBER` (1, the light choice)
    hashes the site hash with the bits of ``wo`` instead.  So the view and texel
    choices (numbers 0, 2, 3, ...) depend on the site only: the lookups of one path
    vertex, which differ only in ``wo`` (the emitter sample's and the BSDF sample's),
    choose the same view and texel, and the second reads its texel record from
    cache (each lookup is still an unbiased estimate of the bilinear value; measured
    in the all-BTF scene at 256 x 256: ``bench/filtering.py``).  Both BSDFs call
    this one function, so for the same lookup the ground truth and a compressed
    file choose the same view, light and texel, and a difference of renders
    isolates the compression error.  ``si.p`` enters only the hash: lanes that
    differ only in ``si.p`` filter the same inputs with independent choices.
    """
    site = [_float_bits(c) for c in (si.p.x, si.p.y, si.p.z, si.wi.x, si.wi.y, si.wi.z,
                                       si.uv.x, si.uv.y)]
    h = hash_words(site, salt)
    out = []
    for k in range(count):
        base = h
        if k == LIGHT_NUMBER:
            base = hash_words([h] + [_float_bits(c) for c in (wo.x, wo.y, wo.z)], salt)
        r = _avalanche(_wrap(base + (((k + 1) * _P1) & _M32)))
        out.append(mi.Float(r >> 8) * (1.0 / (1 << 24)))
    return out


def choose(indices, weights, rnd):
    """One of ``indices`` picked with probability ``weights`` (non-negative, sum 1) by
    the uniform number ``rnd``; the chosen corner's estimate weighs 1 (weight /
    probability).

    ``rnd`` is scaled by the weights' sum, so rounding slack in the sum never
    selects a corner of zero weight.
    """
    cdfs, c = [], None
    for w in weights:
        c = w if c is None else c + w
        cdfs.append(c)
    r = rnd * cdfs[-1]
    chosen = indices[-1]
    for k in range(len(indices) - 2, -1, -1):
        if jit():
            chosen = dr.select(r < cdfs[k], mi.UInt32(indices[k]), mi.UInt32(chosen))
        elif float(r) < float(cdfs[k]):
            chosen = indices[k]
    return chosen
