"""The rate model: per-band quantisation error and estimated bits at a quantiser step.

For a global step ``delta`` (per subband ``delta * step_multiplier``), every
band that can be stored (the base's and the tabulated bases' functions; the
completion functions are never stored) gets its quantisation error and an estimate of
its bits: the empirical entropy of its quantised magnitudes (magnitudes
beyond 63 escaped at ~2 log2|q| + 2 bits) plus a sign bit per non-zero
integer.  The statistics are measured at the grid steps
``exp(g * STEP_GRID)`` (memoised: the rate control revisits them) and
interpolated in between (:meth:`RateModel.stats`), so a search costs a few
passes over the coefficients, not one per trial.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import drjit as dr

from pwt_mitsuba import compute as C

__all__ = ["STEP_GRID", "MAGNITUDE_BINS", "BandStats", "RateModel", "round_to_steps"]

#: rate control measures the per-band statistics at steps exp(g * STEP_GRID), g integer
STEP_GRID = math.log(2.0) / 2.0
#: magnitudes 1..63 binned, larger escaped
MAGNITUDE_BINS = 64
_MEMO_SIZE = 24
#: ``--coder range``'s dead zone (:func:`round_to_steps`): measured on the built-in
#: materials at 32^2 with the range coder, 0.05 / 0.1 / 0.15 / 0.2 gave -2.5 / -3.3 /
#: -3.3 / -1.8 % bytes at equal RMSE (LZMA's byte planes gain 0.3-1.5 % from 0.1)
RANGE_DEAD_ZONE = 0.1


def round_to_steps(x, step, dead_zone: float = 0.0):
    """The integers ``x / step`` quantises to: nearest (``dead_zone`` 0), or with a dead
    zone, ``sign(x) floor(|x / step| + 1/2 - dead_zone)``: each interval's edge moves
    ``dead_zone`` steps away from zero, so more values become 0 and each magnitude a
    little rarer (fewer bits), for a little more error; the decoder still reconstructs
    ``q step``.

    >>> [int(v) for v in round_to_steps(C.Float([0.55, -0.55, 1.5, 1.65, -1.65]), 1.0, 0.1)]
    [0, 0, 1, 2, -2]
    """
    if not dead_zone:
        return dr.round(x / step)
    return dr.sign(x) * dr.floor(dr.abs(x / step) + (0.5 - dead_zone))


@dataclass(frozen=True)
class BandStats:
    """Per band of every view the model sees (``[view][band]``, backend arrays)."""

    quantisation_error: object     # squared error of the quantised band
    bits: object                   # estimated bits of the band's integers (0: never stored)


class RateModel:
    """Band statistics of a coefficient store at any step (see the module docstring)."""

    def __init__(self, layout, store, chunks, step_multipliers, band_energy,
                 max_scaled_coefficient, dead_zone: float = 0.0):
        self.layout = layout
        self.dead_zone = float(dead_zone)     # round_to_steps's (the coder's)
        self.store = store
        self.chunks = chunks
        self.step_multipliers = step_multipliers    # C.Float per subband
        self.band_energy = band_energy
        self.max_scaled_coefficient = max_scaled_coefficient
        self.memo = {}
        self.n_stat_passes = 0          # passes over all coefficients

    def chunk_stats(self, chunk, delta) -> BandStats:
        """:class:`BandStats` of the views of store chunk ``chunk`` at step ``delta``."""
        return self.array_stats(self.store.get(chunk), delta)

    def array_stats(self, cw, delta) -> BandStats:
        """:class:`BandStats` of the views whose coefficients ``cw`` holds (consecutive
        views) at step ``delta``.  A view's statistics depend on its own coefficients
        only, whatever views it is measured with (block sums whose bits depend on the data
        only, integer counts)."""
        lay = self.layout
        texels, n_elem = lay.subband_texels, lay.view_elements
        views = dr.width(cw) // n_elem
        n_bands = views * lay.n_bands
        # candidate elements: per view, [0, n_base*3*ns*hw) and [n_span*3*ns*hw, n_elem)
        lo_n = lay.n_base * 3 * lay.n_subbands * texels
        gap = lay.n_completion * 3 * lay.n_subbands * texels
        per_v = n_elem - gap
        e = dr.arange(C.UInt32, views * per_v)
        ve = e // per_v
        off = e - ve * per_v
        src = ve * n_elem + off + dr.select(off >= lo_n, gap, 0)
        x = dr.gather(C.Float, cw, src)
        sel = e // texels                              # candidate band, compact numbering
        step = dr.gather(C.Float, self.step_multipliers,
                         (src // texels) % lay.n_subbands) * dr.opaque(C.Float, delta)
        q = round_to_steps(x, step, self.dead_zone)
        err = x - q * step
        a = dr.abs(q)
        nz = a > 0.0
        esc = a > float(MAGNITUDE_BINS - 1)
        n_sel = dr.width(e) // texels
        # per-band sums (a band is hw consecutive lanes) by block sums whose bits depend on
        # the data only (C.block_sum; float atomics would add in the threads' order, which
        # varies from run to run once a band spans two threads' work); the magnitude
        # histogram of the non-zero integers by atomics, exact (integer counts < 2^24)
        # (the three sums in one reduction over [3, n_sel, hw], blocks never straddling parts)
        sums = C.block_sum(dr.concat([err * err, dr.select(nz, 1.0, 0.0),
                                      dr.select(esc, 2.0 * dr.log2(dr.maximum(a, 1.0)) + 2.0,
                                                0.0)]), texels)
        part = dr.arange(C.UInt32, n_sel)
        qerr_s, nnz, escb = (dr.gather(C.Float, sums, part + k * n_sel) for k in range(3))
        hist = dr.zeros(C.Float, n_sel * MAGNITUDE_BINS)
        dr.scatter_add(hist, 1.0, sel * MAGNITUDE_BINS + dr.select(esc, 0, C.UInt32(a)),
                       active=nz, mode=dr.ReduceMode.Direct)
        dr.eval(qerr_s, nnz, escb, hist)
        inv = 1.0 / texels
        ent = dr.select(hist > 0, -hist * dr.log2(hist * inv), 0.0)
        n0 = texels - nnz
        # bits: entropy of the magnitudes (bin 0 = escape), a sign bit per non-zero
        # integer, escaped magnitudes' own bits
        bits_s = (dr.block_sum(ent, MAGNITUDE_BINS)
                  + dr.select(n0 > 0, -n0 * dr.log2(n0 * inv), 0.0) + nnz + escb)
        # back to the full band numbering (completion bands: 0)
        j = dr.arange(C.UInt32, n_sel)
        dst = dr.gather(C.UInt32, src, j * texels) // texels
        qerr = dr.zeros(C.Float, n_bands)
        bits = dr.zeros(C.Float, n_bands)
        dr.scatter(qerr, qerr_s, dst)
        dr.scatter(bits, bits_s, dst)
        dr.eval(qerr, bits)
        return BandStats(qerr, bits)

    def grid_stats(self, g) -> BandStats:
        """:meth:`chunk_stats` of every view at the grid step ``exp(g * STEP_GRID)``."""
        hit = self.memo.get(g)
        if hit is not None:
            return hit
        delta = math.exp(g * STEP_GRID)
        if delta * 0.5 > self.max_scaled_coefficient:      # every coefficient quantises to 0
            out = self.zero_stats()
        else:
            out = self.measure(delta)
            self.n_stat_passes += 1
        if len(self.memo) >= _MEMO_SIZE:
            self.memo.pop(next(iter(self.memo)))
        self.memo[g] = out
        return out

    def measure(self, delta) -> BandStats:
        """:meth:`chunk_stats` of every chunk at step ``delta``, concatenated (one pass)."""
        parts = [self.chunk_stats(ci, delta) for ci in range(len(self.chunks))]
        if len(parts) == 1:
            return parts[0]
        return BandStats(dr.concat([p.quantisation_error for p in parts]),
                         dr.concat([p.bits for p in parts]))

    def zero_stats(self) -> BandStats:
        """Stats of a step at which every coefficient quantises to 0: error = energy."""
        lay = self.layout
        n = dr.width(self.band_energy)
        band = dr.arange(C.UInt32, n) % lay.n_bands
        k = band // (3 * lay.n_subbands)
        storable = (k < lay.n_base) | (k >= lay.n_span)
        return BandStats(dr.select(storable, self.band_energy, 0.0), dr.zeros(C.Float, n))

    def stats(self, delta) -> BandStats:
        """Per band of every view at step ``delta``, interpolated between grid steps.

        Bits linearly and the error geometrically in ``log delta`` (rate and
        log distortion are nearly linear in it).
        """
        x = math.log(delta) / STEP_GRID
        if abs(x - round(x)) < 1e-9:             # a grid step (up to rounding)
            x = float(round(x))
        g0 = math.floor(x)
        t = x - g0
        s0 = self.grid_stats(g0)
        if t < 1e-9:
            return s0
        s1 = self.grid_stats(g0 + 1)
        q0, b0, q1, b1 = s0.quantisation_error, s0.bits, s1.quantisation_error, s1.bits
        tt = dr.opaque(C.Float, t)
        bits = b0 + (b1 - b0) * tt
        pos = (q0 > 0) & (q1 > 0)
        geo = dr.exp2(dr.log2(dr.select(pos, q0, 1.0)) * (1.0 - tt)
                      + dr.log2(dr.select(pos, q1, 1.0)) * tt)
        qerr = dr.select(pos, geo, q0 + (q1 - q0) * tt)
        return BandStats(qerr, bits)
