"""Choose the polynomial degree a light table can support, by held-out lights.

A bivariate polynomial of degree d has (d + 1)(d + 2) / 2 coefficients.  With
few measured lights a high degree still fits the measured lights (the encoder's
error at measured lights keeps falling) but oscillates between them, and a
renderer evaluates the BTF at *every* light direction.  :func:`select_max_degree`
therefore fits sample views with each candidate degree on the lights that are
kept and measures the error on held-out lights (every k-th light), then picks
the degree with the lowest held-out error (within ``tolerance`` of the best, the
lowest such degree).

Example
-------
>>> from conftest import make_btf  # doctest: +SKIP
>>> d, table = select_max_degree(make_btf(rings=((0, 1, 0), (30, 6, 0), (60, 8, 0))))  # doctest: +SKIP
"""

from __future__ import annotations

import math

import drjit as dr

from pwt_mitsuba import compute as C
from pwt_mitsuba.directions import Directions
from pwt_mitsuba.errors import BTFError
from pwt_mitsuba.kinds import monomial_rows

from .fit import polynomial_basis, rows_tensor

__all__ = ["select_max_degree", "holdout_split_dirs"]


def holdout_split_dirs(lights: Directions, fraction: float = 0.2):
    """(kept indices, held-out indices): every round(1 / fraction)-th light from index 1."""
    step = max(2, int(round(1.0 / fraction)))
    held = list(range(1, len(lights), step))
    kept = [i for i in range(len(lights)) if i not in set(held)]
    return kept, held


def _subset(d: Directions, idx):
    return Directions(tuple(d.theta[i] for i in idx), tuple(d.phi[i] for i in idx))


def select_max_degree(btf, candidates=(1, 2, 3, 4, 5, 6), *, fraction: float = 0.2,
                      n_views: int = 5, tolerance: float = 0.02):
    """The max polynomial degree with the lowest held-out-light error.

    Returns ``(degree, table)`` where ``table`` maps each candidate degree to
    its held-out RMSE over ``n_views`` views spread over the view table.
    """
    lights = btf.light_dirs
    kept, held = holdout_split_dirs(lights, fraction)
    if len(held) == 0 or len(kept) < 3:
        raise BTFError(btf.path, f"{len(lights)} lights are too few to choose a degree")
    kd, hd = _subset(lights, kept), _subset(lights, held)
    views = sorted({round(i * (btf.n_views - 1) / max(n_views - 1, 1)) for i in range(n_views)})
    ki, hi = C.UInt32(kept), C.UInt32(held)
    cand = []
    for d in candidates:
        try:
            b = polynomial_basis(kd, d)
        except BTFError:
            continue
        if b.n_basis >= len(kept):       # interpolating: no degrees of freedom left
            continue
        Q = rows_tensor(b.Q)                                    # [kept, nb]
        A = monomial_rows(hd, d)
        Qh = rows_tensor([[math.fsum(a[t] * b.T[t][k] for t in range(len(a)))
                           for k in range(b.n_basis)] for a in A])   # [held, nb]
        cand.append((d, Q, Qh))
    if not cand:
        raise BTFError(btf.path, "no candidate degree fits the light table")
    sse = {d: 0.0 for d, _, _ in cand}
    count = 0
    for v in views:
        t = btf.view(v)
        blk = dr.width(t.array) // btf.n_lights
        flat = C.TensorXf(t.array, shape=(btf.n_lights, blk))
        pk = dr.arange(C.UInt32, len(kept) * blk)
        yk = C.TensorXf(dr.gather(C.Float, flat.array, dr.gather(C.UInt32, ki, pk // blk) * blk
                                  + pk % blk), shape=(len(kept), blk))
        ph = dr.arange(C.UInt32, len(held) * blk)
        yh = dr.gather(C.Float, flat.array, dr.gather(C.UInt32, hi, ph // blk) * blk + ph % blk)
        for d, Q, Qh in cand:
            coef = dr.matmul(Q, yk, At=True)                     # [nb, blk]
            pred = dr.matmul(Qh, coef)                           # [held, blk]
            e = pred.array - yh
            s = C.ordered_sum(e * e)
            dr.eval(s)
            sse[d] += float(s[0] if hasattr(s, "__len__") else s)
        count += len(held) * blk
    table = {d: math.sqrt(sse[d] / count) for d in sse}
    best = min(table.values())
    degree = min(d for d, e in table.items() if e <= best * (1.0 + tolerance))
    return degree, table
