"""Delaunay triangulation and paraboloid map of direction sets: exact, O(n log n), limited."""

from __future__ import annotations

import math
import random
import time

import pytest

from pwt_mitsuba.delaunay import (MAX_DIRECTIONS, _delaunay_scan, _delaunay_walk, _prepare,
                                  barycentric, delaunay, find_duplicate)
from pwt_mitsuba.directions import Directions
from pwt_mitsuba.dirmap import DirectionMap
from pwt_mitsuba.errors import BTFError


def _random_disk(n, seed):
    rng = random.Random(seed)
    out = []
    for _ in range(n):
        r, a = 0.8 * math.sqrt(rng.random()), rng.random() * 2 * math.pi
        out.append((r * math.cos(a), r * math.sin(a)))
    return out


@pytest.mark.parametrize("name", ["ubo81", "ubo151"])
def test_ubo_sets_match_the_plain_scan(name):
    """The walk (no fallback) gives exactly the triangles of the quadratic Bowyer-Watson,
    co-circular ties included."""
    pts = Directions.named(name).paraboloid()
    assert _delaunay_walk(*_prepare(pts)) == _delaunay_scan(pts) == delaunay(pts)
    # and every held-out subset the encoder's --holdout uses
    for step in (2, 4, 5, 10):
        sub = [p for i, p in enumerate(pts) if i % step != 1]
        assert delaunay(sub) == _delaunay_scan(sub)


def test_random_and_cocircular_sets_match_the_plain_scan():
    rng = random.Random(4)
    for k in range(12):
        pts = _random_disk(rng.randint(3, 250), k)
        assert delaunay(pts) == _delaunay_scan(pts)
        grid = list(dict.fromkeys((rng.randint(0, 7) / 7, rng.randint(0, 7) / 7)
                                  for _ in range(rng.randint(4, 60))))
        if len(grid) >= 3 and len({x for x, _ in grid}) > 1 and len({y for _, y in grid}) > 1:
            assert delaunay(grid) == _delaunay_scan(grid)


def test_empty_circumcircles():
    pts = _random_disk(300, 9)
    tris = delaunay(pts)
    assert len(tris) > 500
    for a, b, c in tris[::7]:
        (ax, ay), (bx, by), (cx, cy) = pts[a], pts[b], pts[c]
        d = 2 * (ax * (by - cy) + bx * (cy - ay) + cx * (ay - by))
        assert d > 0                                     # counter-clockwise
        a2, b2, c2 = ax * ax + ay * ay, bx * bx + by * by, cx * cx + cy * cy
        ux = (a2 * (by - cy) + b2 * (cy - ay) + c2 * (ay - by)) / d
        uy = (a2 * (cx - bx) + b2 * (ax - cx) + c2 * (bx - ax)) / d
        r2 = (ax - ux) ** 2 + (ay - uy) ** 2
        assert all((x - ux) ** 2 + (y - uy) ** 2 >= r2 * (1 - 1e-9) for x, y in pts)


def test_large_sets_are_fast():
    """4000 directions: well under a second here (the quadratic version took 11 s)."""
    pts = _random_disk(4000, 1)
    t = time.perf_counter()
    tris = delaunay(pts)
    assert time.perf_counter() - t < 5.0
    assert len(tris) > 7800


def test_map_is_the_best_triangle_per_texel():
    """The map equals the definition evaluated over every triangle (inside the hull)."""
    d = Directions(tuple(math.degrees(2 * math.atan(math.hypot(*p))) for p in _random_disk(60, 3)),
                   tuple(math.degrees(math.atan2(p[1], p[0])) % 360 for p in _random_disk(60, 3)))
    m = DirectionMap(d, res=48)
    P = m.points
    for i in range(0, 48 * 48, 5):
        u, v = (i % 48 + 0.5) / 24 - 1.0, (i // 48 + 0.5) / 24 - 1.0
        scores = [min(barycentric((u, v), P[a], P[b], P[c])) for a, b, c in m.triangles]
        best = max(scores)
        assert scores[m.tri_of_texel[i]] >= best - 1e-5


@pytest.mark.parametrize("name,share,worst", [("ubo81", 0.025, 0.03), ("ubo151", 0.035, 0.05)])
def test_map_weights_are_exact_but_near_edges(name, share, worst):
    """DirectionMap.weights (and so the plugins' per-lane copy) against the exact
    barycentric weights over every triangle: only lookups in map texels that straddle an
    edge differ (measured: 1.9 % and 2.6 % of the points by more than 1e-4, by at most
    0.016 and 0.025, for UBO 81 and 151)."""
    m = DirectionMap(Directions.named(name))
    P, T = m.points, m.triangles
    rng = random.Random(11)
    pts = []
    while len(pts) < 3000:
        u, v = rng.uniform(-1, 1), rng.uniform(-1, 1)
        u, v, outside = m.clamp(u, v)
        if not outside:
            pts.append((u, v))
    bad, err_max = 0, 0.0
    for (u, v), (idx, w) in zip(pts, m.weights(pts)):
        scores = [barycentric((u, v), P[a], P[b], P[c]) for a, b, c in T]
        best = max(range(len(T)), key=lambda t: min(scores[t]))
        exact = dict(zip(T[best], scores[best]))
        got = {}
        for i, wi in zip(idx, w):
            got[i] = got.get(i, 0.0) + wi
        err = max(abs(got.get(i, 0.0) - exact.get(i, 0.0)) for i in set(got) | set(exact))
        bad += err > 1e-4
        err_max = max(err_max, err)
    assert bad / len(pts) < share and err_max < worst, (bad / len(pts), err_max)
    assert bad > 0                       # the bound is the map's, not an accident


def test_duplicates_are_sort_based_and_named():
    assert find_duplicate([(0, 0), (1, 0), (0, 1)]) is None
    assert find_duplicate([(0, 0), (1, 0), (0, 0), (1, 0)]) == (0, 2)
    d = Directions((0.0, 30.0, 30.0, 45.0), (0.0, 90.0, 90.0, 10.0))
    with pytest.raises(BTFError, match=r"^lights\.btf: directions 1 and 2 coincide"):
        DirectionMap(d, path="lights.btf")


def test_direction_count_limit_is_checked_first():
    n = MAX_DIRECTIONS + 1
    d = Directions(tuple(45.0 for _ in range(n)), tuple(360.0 * k / n for k in range(n)))
    t = time.perf_counter()
    with pytest.raises(BTFError, match=rf"^big\.btf: .*{n} directions; at most {MAX_DIRECTIONS}"):
        DirectionMap(d, path="big.btf")
    assert time.perf_counter() - t < 1.0
    with pytest.raises(ValueError, match="at most"):
        delaunay([(k, k * k) for k in range(n)])
