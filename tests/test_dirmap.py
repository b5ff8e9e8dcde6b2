"""The paraboloid direction map (pwt_mitsuba/dirmap.py): the best triangle per map texel
and its barycentric weights, exact except in texels that straddle an edge."""

from __future__ import annotations

import math
import random

import pytest

from conftest import random_disk
from pwt_mitsuba.delaunay import barycentric
from pwt_mitsuba.directions import Directions
from pwt_mitsuba.dirmap import DirectionMap


def test_map_is_the_best_triangle_per_texel():
    """The map equals the definition evaluated over every triangle (inside the hull)."""
    d = Directions(tuple(math.degrees(2 * math.atan(math.hypot(*p))) for p in random_disk(60, 3)),
                   tuple(math.degrees(math.atan2(p[1], p[0])) % 360 for p in random_disk(60, 3)))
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
