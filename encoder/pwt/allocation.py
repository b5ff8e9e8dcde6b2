"""Rate-distortion allocation: the light basis of every band group, and the plane budget.

For a step ``delta`` and the rate model's :class:`~encoder.pwt.ratemodel.BandStats`,
:func:`choose` picks, per (view, subband, channel), the light basis minimising
``D + lambda R`` with ``lambda = (4 ln 2 / 3) delta**2``: pruned, the
polynomials up to degree d (nested), or the view's first t principal light
functions (nested).  :func:`limit_planes` finds per-channel :class:`PlaneCaps`
(the render budget ``--max-planes``) that :func:`choose` then respects when
they are passed to it.

>>> caps = PlaneCaps((2, 1, -1), (0, 0, 3))
>>> count_planes([0, 1, 3, 6], caps)          # 6 + 3 polynomials, 3 principal functions
12
>>> channel_maxima([2, -1, 0, 1, 0, 0], [0, 0, 2, 0, 0, 0])
PlaneCaps(max_degree=(2, 0, 0), max_principal=(0, 0, 2))
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import drjit as dr

from pwt_mitsuba import compute as C
from pwt_mitsuba.container import VIEW_ENTRY_BYTES

from .store import host

__all__ = ["AUTO_PLANES_LOSS", "PlaneCaps", "Allocation", "PlaneLimit", "choose",
           "count_planes", "channel_maxima", "limit_planes"]

#: estimated LZMA bytes per stored int16 principal function value
BASIS_VALUE_BYTES = 1.6
#: distortion per byte, in units of delta**2
LAMBDA = 4.0 * math.log(2.0) / 3.0
#: bytes charged per stored band (LZMA bookkeeping)
BAND_OVERHEAD = 0.25
#: view-table entry + LZMA stream end, per view
VIEW_OVERHEAD = VIEW_ENTRY_BYTES + 16
#: ``--max-planes auto``: planes are dropped while the distortion grows by at most this fraction
AUTO_PLANES_LOSS = 0.01


@dataclass(frozen=True)
class PlaneCaps:
    """Per opponent channel: the highest polynomial degree (-1: none) and the most
    principal functions a band may use.  Unpacks as ``(max_degree, max_principal)``."""

    max_degree: tuple
    max_principal: tuple

    def __post_init__(self):
        object.__setattr__(self, "max_degree", tuple(self.max_degree))
        object.__setattr__(self, "max_principal", tuple(self.max_principal))

    def __iter__(self):
        return iter((list(self.max_degree), list(self.max_principal)))

    def moved(self, principal: bool, channel: int, step: int) -> "PlaneCaps":
        """These caps with one channel's degree (or principal count) moved by ``step``."""
        which = list(self.max_principal if principal else self.max_degree)
        which[channel] += step
        return (PlaneCaps(self.max_degree, which) if principal
                else PlaneCaps(which, self.max_principal))


@dataclass(frozen=True)
class Allocation:
    """What :func:`choose` picks at one step, for every view the model sees."""

    degrees: object              # Int32 [view][subband][channel]: -1 not polynomial
    principal_counts: object     # Int32, same layout: 0 not principal functions
    principal_per_view: list     # functions each view stores
    distortion: float            # estimated total squared error (fit residual included)
    bytes: float                 # estimated bytes of all view blocks
    bytes_per_view: list


@dataclass(frozen=True)
class PlaneLimit:
    """The caps :func:`limit_planes` found and its report entry ``plane_limit``."""

    caps: PlaneCaps
    summary: dict


def count_planes(cum, caps) -> int:
    """Coefficient planes per view under per-channel ``caps = (degrees, principal counts)``.

    Degree d uses the first ``cum[d + 1]`` polynomials, t principal functions
    the first t (both nested), one plane each per channel.
    """
    dcap, tcap = caps
    return sum((cum[d + 1] if d >= 0 else 0) + t for d, t in zip(dcap, tcap))


