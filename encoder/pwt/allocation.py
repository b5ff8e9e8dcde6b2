"""Rate-distortion allocation: the light basis of every band group, and the plane budget.

For a step ``delta`` and the rate model's :class:`~encoder.pwt.ratemodel.BandStats`,
:func:`choose` picks, per (view, subband, channel), the light basis and its
choice minimising ``D + lambda R`` with ``lambda = (4 ln 2 / 3) delta**2``:
pruned, or one candidate of one basis (:mod:`encoder.pwt.bases`: the
polynomials up to degree d, the view's first t principal light functions;
both nested).  :func:`limit_planes` finds per-channel :class:`PlaneCaps` (the
render budget ``--max-planes``) that :func:`choose` then respects when they
are passed to it.

Caps and choice tables are per basis in registry order (polynomial degrees,
principal-function counts):

>>> caps = PlaneCaps((2, 1, -1), (0, 0, 3))
>>> count_planes([0, 1, 3, 6], caps)          # 6 + 3 polynomials, 3 principal functions
12
>>> channel_maxima([2, -1, 0, 1, 0, 0], [0, 0, 2, 0, 0, 0])
PlaneCaps(per_basis=((2, 0, 0), (0, 0, 2)))
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import drjit as dr

from pwt_mitsuba import compute as C
from pwt_mitsuba.container import VIEW_ENTRY_BYTES

from .bases import BASES
from .store import host

__all__ = ["AUTO_PLANES_LOSS", "PlaneCaps", "Allocation", "PlaneLimit", "choose",
           "count_planes", "channel_maxima", "limit_planes", "used_caps"]

#: distortion per byte, in units of delta**2
LAMBDA = 4.0 * math.log(2.0) / 3.0
#: bytes charged per stored band (LZMA bookkeeping)
BAND_OVERHEAD = 0.25
#: view-table entry + LZMA stream end, per view
VIEW_OVERHEAD = VIEW_ENTRY_BYTES + 16
#: ``--max-planes auto``: planes are dropped while the distortion grows by at most this fraction
AUTO_PLANES_LOSS = 0.01


@dataclass(frozen=True, init=False)
class PlaneCaps:
    """Per light basis (registry order) and opponent channel: the largest choice a band
    may use (the basis's ``none``: it may not).  Unpacks as one list per basis."""

    per_basis: tuple

    def __init__(self, *per_basis):
        object.__setattr__(self, "per_basis", tuple(tuple(c) for c in per_basis))

    def __iter__(self):
        return iter([list(c) for c in self.per_basis])

    def moved(self, basis: int, channel: int, step: int) -> "PlaneCaps":
        """These caps with basis ``basis``'s cap of one channel moved by ``step``."""
        caps = [list(c) for c in self.per_basis]
        caps[basis][channel] += step
        return PlaneCaps(*caps)


@dataclass(frozen=True)
class Allocation:
    """What :func:`choose` picks at one step, for every view the model sees."""

    choices: dict                # per basis name: Int32 [view][subband][channel] (none: unused)
    stored_per_view: dict        # per tabulated basis name: functions each view stores
    distortion: float            # estimated total squared error (fit residual included)
    bytes: float                 # estimated bytes of all view blocks
    bytes_per_view: list


@dataclass(frozen=True)
class PlaneLimit:
    """The caps :func:`limit_planes` found and its report entry ``plane_limit``."""

    caps: PlaneCaps
    summary: dict


def count_planes(cum, caps) -> int:
    """Coefficient planes per view of a ``.pwt`` file under per-channel ``caps =
    (degrees, principal counts)``.

    Degree d uses the first ``cum[d + 1]`` polynomials, t principal functions
    the first t (both nested), one plane each per channel (the encoder's own
    count, for any bases, is :meth:`encoder.pwt.PWTEncoder.planes_of`).
    """
    dcap, tcap = caps
    return sum((cum[d + 1] if d >= 0 else 0) + t for d, t in zip(dcap, tcap))


def channel_maxima(*tables) -> PlaneCaps:
    """Per basis and opponent channel, the largest choice any band uses; one flat
    ``[..][subband][channel]`` host list per basis (registry order).  A band counts for
    one basis, the last that it does not leave unused (as the file reads a tabulated
    count > 0 over a degree)."""
    nones = [cls.none for cls in BASES.values()][:len(tables)]
    caps = [[none] * 3 for none in nones]
    for i, group in enumerate(zip(*tables)):
        ch = i % 3
        for b in reversed(range(len(nones))):
            if group[b] != nones[b]:
                caps[b][ch] = max(caps[b][ch], group[b])
                break
    return PlaneCaps(*caps)


@dataclass
class _Best:
    """The best option so far of every band group (backend arrays)."""

    lagrangian: object
    choices: dict
    distortion: object
    rate: object

    def take(self, better, lagrangian, name, choice, distortion, rate) -> "_Best":
        """Where ``better``: basis ``name``'s ``choice`` (the others: none)."""
        choices = {n: dr.select(better, choice if n == name else BASES[n].none, c)
                   for n, c in self.choices.items()}
        return _Best(dr.select(better, lagrangian, self.lagrangian), choices,
                     dr.select(better, distortion, self.distortion),
                     dr.select(better, rate, self.rate))

    def where(self, mask, other) -> "_Best":
        """``other`` where ``mask``, else these."""
        return _Best(dr.select(mask, other.lagrangian, self.lagrangian),
                     {n: dr.select(mask, other.choices[n], c) for n, c in self.choices.items()},
                     dr.select(mask, other.distortion, self.distortion),
                     dr.select(mask, other.rate, self.rate))


class _Groups:
    """The band groups (view, subband, channel) of an allocation, as backend lanes."""

    def __init__(self, enc, stats, delta, kappa):
        lay = enc.layout
        self.enc, self.layout, self.stats = enc, lay, stats
        ns = lay.n_subbands
        self.n = enc.n_model_views * ns * 3
        g = dr.arange(C.UInt32, self.n)
        self.view = g // (ns * 3)
        r = g - self.view * (ns * 3)
        s = r // 3
        self.channel = r - s * 3
        self.weight = dr.gather(C.Float, enc.synthesis_weights_array, s)
        self.base = self.view * lay.n_bands + self.channel * ns + s
        self.lam = dr.opaque(C.Float, LAMBDA * delta * delta)
        self.kappa = dr.opaque(C.Float, kappa / 8.0)
        total = dr.zeros(C.Float, self.n)
        for k in range(lay.n_span):
            total += dr.gather(C.Float, enc.analysis.band_energy, self.base + k * 3 * ns)
        self.total = total * self.weight        # energy in the span of all light functions

    def add(self, acc_d, acc_r, tail, k):
        """Add light function ``k``'s bands to the running distortion, rate and tail."""
        b = self.base + k * 3 * self.layout.n_subbands
        acc_d += self.weight * dr.gather(C.Float, self.stats.quantisation_error, b)
        acc_r += self.kappa * dr.gather(C.Float, self.stats.bits, b) + BAND_OVERHEAD
        tail -= self.weight * dr.gather(C.Float, self.enc.analysis.band_energy, b)
        return acc_d, acc_r, tail


def _basis_options(groups, best, i, basis, caps) -> list:
    """The running bests over basis ``basis``'s (index ``i``) nested candidates: the
    best before them, then after each."""
    first, _ = groups.layout.stored(i)
    cap = (dr.gather(C.Int32, C.Int32(list(caps.per_basis[i])), groups.channel)
           if caps is not None else None)
    run = [best]
    tail = C.Float(groups.total)
    acc_d = dr.zeros(C.Float, groups.n)
    acc_r = dr.zeros(C.Float, groups.n)
    k = 0
    for choice, n_kept in basis.candidates():
        while k < n_kept:
            acc_d, acc_r, tail = groups.add(acc_d, acc_r, tail, first + k)
            k += 1
        dist = acc_d + dr.maximum(tail, 0.0)
        j = dist + groups.lam * acc_r
        prev = run[-1]
        better = j < prev.lagrangian
        if cap is not None:
            better &= cap >= choice
        run.append(prev.take(better, j, basis.name, choice, dist, acc_r))
    return run


def _stored_per_view(groups, run, basis, delta, kappa):
    """Functions each view of a tabulated basis stores, by the Lagrangian with their
    table bytes; the bests with that choice, their table bytes charged."""
    enc, lay = groups.enc, groups.layout
    n_views, ns = enc.n_model_views, lay.n_subbands
    counts = [0] + [n for _, n in basis.candidates()]
    per_function = groups.kappa * 8.0 * basis.value_bytes * basis.values_per_function
    jv = dr.concat([C.block_sum(x.lagrangian, ns * 3) for x in run])
    dr.eval(jv)
    jh = host(jv)
    lam_h = LAMBDA * delta * delta
    per_function_h = kappa * basis.value_bytes * basis.values_per_function
    pick = [min(range(len(run)), key=lambda r: jh[r * n_views + vi]
                + lam_h * per_function_h * counts[r]) for vi in range(n_views)]
    kv = [counts[r] for r in pick]
    picked = dr.gather(C.UInt32, C.UInt32(pick), groups.view)
    best = run[0]
    for r in range(1, len(run)):
        best = best.where(picked == r, run[r])
    table = dr.gather(C.Float, C.Float(kv), groups.view) * (per_function / (ns * 3))
    best.rate = best.rate + table
    best.lagrangian = best.lagrangian + groups.lam * table
    return kv, best


def choose(enc, delta, stats, kappa, caps: PlaneCaps | None = None) -> Allocation:
    """Light basis per (view, subband, channel) minimising D + lambda R, for all views.

    Distortions are over the measured lights: the group's energy in the span
    ``U`` of all light functions of the view, minus what the kept
    coefficients represent, plus their quantisation error (every basis is
    orthonormal over the measured lights).  The bases are weighed in
    registry order; a tabulated basis's functions cost their own bytes in
    each view, so the number a view stores (the most any of its groups uses)
    is chosen per view by the same Lagrangian.  ``kappa`` scales the
    estimated bits (calibrated on real LZMA bytes); ``caps`` limit what a
    band of each channel may use (``None``: no limit).
    """
    groups = _Groups(enc, stats, delta, kappa)
    lay = enc.layout
    ns = lay.n_subbands
    best = _Best(C.Float(groups.total),
                 {n: dr.full(C.Int32, b.none, groups.n) for n, b in enc.bases.items()},
                 C.Float(groups.total), dr.zeros(C.Float, groups.n))
    stored = {n: [0] * enc.n_model_views for n, b in enc.bases.items() if b.tabulated}
    for i, (name, basis) in enumerate(enc.bases.items()):
        if not (basis.selected and basis.n_stored):
            continue
        run = _basis_options(groups, best, i, basis, caps)
        if basis.tabulated:
            stored[name], best = _stored_per_view(groups, run, basis, delta, kappa)
        else:
            best = run[-1]
    tot = dr.concat([C.ordered_sum(best.distortion), C.block_sum(best.rate, ns * 3)])
    dr.eval(*best.choices.values(), tot)
    d_tot, *r_view = host(tot)
    tables = sum(b.group_table_bytes for b in enc.bases.values())
    r_view = [r + VIEW_OVERHEAD + ns * 3 * tables for r in r_view]
    return Allocation(choices=best.choices, stored_per_view=stored,
                      distortion=d_tot + enc.analysis.fit_residual_total, bytes=sum(r_view),
                      bytes_per_view=r_view)


def used_caps(allocation: Allocation) -> PlaneCaps:
    """The per-basis, per-channel maxima of an allocation's choices."""
    return channel_maxima(*(host(c, "int32") for c in allocation.choices.values()))


def limit_planes(enc, delta, max_planes, kappa=1.0) -> PlaneLimit:
    """Per-channel caps so the ``pwt`` BSDF stores at most ``max_planes`` planes.

    Greedy at step ``delta``: starting from the maxima the unconstrained
    solution uses, repeatedly lower the cap (a channel's choice of one basis:
    its polynomial degree, its number of principal functions) that raises the
    Lagrangian ``D + lambda R`` least per plane saved, then make any raise
    that still fits and lowers it.  ``max_planes="auto"`` keeps lowering only
    while the distortion at ``delta`` stays within ``AUTO_PLANES_LOSS`` of the
    unconstrained one (planes that are worth almost nothing).  Returns the
    caps (pass them to the later rate control) and a summary.
    """
    auto = max_planes == "auto"
    stats = enc.rate_model.stats(delta)
    free = choose(enc, delta, stats, kappa)
    lam = LAMBDA * delta * delta
    top = used_caps(free)                   # what the unconstrained solution uses
    planes = enc.planes_of
    caps, j_now = top, free.distortion + lam * free.bytes
    start = planes(caps)
    d_limit = free.distortion * (1.0 + AUTO_PLANES_LOSS)
    nones = [b.none for b in enc.bases.values()]

    def lagrangian(trial):
        """(D + lambda R, D) at ``delta`` under ``trial`` caps."""
        a = choose(enc, delta, stats, kappa, trial)
        return a.distortion + lam * a.bytes, a.distortion

    def moves(caps, step):
        """Caps one step from ``caps`` (any channel, any basis), within range."""
        for ch in range(3):
            for i, lowest in enumerate(nones):
                trial = caps.moved(i, ch, step)
                if lowest <= trial.per_basis[i][ch] <= top.per_basis[i][ch]:
                    yield trial

    while auto or planes(caps) > max_planes:
        best = None
        for trial in moves(caps, -1):
            j, d_trial = lagrangian(trial)
            if auto and d_trial > d_limit:
                continue
            cost = (j - j_now) / (planes(caps) - planes(trial))
            if best is None or cost < best[0]:
                best = (cost, trial, j)
        if best is None:
            break
        _, caps, j_now = best
    if auto:
        max_planes = planes(caps)
    # a degree step frees several planes at once: spend what is left of the budget
    # on the raise that lowers the Lagrangian most per plane added
    while True:
        best = None
        for trial in moves(caps, +1):
            if planes(trial) > max_planes:
                continue
            j, _ = lagrangian(trial)
            gain = (j_now - j) / max(planes(trial) - planes(caps), 1)
            if gain > 0 and (best is None or gain > best[0]):
                best = (gain, trial, j)
        if best is None:
            break
        _, caps, j_now = best
    return PlaneLimit(caps, {"max_planes": "auto" if auto else int(max_planes),
                             "planes_before": start, "planes": planes(caps),
                             **{b.caps_key: list(c) for b, c in zip(enc.bases.values(),
                                                                    caps.per_basis)}})
