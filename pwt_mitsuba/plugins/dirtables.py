"""Measured directions at a lookup: :class:`DirectionTables` (a
:class:`~pwt_mitsuba.dirmap.DirectionMap` as gatherable arrays, and the per-lane
barycentric weights of a direction) and :func:`light_paraboloid_clamped`.

Both BSDFs find their 3 view and 3 light corners here.  Everything here must be
called after ``mi.set_variant``.
"""

from __future__ import annotations

import struct

import drjit as dr
import mitsuba as mi

from ..dirmap import diamond_angle
from .gather import dyn_uint, gather_u, jit
from .packets import WordParts

__all__ = ["DirectionTables", "light_paraboloid_clamped"]


class DirectionTables:
    """A :class:`~pwt_mitsuba.dirmap.DirectionMap` as arrays of the active variant.

    :meth:`weights` maps paraboloid coordinates (u, v) of a direction to the
    indices of three measured directions and their barycentric weights.
    Directions outside the measured range are first pulled radially onto the
    hull of the measured set (:meth:`clamp`), so the weights stay valid and
    vary continuously.

    Per triangle one record of 8 32-bit words (JIT variants: read with one
    packet gather): its first vertex and the linear map to the weights
    (:meth:`~pwt_mitsuba.dirmap.DirectionMap.barycentric_rows`, float32 bits),
    then the three direction indices (16 bits each).  A lookup is then two
    dependent reads (the map's triangle, its record) and no division but the
    renormalisation, instead of a triangle, three vertex indices and six
    coordinates (measured in the all-BTF scene, 256 x 256 ``pwt`` with
    ``filter_type`` stochastic, with the packed map below: 1.60 -> 1.44 x the
    time of ``diffuse`` + ``bitmap`` in one run).
    """

    #: 32-bit words per triangle record
    RECORD = 8

    def __init__(self, dmap):
        t = dmap.tables()
        self.n = len(dmap.dirs)
        self.degenerate = dmap.degenerate
        self.res = int(t["res"])
        self.n_angles = int(t["n_angles"])
        self.cx, self.cy = (float(c) for c in t["centroid"])
        verts = t["tri_vertices"]
        if self.n > 0xFFFF:       # records hold 16-bit indices (limits.MAX_DIRECTIONS: 4096)
            raise ValueError(f"{self.n} directions: at most 65535 fit a triangle record")
        self.i1 = int(verts[1])           # the degenerate sets' second direction
        hull = list(t["hull_radius"]) + [t["hull_radius"][0]]
        if jit():
            # entries k and k + 1 side by side: the clamp reads both with one packet
            pairs = mi.Float([x for k in range(len(hull) - 1) for x in hull[k:k + 2]])
            self.hull = WordParts(dr.reinterpret_array(mi.UInt32, pairs), len(hull) - 1, 2)
        else:
            self.hull = [float(x) for x in hull]
        n_tri, rows = len(verts) // 3, t["barycentric_rows"]
        if not jit():
            self.map_bits = 32
            self.map = dyn_uint(t["tri_of_texel"])
            self.records = [tuple(float(struct.unpack("<f", struct.pack("<f", x))[0])
                                  for x in rows[6 * k:6 * k + 6]) + tuple(verts[3 * k:3 * k + 3])
                            for k in range(n_tri)]
            return
        # JIT variants pack the map's triangle ids into 8 or 16 bits (4 or 2 per word):
        # a lookup reads it at random, and a map of 512 x 512 words (1 MB) does not stay
        # in cache beside a texel store
        self.map_bits = 8 if n_tri <= 256 else 16 if n_tri <= 65536 else 32
        per = 32 // self.map_bits
        ids = mi.UInt32(t["tri_of_texel"])
        n_words = (dr.width(ids) + per - 1) // per
        word = dr.arange(mi.UInt32, n_words)
        self.map = mi.UInt32(0)
        for j in range(per):
            k = word * per + j
            self.map |= dr.gather(mi.UInt32, ids, k, k < dr.width(ids)) << (self.map_bits * j)
        # records [triangle][RECORD]: the row's 6 float32 bits, i0 | i1 << 16, i2
        bits = dr.reinterpret_array(mi.UInt32, mi.Float(rows))
        tv = mi.UInt32(verts)
        idx = dr.arange(mi.UInt32, n_tri * self.RECORD)
        tri, j = idx // self.RECORD, idx % self.RECORD
        self.records = dr.select(
            j < 6, dr.gather(mi.UInt32, bits, 6 * tri + dr.minimum(j, 5), j < 6),
            dr.select(j == 6, dr.gather(mi.UInt32, tv, 3 * tri) |
                      (dr.gather(mi.UInt32, tv, 3 * tri + 1) << 16),
                      dr.gather(mi.UInt32, tv, 3 * tri + 2)))
        dr.eval(self.map, self.records)

    def clamp(self, u, v):
        """Pull (u, v) radially onto the measured hull when outside it.

        Returns ``(u', v', outside)``.  The hull radius is read at the direction's
        diamond angle (:func:`~pwt_mitsuba.dirmap.diamond_angle`: one division, no
        ``atan2``; JIT variants read both table entries with one packet gather) and
        compared squared, so a direction inside pays no square root.
        """
        du, dv = u - self.cx, v - self.cy
        r2 = du * du + dv * dv
        s = diamond_angle(du, dv) * (self.n_angles / 4.0)
        k = mi.UInt32(dr.clip(mi.Int32(dr.floor(s)), 0, self.n_angles - 1))
        f = dr.clip(s - mi.Float(k), 0.0, 1.0)
        if jit():
            pair = self.hull.read(k, lambda w: True)
            h0, h1 = (dr.reinterpret_array(mi.Float, pair[w]) for w in (0, 1))
        else:
            h0, h1 = self.hull[int(k)], self.hull[int(k) + 1]
        rh = dr.lerp(h0, h1, f) * (1.0 - 1e-5)
        outside = r2 > rh * rh
        sc = dr.select(outside, rh * dr.rsqrt(dr.maximum(r2, 1e-24)), 1.0)
        return self.cx + du * sc, self.cy + dv * sc, outside

    def _triangle(self, texel):
        """The map's triangle id at ``texel`` (unpacked from 8 or 16 bits on JIT variants)."""
        if self.map_bits == 32:
            return gather_u(self.map, texel)
        shift = 2 if self.map_bits == 8 else 1
        word = dr.gather(mi.UInt32, self.map, texel >> shift)
        return (word >> ((texel & ((1 << shift) - 1)) * self.map_bits)) & ((1 << self.map_bits) - 1)

    def _record(self, t):
        """The triangle's record: ``(ax, ay, a1, b1, a2, b2), (i0, i1, i2)``."""
        if isinstance(self.records, list):
            rec = self.records[int(t)]
            return rec[:6], rec[6:]
        w = dr.gather(mi.ArrayXu, self.records, t, shape=(self.RECORD, dr.width(t)))
        f = tuple(dr.reinterpret_array(mi.Float, w[k]) for k in range(6))
        return f, (w[6] & 0xFFFF, w[6] >> 16, w[7])

    def local_weights(self, w):
        """:meth:`weights` of a local direction ``w`` in the upper hemisphere (its
        paraboloid coordinates)."""
        d = 1.0 / (1.0 + dr.maximum(w.z, 0.0))
        return self.weights(w.x * d, w.y * d)

    def weights(self, u, v, clamped: bool = False):
        """Indices ``(i0, i1, i2)`` and weights ``(w0, w1, w2)`` (sum 1, >= 0).

        ``clamped``: (u, v) already went through :meth:`clamp` (e.g. from
        :func:`light_paraboloid_clamped`), so it is not clamped again.
        """
        if self.degenerate:
            z, i1 = mi.UInt32(0), mi.UInt32(self.i1)
            return (z, i1, i1), (mi.Float(0.5), mi.Float(0.5) if self.n > 1 else mi.Float(0.0),
                                 mi.Float(0.0) if self.n > 1 else mi.Float(0.5))
        if not clamped:
            u, v, _ = self.clamp(u, v)
        r = self.res
        ix = mi.UInt32(dr.clip(mi.Int32(dr.floor((u + 1.0) * 0.5 * r)), 0, r - 1))
        iy = mi.UInt32(dr.clip(mi.Int32(dr.floor((v + 1.0) * 0.5 * r)), 0, r - 1))
        (ax, ay, a1, b1, a2, b2), idx = self._record(self._triangle(iy * r + ix))
        du, dv = u - ax, v - ay
        w1 = dr.fma(a1, du, b1 * dv)
        w2 = dr.fma(a2, du, b2 * dv)
        w0 = 1.0 - w1 - w2
        w0, w1, w2 = dr.maximum(w0, 0.0), dr.maximum(w1, 0.0), dr.maximum(w2, 0.0)
        inv = 1.0 / dr.maximum(w0 + w1 + w2, 1e-12)
        return idx, (w0 * inv, w1 * inv, w2 * inv)


def light_paraboloid_clamped(tables: DirectionTables, wo, cosine_included: bool):
    """Paraboloid coordinates of light ``wo`` pulled into the measured range.

    Returns ``(u, v, factor)``: when the light lies beyond the measured range
    its direction is clamped onto the hull, and ``factor`` =
    cos(theta_light) / cos(theta_clamped) (for data that includes the cosine)
    makes the value fall continuously to zero at the horizon.
    """
    z = dr.maximum(wo.z, 0.0)
    d = 1.0 / (1.0 + z)
    u, v = wo.x * d, wo.y * d
    uc, vc, outside = tables.clamp(u, v)
    factor = mi.Float(1.0)
    if cosine_included:
        # z / z_c with z_c = (1 - r^2) / (1 + r^2), the clamped point's cosine (at least
        # 1e-6): one division
        r2 = uc * uc + vc * vc
        factor = dr.select(outside, z * (1.0 + r2) /
                           dr.maximum(1.0 - r2, 1e-6 * (1.0 + r2)), 1.0)
    return uc, vc, factor
