"""Shared fixtures: small analytic BTFs for format and tool tests."""

from __future__ import annotations

import math

import drjit as dr
import pytest

from pwt_mitsuba import compute as C
from pwt_mitsuba.btf import FunctionBTF
from pwt_mitsuba.directions import Directions

SMALL_RINGS = ((0.0, 1, 0.0), (30.0, 4, 0.0), (60.0, 4, 45.0))


def analytic_view(i, views: Directions, lights: Directions, width: int, height: int):
    """A deterministic, spatially and directionally varying view tensor.

    value(l, y, x, c) = (0.2 + 0.15 c + 0.3 * pattern(x, y) * (1 + 0.2 i)) * cos(theta_l) + 0.05
    """
    nl = len(lights)
    n = nl * height * width * 3
    idx = dr.arange(C.UInt32, n)
    c = idx % 3
    x = (idx // 3) % width
    y = (idx // (3 * width)) % height
    l_ = idx // (3 * width * height)
    cos_l = dr.gather(C.Float, C.Float([math.cos(math.radians(t)) for t in lights.theta]), l_)
    fx = C.Float(x) / width
    fy = C.Float(y) / height
    pattern = 0.5 + 0.5 * dr.sin(6.2831853 * fx) * dr.cos(6.2831853 * 2 * fy)
    v = (0.2 + 0.15 * C.Float(c) + 0.3 * pattern * (1.0 + 0.2 * i)) * cos_l + 0.05
    return C.TensorXf(v, shape=(nl, height, width, 3))


def make_btf(width=6, height=4, rings=SMALL_RINGS, name="analytic"):
    d = Directions.from_rings(rings)
    return FunctionBTF(lambda i: analytic_view(i, d, d, width, height), d, d, width, height,
                       name=name)


@pytest.fixture
def small_btf():
    return make_btf()
