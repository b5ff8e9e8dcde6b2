"""Barycentric interpolation over measured directions, as lookup tables.

A :class:`DirectionMap` turns a direction set into the small tables the
plugins need to interpolate between measured directions inside a kernel:

* the Delaunay triangulation of the directions' paraboloid coordinates
  (:mod:`pwt_mitsuba.delaunay`): per triangle its three direction indices;
* a ``res x res`` **paraboloid map** over the square [-1, 1]^2 whose texel
  holds the triangle covering the texel centre (for texels outside the convex
  hull: the triangle nearest to it, by the largest minimum barycentric
  coordinate);
* a table of the hull's radius around its centroid (``n_angles`` entries),
  used to pull a direction outside the measured range (grazing, below the
  horizon) radially back onto the hull, so lookups there stay finite and vary
  continuously.

At lookup time (:meth:`pwt_mitsuba.plugins.common.DirectionTables.weights`) the
barycentric weights are computed exactly from the triangle's vertices, then
clamped to >= 0 and renormalised, so the weights are exact inside the hull up
to the map's resolution (texels that straddle an edge: a weight error below
about texel size / triangle size).

Example
-------
>>> from pwt_mitsuba.directions import Directions
>>> m = DirectionMap(Directions.ubo81(), res=64)
>>> len(m.triangles), len(m.tri_of_texel), m.res
(136, 4096, 64)
"""

from __future__ import annotations

import math

import drjit as dr

from . import compute as C
from .delaunay import convex_hull, delaunay
from .directions import Directions
from .errors import BTFError

__all__ = ["DirectionMap"]


