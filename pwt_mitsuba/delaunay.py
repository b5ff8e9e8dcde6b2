"""Delaunay triangulation of direction sets in the paraboloid disk.

BTF renderers interpolate between measured directions with barycentric weights
on a Delaunay triangulation of the directions' paraboloid coordinates
(btflib does the same).  The triangulation is Bowyer-Watson insertion in
double precision, in index order, with a point-location *walk*: each point is
located by walking from a triangle of the nearest already-inserted direction
(a uniform grid of cells remembers the last direction inserted in each), and
its cavity (the triangles whose circumcircle contains it) is grown from the
containing triangle across neighbours.  That is O(n log n) expected for any
order of the directions; nothing scans all triangles.

Measured rings are co-circular, so ties in the in-circle test are broken
consistently: a point exactly on a circumcircle (within a relative 1e-12)
does not break the triangle.  With insertion in index order that gives, for
any direction set, exactly the triangles of the plain quadratic Bowyer-Watson
(every triangle scanned per insertion) this module used before (tested on the
UBO sets, whose rings are full of co-circular quadruples).  Inputs where a
walk or cavity turns out degenerate (collinear cavity edges from
near-coincident points) are triangulated by that plain scan instead, when
they are small enough (:data:`SCAN_FALLBACK_MAX`).

Direction sets are limited to :data:`~pwt_mitsuba.limits.MAX_DIRECTIONS`, the
limit the readers enforce, checked before any work (:func:`delaunay` takes a larger
``limit`` for measurements).

Example
-------
>>> tris = delaunay([(0.0, 0.0), (1.0, 0.0), (0.0, 1.0), (1.0, 1.0)])
>>> len(tris)
2
>>> from pwt_mitsuba.directions import Directions
>>> len(delaunay(Directions.ubo81().paraboloid()))   # 2n - 2 - hull = 162 - 2 - 24
136
"""

from __future__ import annotations

import math

from .limits import MAX_DIRECTIONS

__all__ = ["delaunay", "convex_hull", "barycentric", "find_duplicate", "MAX_DIRECTIONS"]

# MAX_DIRECTIONS (from limits.py, re-exported): the most directions (views or lights) a
# direction set may have, as for the readers (UBO2014 has 151, UBO2003 81); triangulating
# even 30 000 directions and building their paraboloid map takes a few seconds on one core

#: degenerate inputs up to this size fall back to the quadratic scan
SCAN_FALLBACK_MAX = 3000


class _Degenerate(Exception):
    """The walk or a cavity met a degenerate configuration."""


def _circumcircle(a, b, c):
    ax, ay = a
    bx, by = b
    cx, cy = c
    d = 2.0 * (ax * (by - cy) + bx * (cy - ay) + cx * (ay - by))
    if abs(d) < 1e-300:
        return (0.0, 0.0, float("inf"))
    a2, b2, c2 = ax * ax + ay * ay, bx * bx + by * by, cx * cx + cy * cy
    ux = (a2 * (by - cy) + b2 * (cy - ay) + c2 * (ay - by)) / d
    uy = (a2 * (cx - bx) + b2 * (ax - cx) + c2 * (bx - ax)) / d
    return (ux, uy, (ax - ux) ** 2 + (ay - uy) ** 2)


def _orient(a, b, c):
    return (b[0] - a[0]) * (c[1] - a[1]) - (b[1] - a[1]) * (c[0] - a[0])


def check_count(n: int, what: str = "direction set", limit: int = MAX_DIRECTIONS) -> None:
    """Raise ``ValueError`` when ``n`` exceeds ``limit`` (:data:`MAX_DIRECTIONS`)."""
    if n > limit:
        raise ValueError(f"{what} has {n} directions; at most {limit} are supported")


def find_duplicate(points, digits: int = 9):
    """The first pair ``(i, j)``, ``i < j``, of points equal to ``digits`` decimals, or None.

    Sort-based (O(n log n)); "first" is the smallest ``j`` that repeats an
    earlier point, paired with that point's first occurrence.
    """
    keys = [(round(float(x), digits), round(float(y), digits)) for x, y in points]
    order = sorted(range(len(keys)), key=keys.__getitem__)     # stable: ties by index
    best = None
    for k in range(1, len(order)):
        i, j = order[k - 1], order[k]
        if keys[i] != keys[j]:
            continue
        # first member of the group and its second member
        g = k - 1
        while g > 0 and keys[order[g - 1]] == keys[i]:
            g -= 1
        if order[g + 1] == j and (best is None or j < best[1]):
            best = (order[g], j)
    return best


