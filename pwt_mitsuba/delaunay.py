"""Delaunay triangulation of direction sets in the paraboloid disk.

BTF renderers interpolate between measured directions with barycentric weights
on a Delaunay triangulation of the directions' paraboloid coordinates
(btflib does the same).  Direction sets have at most a few hundred points, so a
plain Bowyer-Watson insertion in double precision is fast enough and keeps
the code small.  Measured rings are co-circular, so ties in the in-circle test
are broken consistently (a point exactly on a circumcircle does not break the
triangle).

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

__all__ = ["delaunay", "convex_hull", "barycentric"]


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


def delaunay(points) -> list:
    """Triangulate 2-D points; returns a list of counter-clockwise index triples.

    Raises ``ValueError`` for fewer than three points, duplicates, or points
    that are all collinear.
    """
    pts = [(float(x), float(y)) for x, y in points]
    n = len(pts)
    if n < 3:
        raise ValueError("a triangulation needs at least 3 directions")
    seen = {}
    for i, p in enumerate(pts):
        key = (round(p[0], 9), round(p[1], 9))
        if key in seen:
            raise ValueError(f"directions {seen[key]} and {i} coincide")
        seen[key] = i
    xs, ys = [p[0] for p in pts], [p[1] for p in pts]
    cx, cy = (min(xs) + max(xs)) / 2, (min(ys) + max(ys)) / 2
    span = max(max(xs) - min(xs), max(ys) - min(ys), 1e-9)
    big = 1e3 * span
    sup = [(cx - big, cy - big), (cx + big, cy - big), (cx, cy + big)]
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
    out = [t for t in tris if max(t) < n]
    if not out:
        raise ValueError("directions are collinear in the paraboloid disk")
    return sorted(out)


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