class DirectionMap:
    """Tables for barycentric interpolation over ``dirs`` (see module doc)."""

    def __init__(self, dirs: Directions, res: int = 512, n_angles: int = 512):
        self.dirs = dirs
        self.res = int(res)
        self.n_angles = int(n_angles)
        pts = dirs.paraboloid()
        self.points = pts
        if len(pts) < 3:
            # one or two directions: degenerate "triangles" repeat the vertices
            idx = [0, min(1, len(pts) - 1), min(1, len(pts) - 1)]
            self.triangles = [tuple(idx)]
            self.tri_of_texel = [0] * (self.res * self.res)
            self.centroid = pts[0] if len(pts) == 1 else (
                (pts[0][0] + pts[1][0]) / 2, (pts[0][1] + pts[1][1]) / 2)
            self.hull_radius = [0.0] * self.n_angles
            self.degenerate = True
            return
        try:
            self.triangles = delaunay(pts)
        except ValueError as e:
            raise BTFError(None, f"cannot triangulate the direction set: {e}") from None
        self.degenerate = False
        hull = convex_hull(pts)
        cx = sum(pts[i][0] for i in hull) / len(hull)
        cy = sum(pts[i][1] for i in hull) / len(hull)
        self.centroid = (cx, cy)
        self.hull_radius = [self._ray_hull(cx, cy, 2 * math.pi * k / self.n_angles, hull, pts)
                            for k in range(self.n_angles)]
        self.tri_of_texel = self._build_map()

    @staticmethod
    def _ray_hull(cx, cy, ang, hull, pts):
        dx, dy = math.cos(ang), math.sin(ang)
        best = float("inf")
        for k in range(len(hull)):
            ax, ay = pts[hull[k]]
            bx, by = pts[hull[(k + 1) % len(hull)]]
            ex, ey = bx - ax, by - ay
            den = dx * ey - dy * ex
            if abs(den) < 1e-15:
                continue
            t = ((ax - cx) * ey - (ay - cy) * ex) / den
            s = ((ax - cx) * dy - (ay - cy) * dx) / den
            if t > 0 and -1e-9 <= s <= 1 + 1e-9:
                best = min(best, t)
        return best if math.isfinite(best) else 0.0

    def _build_map(self):
        """Per texel of the res x res map: the triangle covering its centre."""
        r = self.res
        i = dr.arange(C.UInt32, r * r)
        u = (C.Float(i % r) + 0.5) / r * 2.0 - 1.0
        v = (C.Float(i // r) + 0.5) / r * 2.0 - 1.0
        best = dr.full(C.Float, -1e30, r * r)
        best_id = dr.zeros(C.UInt32, r * r)
        P = self.points
        for t, (a, b, c) in enumerate(self.triangles):
            (ax, ay), (bx, by), (cx, cy) = P[a], P[b], P[c]
            d = (bx - ax) * (cy - ay) - (by - ay) * (cx - ax)
            w0 = ((bx - u) * (cy - v) - (by - v) * (cx - u)) / d
            w1 = ((u - ax) * (cy - ay) - (v - ay) * (cx - ax)) / d
            w2 = 1.0 - w0 - w1
            m = dr.minimum(dr.minimum(w0, w1), w2)
            take = m > best
            best = dr.select(take, m, best)
            best_id = dr.select(take, t, best_id)
            if t % 32 == 31:
                dr.eval(best, best_id)
        dr.eval(best_id)
        return [int(x) for x in best_id]

    def clamp(self, u: float, v: float) -> tuple:
        """Host version of the kernels' hull clamp: ``(u', v', outside)``."""
        du, dv = u - self.centroid[0], v - self.centroid[1]
        r = math.hypot(du, dv)
        ang = math.atan2(dv, du)
        if ang < 0:
            ang += 2 * math.pi
        s = ang * (self.n_angles / (2 * math.pi))
        k = min(max(int(math.floor(s)), 0), self.n_angles - 1)
        f = min(max(s - k, 0.0), 1.0)
        hr = self.hull_radius
        rh = (hr[k] + (hr[(k + 1) % self.n_angles] - hr[k]) * f) * (1.0 - 1e-5)
        if r > rh:
            sc = rh / max(r, 1e-12)
            return self.centroid[0] + du * sc, self.centroid[1] + dv * sc, True
        return u, v, False

    def weights(self, points) -> list:
        """Barycentric interpolation of paraboloid points, computed on the host.

        The same computation as the plugins' per-lane
        :meth:`pwt_mitsuba.plugins.common.DirectionTables.weights` (hull clamp,
        triangle from the map, exact weights clamped to >= 0 and renormalised),
        so a decoder and a BSDF built on one map agree.  Returns one
        ``((i0, i1, i2), (w0, w1, w2))`` per point.

        >>> from pwt_mitsuba.directions import Directions
        >>> m = DirectionMap(Directions.ubo81(), res=64)
        >>> (idx, w), = m.weights([m.points[5]])
        >>> round(sum(wi for i, wi in zip(idx, w) if i == 5), 6)
        1.0
        """
        out = []
        if self.degenerate:
            i1 = self.triangles[0][1]
            half = (0.5, 0.5, 0.0) if len(self.points) > 1 else (0.5, 0.0, 0.5)
            return [((0, i1, i1), half) for _ in points]
        r = self.res
        P = self.points
        for u, v in points:
            u, v, _ = self.clamp(float(u), float(v))
            ix = min(max(int(math.floor((u + 1.0) * 0.5 * r)), 0), r - 1)
            iy = min(max(int(math.floor((v + 1.0) * 0.5 * r)), 0), r - 1)
            a, b, c = self.triangles[self.tri_of_texel[iy * r + ix]]
            (ax, ay), (bx, by), (cx, cy) = P[a], P[b], P[c]
            d = (bx - ax) * (cy - ay) - (by - ay) * (cx - ax)
            w0 = ((bx - u) * (cy - v) - (by - v) * (cx - u)) / d
            w1 = ((u - ax) * (cy - ay) - (v - ay) * (cx - ax)) / d
            w2 = 1.0 - w0 - w1
            w0, w1, w2 = max(w0, 0.0), max(w1, 0.0), max(w2, 0.0)
            t = max(w0 + w1 + w2, 1e-12)
            out.append(((a, b, c), (w0 / t, w1 / t, w2 / t)))
        return out

    def tables(self) -> dict:
        """Flat Python lists of every table (for conversion to a variant's types)."""
        return {
            "tri_vertices": [k for t in self.triangles for k in t],
            "points": [c for p in self.points for c in p],
            "tri_of_texel": self.tri_of_texel,
            "hull_radius": self.hull_radius,
            "centroid": self.centroid,
            "res": self.res,
            "n_angles": self.n_angles,
        }