def _prepare(points, limit=MAX_DIRECTIONS):
    pts = [(float(x), float(y)) for x, y in points]
    n = len(pts)
    check_count(n, limit=limit)
    if n < 3:
        raise ValueError("a triangulation needs at least 3 directions")
    dup = find_duplicate(pts)
    if dup is not None:
        raise ValueError(f"directions {dup[0]} and {dup[1]} coincide")
    xs, ys = [p[0] for p in pts], [p[1] for p in pts]
    cx, cy = (min(xs) + max(xs)) / 2, (min(ys) + max(ys)) / 2
    span = max(max(xs) - min(xs), max(ys) - min(ys), 1e-9)
    big = 1e3 * span
    sup = [(cx - big, cy - big), (cx + big, cy - big), (cx, cy + big)]
    return pts, n, span, sup


def _finish(tris, n):
    out = []
    for t in tris:
        if max(t) >= n:
            continue
        # the newest vertex last (rotation keeps the counter-clockwise order)
        k = t.index(max(t))
        out.append((t[(k + 1) % 3], t[(k + 2) % 3], t[k]))
    if not out:
        raise ValueError("directions are collinear in the paraboloid disk")
    return sorted(out)


def _delaunay_scan(points) -> list:
    """The plain Bowyer-Watson (every triangle tested per insertion), O(n^2).

    The reference :func:`delaunay` reproduces; used for degenerate inputs.
    """
    pts, n, span, sup = _prepare(points)
    allp = pts + sup
    tris = {(n, n + 1, n + 2): _circumcircle(*sup)}
    eps = 1e-12 * span * span
    for i in range(n):
        p = allp[i]
        bad = [t for t, (ux, uy, r2) in tris.items()
               if (p[0] - ux) ** 2 + (p[1] - uy) ** 2 < r2 - eps]
        edges = {}
        for t in bad:
            for e in ((t[0], t[1]), (t[1], t[2]), (t[2], t[0])):
                k = (min(e), max(e))
                edges[k] = None if k in edges else e
        for t in bad:
            del tris[t]
        for k, e in edges.items():
            if e is None:
                continue
            a, b = e
            if abs(_orient(allp[a], allp[b], p)) <= 1e-15 * span * span:
                continue
            t = (a, b, i) if _orient(allp[a], allp[b], p) > 0 else (b, a, i)
            tris[t] = _circumcircle(allp[t[0]], allp[t[1]], allp[t[2]])
    return _finish(list(tris), n)


def _grid_start(grid, P, vtri, px, py, gx, gy) -> int:
    """A live-or-dead triangle incident to the inserted vertex nearest to (px, py) among
    the grid cells at most 3 rings from (gx, gy); -1 when none."""
    for r in range(4):
        best = None
        for ix in range(gx - r, gx + r + 1):
            for iy in range(gy - r, gy + r + 1):
                if max(abs(ix - gx), abs(iy - gy)) != r:
                    continue
                v = grid.get((ix, iy))
                if v is not None:
                    d = (P[v][0] - px) ** 2 + (P[v][1] - py) ** 2
                    if best is None or d < best[0]:
                        best = (d, v)
        if best is not None:
            return vtri[best[1]]
    return -1


def _walk(V, N, P, p, t, max_walk) -> int:
    """Visibility walk from triangle ``t`` to the triangle containing ``p``."""
    for _ in range(max_walk):
        a, b, c = V[t]
        if _orient(P[a], P[b], p) < 0:
            t = N[t][0]
        elif _orient(P[b], P[c], p) < 0:
            t = N[t][1]
        elif _orient(P[c], P[a], p) < 0:
            t = N[t][2]
        else:
            return t
        if t < 0:
            raise _Degenerate
    raise _Degenerate


