"""encoder.pwt.ratemodel: band statistics measured at grid steps, interpolated between."""

import math

import numpy as np
import pytest

from pwt_mitsuba import compute as C
from conftest import analysed
from encoder.pwt.ratemodel import STEP_GRID


def test_rate_model_is_measured_at_grid_steps_and_interpolated_between():
    enc = analysed()
    model = enc.rate_model

    def stats(delta):
        s = model.stats(delta)
        return C.to_numpy(s.quantisation_error), C.to_numpy(s.bits)

    g = math.floor(math.log(enc.analysis.max_scaled_coefficient / 40.0) / STEP_GRID)
    q0, b0 = stats(math.exp(g * STEP_GRID))
    q1, b1 = stats(math.exp((g + 1) * STEP_GRID))
    passes = enc.n_stat_passes
    qm, bm = stats(math.exp((g + 0.5) * STEP_GRID))
    assert enc.n_stat_passes == passes == 2            # the midpoint costs no pass
    assert b0.sum() > b1.sum() > 0                      # coarser step, fewer bits
    assert np.allclose(bm, 0.5 * (b0 + b1), rtol=1e-5, atol=1e-4)
    pos = (q0 > 0) & (q1 > 0)
    assert np.allclose(qm[pos], np.sqrt(q0[pos] * q1[pos]), rtol=1e-4)
    # a step at which every integer is 0: the error is the band energy, no bits, no pass
    qz, bz = stats(math.exp(math.ceil(math.log(4 * enc.analysis.max_scaled_coefficient)
                                      / STEP_GRID) * STEP_GRID))
    assert enc.n_stat_passes == passes and not bz.any()
    # (rounding to nearest never leaves more error than the coefficient itself)
    assert (qz >= q0 * (1 - 1e-5)).all() and qz.sum() > q0.sum()
    enc.close()


def test_the_range_coders_dead_zone_is_the_rate_models_and_the_bitstreams():
    """``--coder range`` quantises with a dead zone (RANGE_DEAD_ZONE): the rate model
    measures exactly the error of the integers the bitstream writes, more error and fewer
    non-zero integers than rounding to nearest at the same step."""
    from encoder.pwt.bitstream import quantise
    from encoder.pwt.ratemodel import RANGE_DEAD_ZONE
    import drjit as dr
    out = {}
    for coder in ("lzma", "range"):
        enc = analysed(coder=coder)
        assert enc.dead_zone == (RANGE_DEAD_ZONE if coder == "range" else 0.0)
        g = math.floor(math.log(enc.analysis.max_scaled_coefficient / 40.0) / STEP_GRID)
        delta = math.exp(g * STEP_GRID)
        model_err = float(C.to_numpy(enc.rate_model.stats(delta).quantisation_error).sum())
        cw = enc.store.get(0)
        q, step, _ = quantise(enc, cw, delta)
        # the stored candidates only (the rate model leaves the completion bands out)
        lay = enc.layout
        texels = lay.subband_texels
        per_band = lay.n_subbands * texels * 3
        lo, hi = lay.n_base * per_band, lay.n_span * per_band
        e = C.to_numpy(dr.square(cw - q * step))
        nz = C.to_numpy(dr.select(q != 0, 1.0, 0.0))
        v = np.arange(len(e)) % lay.view_elements
        keep = (v < lo) | (v >= hi)
        out[coder] = (e[keep].sum(), nz[keep].sum())
        assert len(enc.chunks) == 1
        assert model_err == pytest.approx(e[keep].sum(), rel=1e-3)
        enc.close()
    assert out["range"][0] > out["lzma"][0] and out["range"][1] < out["lzma"][1]