def channel_maxima(degrees, principal) -> PlaneCaps:
    """Per opponent channel, the highest polynomial degree (-1: none) and the most
    principal functions any band uses; flat ``[..][subband][channel]`` host lists."""
    dcap, tcap = [-1, -1, -1], [0, 0, 0]
    for i, (d, t) in enumerate(zip(degrees, principal)):
        ch = i % 3
        if t > 0:
            tcap[ch] = max(tcap[ch], t)
        elif d >= 0:
            dcap[ch] = max(dcap[ch], d)
    return PlaneCaps(dcap, tcap)


@dataclass
class _Best:
    """The best option so far of every band group (backend arrays)."""

    lagrangian: object
    degree: object
    principal: object
    distortion: object
    rate: object

    def take(self, better, lagrangian, degree, principal, distortion, rate) -> "_Best":
        return _Best(dr.select(better, lagrangian, self.lagrangian),
                     dr.select(better, degree, self.degree),
                     dr.select(better, principal, self.principal),
                     dr.select(better, distortion, self.distortion),
                     dr.select(better, rate, self.rate))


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


def _polynomial_options(groups, best, caps):
    """The running best over pruned and the nested polynomial degrees."""
    enc = groups.enc
    cum = groups.layout.poly_cum
    dcap = (dr.gather(C.Int32, C.Int32(list(caps.max_degree)), groups.channel)
            if caps is not None else None)
    tail = C.Float(groups.total)
    acc_d = dr.zeros(C.Float, groups.n)
    acc_r = dr.zeros(C.Float, groups.n)
    k = 0
    for deg in range(enc.max_degree + 1):
        n_shell = cum[deg + 1] - cum[deg]
        for _ in range(n_shell):
            acc_d, acc_r, tail = groups.add(acc_d, acc_r, tail, k)
            k += 1
        if n_shell == 0:
            continue
        dist = acc_d + dr.maximum(tail, 0.0)
        j = dist + groups.lam * acc_r
        better = j < best.lagrangian
        if dcap is not None:
            better &= dcap >= deg
        best = best.take(better, j, deg, best.principal, dist, acc_r)
    return best


def _principal_options(groups, best, caps):
    """The running bests when a view stores 0, 1, ... n_principal functions."""
    lay = groups.layout
    tcap = (dr.gather(C.Int32, C.Int32(list(caps.max_principal)), groups.channel)
            if caps is not None else None)
    run = [best]
    tail = C.Float(groups.total)
    acc_d = dr.zeros(C.Float, groups.n)
    acc_r = dr.zeros(C.Float, groups.n)
    for t in range(lay.n_principal):
        acc_d, acc_r, tail = groups.add(acc_d, acc_r, tail, lay.n_span + t)
        dist = acc_d + dr.maximum(tail, 0.0)
        j = dist + groups.lam * acc_r
        prev = run[-1]
        better = j < prev.lagrangian
        if tcap is not None:
            better &= tcap >= t + 1
        run.append(prev.take(better, j, -1, t + 1, dist, acc_r))
    return run


def _principal_per_view(groups, run, delta, kappa):
    """Functions each view stores, by the Lagrangian with their table bytes; the choice."""
    enc, lay = groups.enc, groups.layout
    n_views, K, ns = enc.n_model_views, lay.n_principal, lay.n_subbands
    per_function = groups.kappa * 8.0 * BASIS_VALUE_BYTES * enc.btf.n_lights
    jv = dr.concat([dr.block_sum(x.lagrangian, ns * 3) for x in run])
    dr.eval(jv)
    jh = host(jv)
    lam_h = LAMBDA * delta * delta
    per_function_h = kappa * BASIS_VALUE_BYTES * enc.btf.n_lights
    kv = [min(range(K + 1), key=lambda kk: jh[kk * n_views + vi] + lam_h * per_function_h * kk)
          for vi in range(n_views)]
    kvv = dr.gather(C.UInt32, C.UInt32(kv), groups.view)
    deg, principal, dist, rate = run[0].degree, run[0].principal, run[0].distortion, run[0].rate
    for kk in range(1, K + 1):
        m = kvv == kk
        deg = dr.select(m, run[kk].degree, deg)
        principal = dr.select(m, run[kk].principal, principal)
        dist = dr.select(m, run[kk].distortion, dist)
        rate = dr.select(m, run[kk].rate, rate)
    rate = rate + dr.gather(C.Float, C.Float(kv), groups.view) * (per_function / (ns * 3))
    return kv, deg, principal, dist, rate