def _delaunay_walk(pts, n, span, sup) -> list:
    P = pts + sup
    eps = 1e-12 * span * span
    tol = 1e-15 * span * span
    V = [[n, n + 1, n + 2]]                 # vertices, counter-clockwise
    N = [[-1, -1, -1]]                      # N[t][k]: neighbour across edge (V[k], V[k+1])
    CC = [_circumcircle(*sup)]
    alive = [True]
    vtri = [-1] * n                         # a live triangle incident to each inserted vertex
    # grid of cells: the last inserted direction per cell, as the walk's start
    x0 = min(p[0] for p in pts)
    y0 = min(p[1] for p in pts)
    g = max(1, int(math.sqrt(n / 2.0)))
    cell = g / (span * (1.0 + 1e-9))
    grid = {}
    last = 0
    max_walk = 8 * n + 16
    for i in range(n):
        p = P[i]
        px, py = p
        gx, gy = min(int((px - x0) * cell), g - 1), min(int((py - y0) * cell), g - 1)
        start = _grid_start(grid, P, vtri, px, py, gx, gy)
        t = _walk(V, N, P, p, start if start >= 0 and alive[start] else last, max_walk)
        ux, uy, r2 = CC[t]
        if not (px - ux) ** 2 + (py - uy) ** 2 < r2 - eps:
            raise _Degenerate
        # the cavity: triangles whose circumcircle contains p, grown from t
        cav = {t}
        stack = [t]
        boundary = []                        # (a, b, outer triangle)
        while stack:
            s = stack.pop()
            vs, ns = V[s], N[s]
            for k in range(3):
                o = ns[k]
                if o in cav:
                    continue
                if o >= 0:
                    ux, uy, r2 = CC[o]
                    if (px - ux) ** 2 + (py - uy) ** 2 < r2 - eps:
                        cav.add(o)
                        stack.append(o)
                        continue
                boundary.append((vs[k], vs[(k + 1) % 3], o, s))
        # boundary edges whose outer triangle joined the cavity later are inner edges
        boundary = [e for e in boundary if e[2] not in cav]
        starts, ends = {}, {}
        new = []
        for a, b, o, s in boundary:
            if _orient(P[a], P[b], p) <= tol or a in starts or b in ends:
                raise _Degenerate
            nt = len(V)
            V.append([a, b, i])
            N.append([o, -1, -1])
            CC.append(_circumcircle(P[a], P[b], p))
            alive.append(True)
            if o >= 0:
                no = N[o]
                no[no.index(s)] = nt
            starts[a], ends[b] = nt, nt
            new.append(nt)
        for nt in new:
            a, b, _ = V[nt]
            if b not in starts or a not in ends:
                raise _Degenerate
            N[nt][1] = starts[b]
            N[nt][2] = ends[a]
            if a < n:
                vtri[a] = nt
            if b < n:
                vtri[b] = nt
        for s in cav:
            alive[s] = False
        vtri[i] = new[0]
        last = new[0]
        grid[(gx, gy)] = i
    return _finish([tuple(V[t]) for t in range(len(V)) if alive[t]], n)


def delaunay(points, *, limit: int = MAX_DIRECTIONS) -> list:
    """Triangulate 2-D points; returns a sorted list of counter-clockwise index triples
    (each with its largest index last).

    Raises ``ValueError`` for fewer than three points, more than ``limit``
    (:data:`MAX_DIRECTIONS`, the readers' limit; a benchmark may pass more),
    duplicates, or points that are all collinear.
    """
    pts, n, span, sup = _prepare(points, limit)
    try:
        return _delaunay_walk(pts, n, span, sup)
    except _Degenerate:
        if n > SCAN_FALLBACK_MAX:
            raise ValueError(f"the {n} directions are too degenerate to triangulate "
                             "(nearly coincident or collinear directions)") from None
        return _delaunay_scan(pts)


def convex_hull(points) -> list:
    """Indices of the convex hull, counter-clockwise (monotone chain)."""
    pts = [(float(x), float(y)) for x, y in points]
    idx = sorted(range(len(pts)), key=lambda i: pts[i])

    def chain(order):
        h = []
        for i in order:
            while len(h) >= 2 and _orient(pts[h[-2]], pts[h[-1]], pts[i]) <= 1e-15:
                h.pop()
            h.append(i)
        return h

    lower, upper = chain(idx), chain(idx[::-1])
    return lower[:-1] + upper[:-1]


def barycentric(p, a, b, c):
    """Barycentric coordinates of 2-D point p in triangle (a, b, c)."""
    d = _orient(a, b, c)
    if d == 0:
        return (math.nan, math.nan, math.nan)
    w0 = _orient(p, b, c) / d
    w1 = _orient(a, p, c) / d
    return (w0, w1, 1.0 - w0 - w1)
