"""Rate control: the quantiser step that meets a size budget or a quality target.

* :func:`solve_step` -- the root finder: Illinois regula falsi on
  ``(log delta, log f)`` for a monotone ``f``.
* :func:`meet_size` -- size budgets (``size``, ``ratio``): a rough round on
  the rate model of a sample of the views (every ``n_views // 16``-th),
  calibrated with those views' real LZMA bytes (``kappa``), then rounds that
  encode every view and correct ``kappa`` with the real file's bytes until
  the file fits and uses at least 97.5 % of the budget.
* :func:`meet_quality` -- quality targets (``psnr``, ``rmse``, ``energy``):
  rounds check the exact distortion without entropy coding; the blocks are
  coded once at the end.

Both return a :class:`RateResult`; with ``max_planes`` they first find the
plane caps (:func:`encoder.pwt.allocation.limit_planes`) and pass them to
every later query.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

from pwt_mitsuba.errors import BTFError

from .allocation import PlaneCaps
from .bases import join_or
from .bitstream import blocks_bytes
from .options import Target
from .ratemodel import STEP_GRID

__all__ = ["RateResult", "solve_step", "search_range", "meet_size", "meet_quality", "quality",
           "rate_control", "SIZE_AIM"]

#: size budgets: the model is solved for this fraction of the budget (its margin of error)
SIZE_AIM = 0.99


@dataclass(frozen=True)
class RateResult:
    """The step the rate control settled on and what it encodes to."""

    delta: float
    distortion: float             # exact total squared error
    blocks: list                  # LZMA view blocks
    choices: list                 # encoder.pwt.bitstream.ViewChoice per view


def solve_step(f, goal, lo, hi, increasing, rtol=0.004, iters=24, guess=None):
    """Step ``delta`` in [lo, hi] with f(delta) <= goal, as close to ``goal`` as found.

    ``f`` is monotone in ``delta`` (distortion increases, bytes decrease).
    Illinois regula falsi on (log delta, log f), which converges in a few
    evaluations because rate and log distortion are nearly linear in log delta;
    it aims at the middle of the acceptance window goal * [1 - rtol, 1] so that
    it lands in the window from either side.  With a ``guess`` (the previous
    round's step), the bracket is first searched for around it (factors of 1.25
    either way), which saves most evaluations.  Returns an accepted step, else
    the feasible end of the final bracket.

    >>> d = solve_step(lambda x: x * x, 4.0, 0.01, 100.0, increasing=True)
    >>> 4.0 * (1 - 0.004) < d * d <= 4.0
    True
    """
    lo_x, hi_x = math.log(lo), math.log(hi)

    def h(x):
        return math.log(max(f(math.exp(x)), 1e-300)) - math.log(goal)

    def ok(hv):
        return -rtol < hv <= 0.0

    def g(x):                                 # root at the window's middle
        hv = h(x)
        return hv, hv + 0.5 * rtol

    fe, ie = (lo_x, hi_x) if increasing else (hi_x, lo_x)
    if guess is not None and lo < guess < hi:
        x0, step = math.log(guess), math.log(1.25)
        h0, g0 = g(x0)
        if ok(h0):
            return math.exp(x0)
        sgn = 1.0 if increasing else -1.0      # direction of increasing g
        d = -sgn if g0 > 0 else sgn            # walk toward g = 0
        x1, h1, g1 = x0, h0, g0
        for _ in range(12):
            x1 = min(max(x1 + d * step, lo_x), hi_x)
            h1, g1 = g(x1)
            if ok(h1):
                return math.exp(x1)
            if (g1 > 0) != (g0 > 0) or x1 in (lo_x, hi_x):
                break
            x0, h0, g0 = x1, h1, g1
        if (g1 > 0) != (g0 > 0):
            (fe, gf), (ie, gi) = ((x0, g0), (x1, g1)) if g0 <= 0 else ((x1, g1), (x0, g0))
        elif x1 in (lo_x, hi_x):               # the answer is an end of [lo, hi]
            return math.exp(x1)
        else:
            guess = None                       # not bracketed nearby: search [lo, hi]
    if guess is None or not lo < guess < hi:
        hf, gf = g(fe)
        _, gi = g(ie)
        if gf > 0 or ok(hf):                   # even the feasible extreme is (about) at goal
            return math.exp(fe)
        if gi <= 0:                            # even the infeasible extreme is feasible
            return math.exp(ie)
    side = 0
    for _ in range(iters):
        m = fe - gf * (ie - fe) / (gi - gf) if gi != gf else 0.5 * (fe + ie)
        if not min(fe, ie) < m < max(fe, ie):
            m = 0.5 * (fe + ie)
        hm, gm = g(m)
        if ok(hm):
            return math.exp(m)
        if gm <= 0:
            fe, gf = m, gm
            if side == -1:
                gi *= 0.5
            side = -1
        else:
            ie, gi = m, gm
            if side == 1:
                gf *= 0.5
            side = 1
        if abs(ie - fe) < 1e-6:
            break
    return math.exp(fe)


def search_range(enc):
    """``(lo, hi)``: the finest step ``--bits`` allows and one that zeroes everything.

    Both on the rate model's grid: an end of the search costs one pass, not two.
    """
    top = enc.analysis.max_scaled_coefficient
    lo = max(top / (2 ** (enc.bits - 1) - 2), 1e-30)
    hi = max(top * 4.0, lo * 2)
    lo = math.exp(math.ceil(math.log(lo) / STEP_GRID) * STEP_GRID)
    hi = math.exp(math.ceil(math.log(hi) / STEP_GRID) * STEP_GRID)
    return lo, hi


def quality(dist, n, peak, energy) -> dict:
    """``mse``, ``rmse``, ``psnr`` and kept ``energy`` of a total squared error ``dist``."""
    mse = max(dist, 0.0) / n
    rmse = math.sqrt(mse)
    psnr = float("inf") if mse == 0 else 10.0 * math.log10(peak * peak / mse)
    return {"mse": mse, "rmse": rmse, "psnr": psnr,
            "energy": 1.0 - max(dist, 0.0) / energy if energy > 0 else 1.0}


def _plane_caps(enc, measure, goal, lo, hi, increasing, max_planes, report):
    """Plane caps at the step the model gives for ``goal`` (``None`` without a limit)."""
    if max_planes is None:
        return None
    d0 = solve_step(lambda x: measure(enc.estimate(x)), goal, lo, hi, increasing=increasing,
                    rtol=0.03)
    limit = enc.limit_planes(d0, max_planes)
    report["plane_limit"] = limit.summary
    return limit.caps


class _SizeSearch:
    """The state of :func:`meet_size`'s rounds."""

    def __init__(self, enc, sub, budget, lo, hi, caps: PlaneCaps | None, t_start):
        self.enc, self.sub, self.budget, self.lo, self.hi = enc, sub, budget, lo, hi
        self.aim = budget * SIZE_AIM                 # what the model's searches solve for
        self.caps, self.t_start = caps, t_start
        self.kappa, self.delta, self.best, self.best_size = 1.0, None, None, 0

    def sample_bytes(self, x):
        """File bytes at step ``x`` by the sample's model, scaled to all views."""
        enc, sub = self.enc, self.sub
        scale = enc.btf.n_views / sub.n_model_views
        return (sub.estimate(x, self.kappa, self.caps).bytes - enc.header_bytes) * scale \
            + enc.header_bytes

    def calibrate(self):
        """A rough round on the sample's own model, then kappa from its real LZMA bytes."""
        enc = self.enc
        self.delta = solve_step(self.sample_bytes, self.aim, self.lo, self.hi,
                                increasing=False, rtol=0.03)
        enc.timings["rc_sample_solve_s"] = time.perf_counter() - self.t_start
        r = self.sub.encode_all(self.delta, self.kappa, self.caps, exact=False)
        enc.timings["rc_sample_encode_s"] = time.perf_counter() - self.t_start
        self.kappa *= max(blocks_bytes(r.blocks), 1) / max(sum(r.estimated_bytes), 1)

    def rounds(self, rounds: list):
        """Encode every view, correct kappa by the real bytes, until the file fits."""
        enc, budget, lo = self.enc, self.budget, self.lo
        for i in range(8):
            if self.sub is not None:
                # the step the sample's model gives with this round's kappa is where the
                # full model's search starts: each grid step the search walks across
                # costs a pass over every view's coefficients
                self.delta = solve_step(self.sample_bytes, self.aim, lo, self.hi,
                                        increasing=False, guess=self.delta, rtol=0.03)
            delta = self.delta = solve_step(
                lambda x: enc.estimate(x, self.kappa, self.caps).bytes, self.aim, lo,
                self.hi, increasing=False, guess=self.delta, rtol=0.004)
            enc.timings[f"rc_round{i}_solve_s"] = time.perf_counter() - self.t_start
            r = enc.encode_all(delta, self.kappa, self.caps)
            enc.timings[f"rc_round{i}_encode_s"] = time.perf_counter() - self.t_start
            size = enc.header_bytes + blocks_bytes(r.blocks)
            rounds.append({"delta": delta, "kappa": self.kappa, "bytes": size,
                           "estimated_bytes": enc.header_bytes + sum(r.estimated_bytes)})
            if size <= budget and (self.best is None or r.distortion < self.best.distortion):
                self.best = RateResult(delta, r.distortion, r.blocks, r.choices)
                self.best_size = size
            if self.best is not None and self.best_size >= 0.975 * budget:
                # (the best file, not this round's: a round past the budget after one
                # far below it must not end the search)
                break
            if size <= budget and (delta <= lo * (1.0 + 1e-9) or (
                    len(rounds) > 1 and delta == rounds[-2]["delta"])):
                # the finest step --bits allows, or a step the corrected model
                # repeats: another round would write the same file
                break
            self.kappa *= max(size - enc.header_bytes, 1) / max(sum(r.estimated_bytes), 1)

    def smallest_file(self, path) -> RateResult:
        """Fall back: the coarsest step (all-pruned is the smallest file), if it fits."""
        enc = self.enc
        r = enc.encode_all(self.hi, self.kappa, self.caps)
        size = enc.header_bytes + blocks_bytes(r.blocks)
        if size > self.budget:
            raise BTFError(path, f"the size budget of {self.budget} bytes is below the "
                                 f"smallest possible .pwt of this BTF ({size} bytes: "
                                 f"header, direction tables and one mean per view)")
        return RateResult(self.hi, r.distortion, r.blocks, r.choices)