def choose(enc, delta, stats, kappa, caps: PlaneCaps | None = None) -> Allocation:
    """Light basis per (view, subband, channel) minimising D + lambda R, for all views.

    Distortions are over the measured lights: the group's energy in the span
    ``U`` of all light functions of the view, minus what the kept
    coefficients represent, plus their quantisation error (both bases are
    orthonormal over the measured lights).  A view's principal functions cost
    their own bytes, so the number a view stores (the most any of its groups
    uses) is chosen per view by the same Lagrangian.  ``kappa`` scales the
    estimated bits (calibrated on real LZMA bytes); ``caps`` limit what a
    band of each channel may use (``None``: no limit).
    """
    groups = _Groups(enc, stats, delta, kappa)
    lay = enc.layout
    ns, K = lay.n_subbands, lay.n_principal
    best = _Best(C.Float(groups.total), dr.full(C.Int32, -1, groups.n), dr.zeros(C.Int32, groups.n),
                 C.Float(groups.total), dr.zeros(C.Float, groups.n))
    if enc.basis_mode != "pca":
        best = _polynomial_options(groups, best, caps)
    kv = [0] * enc.n_model_views
    deg, principal, dist, rate = best.degree, best.principal, best.distortion, best.rate
    if K:
        run = _principal_options(groups, best, caps)
        kv, deg, principal, dist, rate = _principal_per_view(groups, run, delta, kappa)
    tot = dr.concat([dr.sum(dist), dr.block_sum(rate, ns * 3)])
    dr.eval(deg, principal, tot)
    d_tot, *r_view = host(tot)
    r_view = [r + VIEW_OVERHEAD + ns * 3 * (0.35 if K else 0.25) for r in r_view]
    return Allocation(degrees=deg, principal_counts=principal, principal_per_view=kv,
                      distortion=d_tot + enc.analysis.fit_residual_total, bytes=sum(r_view),
                      bytes_per_view=r_view)


def used_caps(allocation: Allocation) -> PlaneCaps:
    """The per-channel (degree, principal-function count) maxima of an allocation."""
    return channel_maxima(host(allocation.degrees, "int32"),
                          host(allocation.principal_counts, "int32"))


def limit_planes(enc, delta, max_planes, kappa=1.0) -> PlaneLimit:
    """Per-channel caps so the ``pwt`` BSDF stores at most ``max_planes`` planes.

    Greedy at step ``delta``: starting from the maxima the unconstrained
    solution uses, repeatedly lower the cap (a channel's polynomial degree or
    its number of principal functions) that raises the Lagrangian
    ``D + lambda R`` least per plane saved, then make any raise that still
    fits and lowers it.  ``max_planes="auto"`` keeps lowering only while the
    distortion at ``delta`` stays within ``AUTO_PLANES_LOSS`` of the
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

    def lagrangian(trial):
        """(D + lambda R, D) at ``delta`` under ``trial`` caps."""
        a = choose(enc, delta, stats, kappa, trial)
        return a.distortion + lam * a.bytes, a.distortion

    def moves(caps, step):
        """Caps one step from ``caps`` (any channel, either kind), within range."""
        for ch in range(3):
            for principal, lowest in ((False, -1), (True, 0)):
                trial = caps.moved(principal, ch, step)
                value = (trial.max_principal if principal else trial.max_degree)[ch]
                upper = (top.max_principal if principal else top.max_degree)[ch]
                if lowest <= value <= upper:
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
                             "max_degree_per_channel": list(caps.max_degree),
                             "pca_per_channel": list(caps.max_principal)})
