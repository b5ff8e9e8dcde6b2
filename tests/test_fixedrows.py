"""The principal store's table: 16-bit rows with a power-of-two scale per row."""

from __future__ import annotations

import random

import drjit as dr
import mitsuba as mi
import pytest

from pwt_mitsuba import compute as C


def _rows(rows, n, seed=3):
    rng = random.Random(seed)
    vals = []
    for r in range(rows):
        big = 10 ** rng.uniform(-6, 3)                 # rows of very different magnitudes
        vals += [rng.gauss(0.0, 1.0) * big for _ in range(n)]
    vals[2 * n:3 * n] = [0.0] * n                      # an all-zero row
    vals[4 * n] = 1e-30                                # a tiny row (flushes, no NaN)
    return vals


def _host(xs):
    return [float(x[0]) if dr.is_jit_v(mi.Float) else float(x) for x in xs]


@pytest.mark.parametrize("n", [15, 27, 39])
def test_values_within_half_a_step(variant, n):
    from pwt_mitsuba.plugins.fixedrows import FIXED_MAX, FixedRows
    from pwt_mitsuba.plugins.texelstore import HalfRows
    rows = 12
    vals = _rows(rows, n)
    t = FixedRows(C.Float(vals), rows, n)
    h = HalfRows(C.Float(vals), rows, n)
    assert t.nbytes() == h.nbytes()                   # the same bytes as half floats
    worse = 0
    for r in range(rows):
        row = vals[r * n:(r + 1) * n]
        got = _host(t.blend([(r, 1.0)]))
        half = _host(h.blend([(r, 1.0)]))
        big = max(abs(x) for x in row)
        # a step is at most 2 x big / FIXED_MAX: every value within half a step
        for x, y in zip(row, got):
            assert abs(x - y) <= big / FIXED_MAX * (1 + 1e-5)
        if max(abs(x - y) for x, y in zip(row, got)) > max(abs(x - y) for x, y in zip(row, half)):
            worse += 1
    assert worse <= 1                   # the tiny row aside, more precise than halves


def test_blend_is_the_weighted_sum(variant):
    from pwt_mitsuba.plugins.fixedrows import FixedRows
    n, rows = 27, 5
    vals = _rows(rows, n, seed=9)
    t = FixedRows(C.Float(vals), rows, n)
    one = [_host(t.blend([(r, 1.0)])) for r in range(rows)]
    got = _host(t.blend([(0, 0.25), (3, 0.5), (4, 0.25)]))
    want = [0.25 * a + 0.5 * b + 0.25 * c for a, b, c in zip(one[0], one[3], one[4])]
    assert max(abs(x - y) for x, y in zip(got, want)) <= 1e-6 * max(abs(x) for x in want)


@pytest.mark.skipif("llvm_ad_rgb" not in mi.variants(), reason="needs the llvm variant")
def test_scalar_and_llvm_agree():
    """Both variants read the same values (scalar variants keep them dequantised)."""
    import pwt_mitsuba
    n, rows = 27, 6
    vals = _rows(rows, n, seed=5)
    out = {}
    for v in ("scalar_rgb", "llvm_ad_rgb"):
        mi.set_variant(v)
        pwt_mitsuba.register()
        from pwt_mitsuba.plugins.fixedrows import FixedRows
        t = FixedRows(C.Float(vals), rows, n)
        out[v] = [x for r in range(rows) for x in _host(t.blend([(r, 1.0)]))]
    assert out["scalar_rgb"] == out["llvm_ad_rgb"]


def test_bad_tables_are_refused(variant):
    from pwt_mitsuba.plugins.fixedrows import FixedRows
    with pytest.raises(ValueError, match="odd count"):
        FixedRows(C.Float([1.0] * 8), 2, 4)
    with pytest.raises(ValueError, match="not all finite"):
        FixedRows(C.Float([1.0, float("nan"), 0.0]), 1, 3)
    with pytest.raises(ValueError, match="3 x 3 expected"):
        FixedRows(C.Float([1.0] * 8), 3, 3)
