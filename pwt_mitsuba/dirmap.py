"""Barycentric interpolation over measured directions, as lookup tables.

A :class:`DirectionMap` turns a direction set into the small tables the
plugins need to interpolate between measured directions inside a kernel:

* the Delaunay triangulation of the directions' paraboloid coordinates
  (:mod:`pwt_mitsuba.delaunay`): per triangle its three direction indices;
* a ``res x res`` **paraboloid map** over the square [-1, 1]^2 whose texel
  holds the triangle covering the texel centre (for texels outside the convex
  hull: the triangle nearest to it, by the largest minimum barycentric
  coordinate over every triangle; for sets so large that texels x triangles
  passes 2^26, the triangle containing the centre pulled radially onto the
  hull).  Built by rasterising each triangle's rows, so the work is the map's
  area plus the triangles' heights, not texels x triangles;
* at most :data:`~pwt_mitsuba.limits.MAX_DIRECTIONS` directions, checked
  first (duplicates and the limit raise :class:`BTFError` naming ``path``);
* a table of the hull's radius around its centroid (``n_angles`` entries, over
  the *diamond angle* of :func:`diamond_angle`: a monotonic stand-in for the
  polar angle that costs one division instead of an ``atan2``), used to pull a
  direction outside the measured range (grazing, below the horizon) radially
  back onto the hull, so lookups there stay finite and vary continuously.

At lookup time (:meth:`pwt_mitsuba.plugins.dirtables.DirectionTables.weights`) the
barycentric weights are computed exactly from the triangle's row of
:meth:`DirectionMap.barycentric_rows` (its first vertex and the linear map to
the weights: one packet read per lookup, no division), then clamped to >= 0 and
renormalised, so the weights are exact inside the hull up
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

import bisect
import itertools
import math

import drjit as dr

from . import compute as C
from .delaunay import convex_hull, delaunay, find_duplicate
from .directions import Directions
from .errors import BTFError
from .limits import MAX_DIRECTIONS

__all__ = ["DirectionMap", "MAX_DIRECTIONS", "diamond_angle", "diamond_ray"]

#: hull triangles on each side of a texel's angle compared for texels outside the hull
_HULL_REACH = 3

#: texels x triangles up to which texels outside the hull compare every triangle
_EXACT_OUTSIDE = 1 << 26

#: lanes per kernel of the map build
_CHUNK = 1 << 22

#: the triangle maps built so far, by (points, resolution); the oldest is dropped past
#: _MAPS_KEPT (a map is a list of res^2 ints, read only)
_MAPS = {}
_MAPS_KEPT = 8


def diamond_angle(dx, dy):
    """The diamond angle of the vector ``(dx, dy)``, in [0, 4): where the ray through it
    meets the square ``|x| + |y| = 1``, counted counter-clockwise from ``(1, 0)`` (1 at
    ``(0, 1)``, 2 at ``(-1, 0)``, 3 at ``(0, -1)``).  Monotonic in the polar angle, one
    division and no ``atan2``: the hull radius table is indexed by it.  Dr.Jit arrays of
    any backend, or Python floats.

    >>> [diamond_angle(x, y) for x, y in ((1, 0), (1, 1), (0, 2), (-1, 0), (0, -1), (1, -1))]
    [0.0, 0.5, 1.0, 2.0, 3.0, 3.5]
    """
    if isinstance(dx, (int, float)) and isinstance(dy, (int, float)):
        t = dy / max(abs(dx) + abs(dy), 1e-30)
        return float(t if dx >= 0 and dy >= 0 else 4.0 + t if dx >= 0 else 2.0 - t)
    t = dy / dr.maximum(dr.abs(dx) + dr.abs(dy), 1e-30)
    return dr.select(dx >= 0, dr.select(dy >= 0, t, 4.0 + t), 2.0 - t)


def diamond_ray(a: float) -> tuple:
    """The point of the square ``|x| + |y| = 1`` at diamond angle ``a`` (the inverse of
    :func:`diamond_angle`).

    >>> [diamond_ray(a) for a in (0.0, 0.5, 1.5, 2.5, 3.5)]
    [(1.0, 0.0), (0.5, 0.5), (-0.5, 0.5), (-0.5, -0.5), (0.5, -0.5)]
    """
    a = a % 4.0
    t = a if a < 1.0 else 2.0 - a if a < 3.0 else a - 4.0
    return ((1.0 - abs(t)) * (1.0 if a < 1.0 or a >= 3.0 else -1.0), t)


class DirectionMap:
    """Tables for barycentric interpolation over ``dirs`` (see module doc)."""

    def __init__(self, dirs: Directions, res: int = 512, n_angles: int = 512, path=None):
        self.dirs = dirs
        self.path = None if path is None else str(path)
        self.res = int(res)
        self.n_angles = int(n_angles)
        if len(dirs) > MAX_DIRECTIONS:
            raise BTFError(self.path, f"the direction set has {len(dirs)} directions; at most "
                                      f"{MAX_DIRECTIONS} are supported")
        pts = dirs.paraboloid()
        self.points = pts
        if len(pts) < 3:
            # one or two directions: degenerate "triangles" repeat the vertices
            if len(pts) == 2 and find_duplicate(pts) is not None:
                raise BTFError(self.path, self._duplicate_problem(0, 1))
            idx = [0, min(1, len(pts) - 1), min(1, len(pts) - 1)]
            self.triangles = [tuple(idx)]
            self.tri_of_texel = [0] * (self.res * self.res)
            self.centroid = pts[0] if len(pts) == 1 else (
                (pts[0][0] + pts[1][0]) / 2, (pts[0][1] + pts[1][1]) / 2)
            self.hull_radius = [0.0] * self.n_angles
            self.degenerate = True
            return
        dup = find_duplicate(pts)
        if dup is not None:
            raise BTFError(self.path, self._duplicate_problem(*dup))
        try:
            self.triangles = delaunay(pts)
        except ValueError as e:
            raise BTFError(self.path, f"cannot triangulate the direction set: {e}") from None
        self.degenerate = False
        hull = convex_hull(pts)
        cx = sum(pts[i][0] for i in hull) / len(hull)
        cy = sum(pts[i][1] for i in hull) / len(hull)
        self.centroid = (cx, cy)
        self.hull_radius = self._hull_radii(cx, cy, hull, pts)
        # the map is a function of the points and the resolution: a scene whose materials
        # share a direction set (every UBO capture, a pwt file and its ground truth)
        # builds it once
        key = (tuple(pts), self.res)
        cached = _MAPS.get(key)
        if cached is None:
            cached = self._build_map()
            if len(_MAPS) >= _MAPS_KEPT:
                _MAPS.pop(next(iter(_MAPS)))
            _MAPS[key] = cached
        self.tri_of_texel = cached

    def _duplicate_problem(self, i, j):
        d = self.dirs
        return (f"directions {i} and {j} coincide (theta {d.theta[i]:g}, phi {d.phi[i]:g} "
                f"and theta {d.theta[j]:g}, phi {d.phi[j]:g} deg): duplicate directions")

    @staticmethod
    def _ray_edge(cx, cy, dx, dy, a, b):
        ax, ay = a
        bx, by = b
        ex, ey = bx - ax, by - ay
        den = dx * ey - dy * ex
        if abs(den) < 1e-15:
            return float("inf")
        t = ((ax - cx) * ey - (ay - cy) * ex) / den
        s = ((ax - cx) * dy - (ay - cy) * dx) / den
        return t if t > 0 and -1e-9 <= s <= 1 + 1e-9 else float("inf")

    def _hull_radii(self, cx, cy, hull, pts):
        """Per ray of diamond angle 4 k / n_angles (:func:`diamond_angle`): the distance
        from (cx, cy) to the hull.

        The hull is counter-clockwise around its centroid, so its vertices'
        angles increase around the circle: the edge a ray crosses is found by
        bisection and only it and its two neighbours are intersected (the
        crossing at a vertex takes the nearer of two edges, as a scan over all
        edges would).
        """
        h = len(hull)
        ang = [math.atan2(pts[i][1] - cy, pts[i][0] - cx) % (2 * math.pi) for i in hull]
        k0 = min(range(h), key=ang.__getitem__)
        order = [hull[(k0 + k) % h] for k in range(h)]
        sa = [ang[(k0 + k) % h] for k in range(h)]
        out = []
        for k in range(self.n_angles):
            rx, ry = diamond_ray(4.0 * k / self.n_angles)
            a = math.atan2(ry, rx) % (2 * math.pi)
            dx, dy = math.cos(a), math.sin(a)
            e = bisect.bisect_right(sa, a) - 1          # edge order[e] -> order[e + 1]
            best = float("inf")
            for j in (e - 1, e, e + 1):
                best = min(best, self._ray_edge(cx, cy, dx, dy, pts[order[j % h]],
                                                pts[order[(j + 1) % h]]))
            out.append(best if math.isfinite(best) else 0.0)
        return out

    def _build_map(self):
        """Per texel of the res x res map: the triangle covering its centre.

        The triangle with the largest minimum barycentric coordinate at the
        texel centre (float32, the lowest triangle index on ties).  Candidates
        are the triangles whose rows cover the texel (each triangle's bounding
        box split into rows, each row's span widened by a texel: work
        proportional to the map's area plus the triangles' heights, never
        texels x triangles); texels left with no covering triangle (outside
        the hull) compare the triangles on the hull near their angle around
        the centroid.
        """
        r = self.res
        P = self.points
        T = self.triangles
        nt = len(T)
        ax, ay, bx, by, cx, cy = self._vertex_arrays()
        # differences of two vertex coordinates in double precision, then rounded, like
        # the plain scan this reproduces
        eyy = C.Float([P[c][1] - P[a][1] for a, _, c in T])
        exx = C.Float([P[c][0] - P[a][0] for a, _, c in T])
        dd = C.Float([(P[b][0] - P[a][0]) * (P[c][1] - P[a][1])
                      - (P[b][1] - P[a][1]) * (P[c][0] - P[a][0]) for a, b, c in T])
        best = dr.full(C.Float, -1e30, r * r)
        best_id = dr.full(C.UInt32, 0xFFFFFFFF, r * r)

        def score(t, x, y):
            """Minimum barycentric coordinate of texel (x, y)'s centre in triangle t."""
            u = (C.Float(x) + 0.5) / r * 2.0 - 1.0
            v = (C.Float(y) + 0.5) / r * 2.0 - 1.0
            g = lambda a: dr.gather(C.Float, a, t)          # noqa: E731
            Ax, Ay, Bx, By, Cx, Cy, d = g(ax), g(ay), g(bx), g(by), g(cx), g(cy), g(dd)
            w0 = ((Bx - u) * (Cy - v) - (By - v) * (Cx - u)) / d
            w1 = ((u - Ax) * g(eyy) - (v - Ay) * g(exx)) / d
            w2 = 1.0 - w0 - w1
            return dr.minimum(dr.minimum(w0, w1), w2)

        inside = self._row_chunks(score)
        _reduce(inside, best, None)
        # texels outside the hull (no triangle covers their centre)
        miss = dr.compress(best < 0.0)
        nm = dr.width(miss)
        if nm and nt * nm <= _EXACT_OUTSIDE:
            # every triangle, as the definition says
            per = max(1, _CHUNK // nm)
            chunks = []
            for t0 in range(0, nt, per):
                def chunk(t0=t0):
                    k = min(per, nt - t0)
                    lane = dr.arange(C.UInt32, nm * k)
                    t = lane // nm + t0
                    texel = dr.gather(C.UInt32, miss, lane % nm)
                    return t, texel, score(t, texel % r, texel // r)
                chunks.append(chunk)
            # the maxima of both candidate sets first, then the lowest index reaching them
            _reduce(chunks, best, None)
            _reduce(inside + chunks, best, best_id, maxima=False)
        else:
            _reduce(inside, best, best_id, maxima=False)
            if nm:
                self._outside_near_hull(miss, score, best, best_id)
        best_id = dr.select(best_id == 0xFFFFFFFF, 0, best_id)
        dr.eval(best_id)
        return C.to_numpy(best_id, "int64").tolist()          # one host transfer

    def _vertex_arrays(self):
        """The triangles' vertex coordinates ``(ax, ay, bx, by, cx, cy)``, float32 arrays."""
        P, T = self.points, self.triangles
        return tuple(C.Float([P[tri[k]][j] for tri in T]) for k in range(3) for j in range(2))

    def _row_chunks(self, score):
        """Candidate (triangle, texel) lanes of the map, as chunks: each triangle's
        bounding-box rows (texel-centre coordinates, one texel margin), each row's span
        widened by a texel; ``score(t, x, y)`` scores a lane."""
        r = self.res
        P = self.points
        T = self.triangles
        ax, ay, bx, by, cx, cy = self._vertex_arrays()

        def tx(x):                                           # continuous texel coordinate
            return (x + 1.0) * 0.5 * r - 0.5
        rows = []
        for a, b, c in T:
            ys = (tx(P[a][1]), tx(P[b][1]), tx(P[c][1]))
            y0 = max(0, int(math.floor(min(ys))) - 1)
            y1 = min(r - 1, int(math.ceil(max(ys))) + 1)
            rows.append(max(0, y1 - y0 + 1))
            rows.append(y0)
        nrows, row0 = rows[0::2], rows[1::2]
        total = sum(nrows)
        if total:
            # lane -> (triangle, row): mark where each triangle's rows begin, then cumsum
            off = list(itertools.accumulate(nrows, initial=0))
            marks = dr.zeros(C.UInt32, total)
            starts = [o for o in off[1:-1] if o < total]
            if starts:
                dr.scatter_reduce(dr.ReduceOp.Add, marks, 1, C.UInt32(starts))
            t = dr.cumsum(marks)
            y = dr.arange(C.UInt32, total) - dr.gather(C.UInt32, C.UInt32(off[:-1]), t) \
                + dr.gather(C.UInt32, C.UInt32(row0), t)
            # the triangle's x extent over the band y +- 1 texel (edges clipped to the band)
            yc = C.Float(y)
            lo, hi = yc - 1.0, yc + 1.0
            g = lambda a: dr.gather(C.Float, a, t) * (0.5 * r) + (0.5 * r - 0.5)  # noqa: E731
            X = (g(ax), g(bx), g(cx))
            Y = (g(ay), g(by), g(cy))
            xmin = dr.full(C.Float, 1e30, total)
            xmax = dr.full(C.Float, -1e30, total)
            for k in range(3):
                px, py, qx, qy = X[k], Y[k], X[(k + 1) % 3], Y[(k + 1) % 3]
                hit = (dr.maximum(py, qy) >= lo) & (dr.minimum(py, qy) <= hi)
                dy = qy - py
                flat = dr.abs(dy) < 1e-12
                s0 = dr.select(flat, 0.0, dr.clip((lo - py) / dr.select(flat, 1.0, dy), 0, 1))
                s1 = dr.select(flat, 1.0, dr.clip((hi - py) / dr.select(flat, 1.0, dy), 0, 1))
                x0_, x1_ = px + (qx - px) * s0, px + (qx - px) * s1
                xmin = dr.select(hit, dr.minimum(xmin, dr.minimum(x0_, x1_)), xmin)
                xmax = dr.select(hit, dr.maximum(xmax, dr.maximum(x0_, x1_)), xmax)
            xa = dr.clip(C.Int32(dr.floor(dr.clip(xmin, -2.0, r + 1.0))) - 1, 0, r - 1)
            xb = dr.clip(C.Int32(dr.ceil(dr.clip(xmax, -2.0, r + 1.0))) + 1, 0, r - 1)
            cnt = dr.select(xmax >= xmin, C.UInt32(dr.maximum(xb - xa + 1, 0)), 0)
            dr.eval(t, y, xa, cnt)
            # lane -> (row, column)
            coff = dr.cumsum(cnt)
            ntex = int(coff[total - 1]) if total else 0
            first = coff - cnt
            rows_t, rows_y, rows_x = t, y, C.UInt32(xa)
            chunks = []
            for c0 in range(0, ntex, _CHUNK):
                def chunk(c0=c0):
                    lane = dr.arange(C.UInt32, c0, min(c0 + _CHUNK, ntex))
                    row = dr.binary_search(0, total,
                                           lambda i: dr.gather(C.UInt32, first, i) <= lane)
                    row = dr.maximum(row, 1) - 1
                    tt = dr.gather(C.UInt32, rows_t, row)
                    yy = dr.gather(C.UInt32, rows_y, row)
                    xx = dr.gather(C.UInt32, rows_x, row) + lane - dr.gather(C.UInt32, first, row)
                    return tt, yy * r + xx, score(tt, xx, yy)
                chunks.append(chunk)
            return chunks
        return []

    def _outside_near_hull(self, miss, score, best, best_id):
        """Large sets: texels ``miss`` outside the hull take the triangle containing their
        centre pulled radially onto the hull (:meth:`clamp`), found among the hull
        triangles near the centre's angle and their neighbours."""
        r = self.res
        bnd = self._boundary_triangles()
        nb = len(bnd)
        edges = {}
        for t, (a, b, c) in enumerate(self.triangles):
            for e in ((a, b), (b, c), (c, a)):
                edges[e] = t
        near = []
        for k in range(nb):
            cand = {bnd[(k + j) % nb][1] for j in range(-_HULL_REACH, _HULL_REACH + 1)}
            for t in list(cand):
                a, b, c = self.triangles[t]
                cand.update(edges[(y, x)] for x, y in ((a, b), (b, c), (c, a)) if (y, x) in edges)
            near.append(sorted(cand))
        width = max(len(c) for c in near)
        table = C.UInt32([c[min(j, len(c) - 1)] for c in near for j in range(width)])
        ang = C.Float([a for a, _ in bnd])
        mu = (C.Float(miss % r) + 0.5) / r * 2.0 - 1.0
        mv = (C.Float(miss // r) + 0.5) / r * 2.0 - 1.0
        du, dv = mu - self.centroid[0], mv - self.centroid[1]
        th = dr.atan2(dv, du)
        th = dr.select(th < 0, th + 2 * math.pi, th)
        s = diamond_angle(du, dv) * (self.n_angles / 4.0)
        k = C.UInt32(dr.clip(C.Int32(dr.floor(s)), 0, self.n_angles - 1))
        f = dr.clip(s - C.Float(k), 0.0, 1.0)
        hr = C.Float(list(self.hull_radius) + [self.hull_radius[0]])
        rh = dr.lerp(dr.gather(C.Float, hr, k), dr.gather(C.Float, hr, k + 1), f) * (1.0 - 1e-5)
        sc = rh / dr.maximum(dr.sqrt(du * du + dv * dv), 1e-12)
        # texel coordinates of the pulled point, so score() sees it as a "centre"
        px = ((self.centroid[0] + du * sc) + 1.0) * 0.5 * r - 0.5
        py = ((self.centroid[1] + dv * sc) + 1.0) * 0.5 * r - 0.5
        kb = dr.binary_search(0, nb, lambda i: dr.gather(C.Float, ang, i) <= th)
        kb = dr.select(kb == 0, nb - 1, kb - 1)
        inner = dr.full(C.Float, -1e30, dr.width(miss))
        inner_id = dr.full(C.UInt32, 0xFFFFFFFF, dr.width(miss))
        slot = dr.arange(C.UInt32, dr.width(miss))
        chunks = []
        for j in range(width):
            def chunk(j=j):
                t = dr.gather(C.UInt32, table, kb * width + j)
                return t, slot, score(t, px, py)
            chunks.append(chunk)
        _reduce(chunks, inner, inner_id)
        dr.scatter(best, inner, miss)
        dr.scatter(best_id, inner_id, miss)

    def _boundary_triangles(self):
        """``(angle of the edge's midpoint around the centroid, triangle)`` per edge of
        the triangulation's boundary, sorted by angle."""
        edges = {}
        for t, (a, b, c) in enumerate(self.triangles):
            for e in ((a, b), (b, c), (c, a)):
                edges[e] = t
        P = self.points
        cx, cy = self.centroid
        out = []
        for (a, b), t in edges.items():
            if (b, a) in edges:
                continue
            mx, my = (P[a][0] + P[b][0]) / 2, (P[a][1] + P[b][1]) / 2
            out.append((math.atan2(my - cy, mx - cx) % (2 * math.pi), t))
        out.sort()
        return out

    def clamp(self, u: float, v: float) -> tuple:
        """Host version of the kernels' hull clamp: ``(u', v', outside)``."""
        du, dv = u - self.centroid[0], v - self.centroid[1]
        r = math.hypot(du, dv)
        s = diamond_angle(du, dv) * (self.n_angles / 4.0)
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
        :meth:`pwt_mitsuba.plugins.dirtables.DirectionTables.weights` (hull clamp,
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
        rec = self.barycentric_rows()
        for u, v in points:
            u, v, _ = self.clamp(float(u), float(v))
            ix = min(max(int(math.floor((u + 1.0) * 0.5 * r)), 0), r - 1)
            iy = min(max(int(math.floor((v + 1.0) * 0.5 * r)), 0), r - 1)
            t = self.tri_of_texel[iy * r + ix]
            ax, ay, a1, b1, a2, b2 = rec[t]
            du, dv = u - ax, v - ay
            w1 = a1 * du + b1 * dv
            w2 = a2 * du + b2 * dv
            w0 = 1.0 - w1 - w2
            w0, w1, w2 = max(w0, 0.0), max(w1, 0.0), max(w2, 0.0)
            s = max(w0 + w1 + w2, 1e-12)
            out.append((self.triangles[t], (w0 / s, w1 / s, w2 / s)))
        return out

    def barycentric_rows(self) -> list:
        """Per triangle ``(ax, ay, a1, b1, a2, b2)``: the barycentric weights of a point
        ``(u, v)`` are ``w1 = a1 du + b1 dv``, ``w2 = a2 du + b2 dv``, ``w0 = 1 - w1 - w2``
        with ``(du, dv) = (u - ax, v - ay)`` relative to the first vertex (so a lookup
        needs one row, no division, and no cancellation for small triangles far from
        the centre).

        >>> from pwt_mitsuba.directions import Directions
        >>> m = DirectionMap(Directions.ubo81(), res=64)
        >>> ax, ay, a1, b1, a2, b2 = m.barycentric_rows()[0]
        >>> (bx, by), (cx, cy) = (m.points[k] for k in m.triangles[0][1:])
        >>> round(a1 * (bx - ax) + b1 * (by - ay), 9), round(a2 * (cx - ax) + b2 * (cy - ay), 9)
        (1.0, 1.0)
        """
        if getattr(self, "_rows", None) is None:
            P = self.points
            rows = []
            for a, b, c in self.triangles:
                (ax, ay), (bx, by), (cx, cy) = P[a], P[b], P[c]
                d = (bx - ax) * (cy - ay) - (by - ay) * (cx - ax)
                if d == 0.0:                      # degenerate sets (one triangle of repeats)
                    rows.append((ax, ay, 0.0, 0.0, 0.0, 0.0))
                    continue
                rows.append((ax, ay, (cy - ay) / d, -(cx - ax) / d, -(by - ay) / d,
                             (bx - ax) / d))
            self._rows = rows
        return self._rows

    def tables(self) -> dict:
        """Flat Python lists of every table (for conversion to a variant's types)."""
        return {
            "tri_vertices": [k for t in self.triangles for k in t],
            "barycentric_rows": [x for row in self.barycentric_rows() for x in row],
            "points": [c for p in self.points for c in p],
            "tri_of_texel": self.tri_of_texel,
            "hull_radius": self.hull_radius,
            "centroid": self.centroid,
            "res": self.res,
            "n_angles": self.n_angles,
        }


def _reduce(chunks, best, best_id, maxima=True):
    """``chunks``: callables giving ``(triangle, texel, score)`` lanes.  The
    largest score per texel first, then the lowest triangle index reaching it."""
    for chunk in chunks if maxima else ():
        t, texel, m = chunk()
        dr.scatter_reduce(dr.ReduceOp.Max, best, m, texel, m == m)   # NaN never wins
        dr.eval(best)
    for chunk in chunks if best_id is not None else ():
        t, texel, m = chunk()
        tie = (m == m) & (m == dr.gather(C.Float, best, texel))
        dr.scatter_reduce(dr.ReduceOp.Min, best_id, t, texel, tie)
        dr.eval(best_id)
