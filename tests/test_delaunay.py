"""Delaunay triangulation and paraboloid map of direction sets: exact, O(n log n), limited."""

from __future__ import annotations

import math
import random
import time

import pytest

from conftest import random_disk
from pwt_mitsuba.delaunay import (MAX_DIRECTIONS, _delaunay_scan, _delaunay_walk, _prepare,
                                  barycentric, delaunay, find_duplicate)
from pwt_mitsuba.directions import Directions
from pwt_mitsuba.dirmap import DirectionMap
from pwt_mitsuba.errors import BTFError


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
        pts = random_disk(rng.randint(3, 250), k)
        assert delaunay(pts) == _delaunay_scan(pts)
        grid = list(dict.fromkeys((rng.randint(0, 7) / 7, rng.randint(0, 7) / 7)
                                  for _ in range(rng.randint(4, 60))))
        if len(grid) >= 3 and len({x for x, _ in grid}) > 1 and len({y for _, y in grid}) > 1:
            assert delaunay(grid) == _delaunay_scan(grid)


def test_empty_circumcircles():
    pts = random_disk(300, 9)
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
    """4000 directions cost far less than 16 x 1000 (the quadratic version's growth; it
    took 11 s; n log n is ~5 x): a ratio measured in one run, from 5 interleaved rounds,
    the better of each size's minimum and the best round's own ratio, so a loaded machine
    (the other test worker) does not fail it (minimum of 3 measured 9-12 x twice while
    the other worker was busy)."""
    small, pts = random_disk(1000, 2), random_disk(4000, 1)
    smalls, larges = [], []
    for _ in range(5):
        t = time.perf_counter()
        delaunay(small)
        smalls.append(time.perf_counter() - t)
        t = time.perf_counter()
        tris = delaunay(pts)
        larges.append(time.perf_counter() - t)
    ratio = min(min(larges) / min(smalls), min(b / a for a, b in zip(smalls, larges)))
    assert ratio < 10.0 or min(larges) < 0.05, (ratio, smalls, larges)
    assert len(tris) > 7800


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
