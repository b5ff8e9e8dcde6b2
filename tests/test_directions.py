"""Direction sets (pwt_mitsuba/directions.py) and the BTF model's checks of them (pwt_mitsuba/btf.py)."""

from __future__ import annotations

import json
import math

import pytest

from pwt_mitsuba import compute as C
from pwt_mitsuba.btf import FunctionBTF
from pwt_mitsuba.directions import Directions, from_paraboloid, paraboloid
from pwt_mitsuba.errors import BTFError



# -- directions -------------------------------------------------------------------------------
def test_ubo_direction_sets():
    d81, d151 = Directions.ubo81(), Directions.ubo151()
    assert len(d81) == 81 and len(d151) == 151
    assert d81.theta[:8] == (0, 15, 15, 15, 15, 15, 15, 30)
    assert d81.phi[1:7] == (0, 60, 120, 180, 240, 300)
    assert d81.theta[-1] == 75 and d81.phi[-1] == 345
    # UBO2014 ring offsets: theta 11 ring starts at 15 deg, theta 52.5 at 7.5 deg
    assert d151.theta[1] == 11.0 and d151.phi[1] == 15.0
    i = d151.theta.index(52.5)
    assert d151.phi[i] == 7.5 and d151.phi[i + 1] == 27.5


def test_vectors_and_paraboloid_roundtrip():
    d = Directions.ubo81()
    for (x, y, z), (t, p) in zip(d.xyz(), zip(d.theta, d.phi)):
        assert math.isclose(x * x + y * y + z * z, 1.0, rel_tol=1e-12)
        u, v = paraboloid(x, y, z)
        assert math.isclose(math.hypot(u, v), math.tan(math.radians(t) / 2), abs_tol=1e-12)
        x2, y2, z2 = from_paraboloid(u, v)
        assert max(abs(x - x2), abs(y - y2), abs(z - z2)) < 1e-12
    vec = d.vectors
    assert vec.shape == (81, 3)
    assert abs(float(vec.array[3 * 5 + 2]) - math.cos(math.radians(15))) < 1e-6


def test_direction_lookup_and_validation(tmp_path):
    d = Directions.ubo81()
    assert d.index_of(45, 40) == d.theta.index(45) + 2
    assert d.index_of(0, 123) == 0            # phi meaningless at the pole
    assert d.index_of(50, 0) == -1
    with pytest.raises(BTFError, match="theta"):
        Directions((0.0, 95.0), (0.0, 0.0))
    with pytest.raises(BTFError, match="thetas"):
        Directions((0.0, 10.0), (0.0,))
    with pytest.raises(BTFError, match="not finite"):
        Directions((float("nan"),), (0.0,))
    p = tmp_path / "dirs.json"
    p.write_text(json.dumps({"theta": [0, 30], "phi": [0, 90]}))
    assert Directions.named(str(p)).theta == (0.0, 30.0)
    p.write_text("{not json")
    with pytest.raises(BTFError, match="dirs.json"):
        Directions.named(str(p))


# -- model --------------------------------------------------------------------------------------
def test_model_validates_views():
    d = Directions.from_rings(((0.0, 1, 0.0), (45.0, 2, 0.0)))
    bad_shape = FunctionBTF(lambda i: C.zeros((3, 2, 2, 1)), d, d, 2, 2)
    with pytest.raises(BTFError, match="shape"):
        bad_shape.view(0)
    nan = FunctionBTF(lambda i: C.full((3, 2, 2, 3), float("nan")), d, d, 2, 2)
    with pytest.raises(BTFError, match="NaN"):
        nan.view(1)
    with pytest.raises(IndexError):
        nan.view(3)