def meet_size(enc, budget: int, max_planes, report: dict, path, t_start) -> RateResult:
    """The best file within ``budget`` bytes (see the module docstring)."""
    btf = enc.btf
    lo, hi = search_range(enc)
    report["budget_bytes"] = budget
    n_views = btf.n_views
    sample = list(range(0, n_views, max(2, n_views // 16))) if n_views >= 16 else None
    caps = _plane_caps(enc, lambda e: e.bytes, budget * SIZE_AIM, lo, hi, False, max_planes,
                       report)
    sub = enc.subset(sample) if sample is not None else None
    search = _SizeSearch(enc, sub, budget, lo, hi, caps, t_start)
    try:
        if sub is not None:
            search.calibrate()
        search.rounds(report.setdefault("rate_rounds", []))
    finally:
        if sub is not None:
            report["sample_stat_passes"] = sub.n_stat_passes
            sub.close()
    return search.best if search.best is not None else search.smallest_file(path)


def _distortion_goal(enc, target: Target) -> float:
    a = enc.analysis
    if target.kind == "psnr":
        return a.n_values * a.peak ** 2 / 10 ** (target.value / 10.0)
    if target.kind == "rmse":
        return a.n_values * target.value ** 2
    return (1.0 - target.value) * a.energy


def _unreachable(enc, target: Target, dist, hint=None) -> BTFError:
    """The error of a quality target the encoder cannot meet."""
    a = enc.analysis
    got = quality(dist, a.n_values, a.peak, a.energy)[target.kind]
    if hint is None:
        return BTFError(enc.btf.path, f"cannot reach --{target.kind} {target.value:g}: best "
                                      f"reached {got:.6g}")
    return BTFError(enc.btf.path, f"cannot reach --{target.kind} {target.value:g} with --bits "
                                  f"{enc.bits}: best is {got:.6g}; {hint}")


def meet_quality(enc, target: Target, max_planes, report: dict) -> RateResult:
    """The smallest file meeting the quality target (see the module docstring)."""
    a = enc.analysis
    present = [b for b in enc.bases.values() if b.n_stored]
    lo, hi = search_range(enc)
    resid = a.fit_residual_total
    dmax = _distortion_goal(enc, target)
    if resid > dmax:
        got = quality(resid, a.n_values, a.peak, a.energy)
        what = (present[0].alone_text() if len(present) == 1 else
                "fit by " + " and ".join(b.size_text() for b in present))
        raise BTFError(enc.btf.path, f"cannot reach --{target.kind} {target.value:g}: the "
                                     f"{what} alone gives {got[target.kind]:.6g}; raise "
                                     f"{join_or(b.flag for b in present)}")
    caps = _plane_caps(enc, lambda e: e.distortion, dmax, lo, hi, True, max_planes, report)
    rho, delta = 1.0, None
    for _ in range(6):
        goal = resid + (dmax - resid) * rho
        delta = solve_step(lambda x: enc.estimate(x, caps=caps).distortion, goal, lo, hi,
                           increasing=True, guess=delta)
        r = enc.encode_all(delta, 1.0, caps, blocks=False)
        if r.distortion <= dmax * (1 + 1e-6):
            break
        if delta <= lo * 1.0001:
            hint = ("raise --bits" if len(present) == 1 else
                    f"each subband uses one light basis ({join_or(b.label for b in present)}"
                    f"); raise {join_or(b.flag for b in present)}, or --bits")
            if caps is not None:
                hint += ", or --max-planes"
            raise _unreachable(enc, target, r.distortion, hint)
        est_d = enc.estimate(delta, caps=caps).distortion
        rho *= max(min((est_d - resid) / max(r.distortion - resid, 1e-300), 1.0), 0.05) * 0.98
    else:
        raise _unreachable(enc, target, r.distortion)
    blocks = enc.encode_all(delta, 1.0, caps, exact=False).blocks
    return RateResult(delta, r.distortion, blocks, r.choices)


def rate_control(enc, target: Target, budget, max_planes, path) -> tuple:
    """``(RateResult, report)``: the step meeting ``target`` (a size target: its
    ``budget`` in bytes) and the rate control's report."""
    t_start = time.perf_counter()
    report = {"target": {"kind": target.kind, "value": target.value}}
    if target.is_size:
        result = meet_size(enc, budget, max_planes, report, path, t_start)
    else:
        result = meet_quality(enc, target, max_planes, report)
    enc.timings["rate_control_s"] = time.perf_counter() - t_start
    return result, report
