"""The light functions of a batch of views: the span ``U``, the fit operator ``F``, ``M = U^T V``.

Every view is fitted with ``F = [U^T; V_1^T; ...]`` ``[n_functions, L]``:
``U = [Q | W_1 | ...]`` ``[L, n_span]`` is an orthonormal basis of the span
of the base's functions ``Q`` (shared) and every tabulated basis's
functions ``V_i`` (per view, :meth:`encoder.pwt.bases.LightBasis.batch_functions`),
``W_i`` completing the span of the previous columns by ``V_i``
(:func:`pwt_mitsuba.subspace.batch_complete`, zero columns where ``V_i`` adds
nothing).  The error of any choice is then known from band energies in ``U``,
and a band coded with ``V_i`` enters the exact distortion through
``M_i = U^T V_i``.  Everything is computed for the whole batch on the
backend in double precision, then ``F``, ``U`` and ``M_i`` in single.
"""

from __future__ import annotations

from dataclasses import dataclass

import drjit as dr

from pwt_mitsuba import compute as C

from pwt_mitsuba.subspace import batch_complete
from .store import take_blocks

__all__ = ["ViewBasis", "batch_span"]


@dataclass(frozen=True)
class ViewBasis:
    """A view's light functions (with tabulated bases).

    ``fit_operator`` ``F`` ``[n_functions, L]``, ``span`` ``U`` ``[L, n_span]``
    and ``tables``: per tabulated basis name, what the view's block stores.
    """

    fit_operator: object
    span: object
    tables: dict


def _join_columns(parts, c, L):
    """``[c, L, sum widths]``: the columns of ``parts`` ``(array, width, shared)`` side by
    side (a shared part is ``[L, width]``, the others ``[c, L, width]``)."""
    F64, T64 = C._mod.Float64, C._mod.TensorXf64
    n = sum(w for _, w, _ in parts)
    i = dr.arange(C.UInt32, c * L * n)
    b, r = i // (L * n), i % (L * n)
    l, j = r // n, r % n
    out, start = None, 0
    for arr, w, shared in parts:
        col = dr.minimum(dr.maximum(j, start) - start, w - 1)
        val = dr.gather(F64, arr, (l if shared else b * L + l) * w + col)
        out = val if out is None else dr.select(j >= start, val, out)
        start += w
    return T64(out, shape=(c, L, n))


def _join_rows(parts, c, L):
    """``[c, sum widths, L]``: the transposed ``parts`` ``(array [c, L, width], width)``
    stacked (flat)."""
    F64 = C._mod.Float64
    n = sum(w for _, w in parts)
    i = dr.arange(C.UInt32, c * n * L)
    b, r = i // (n * L), i % (n * L)
    row, l = r // L, r % L
    out, start = None, 0
    for arr, w in parts:
        col = dr.minimum(dr.maximum(row, start) - start, w - 1)
        val = dr.gather(F64, arr, (b * L + l) * w + col)
        out = val if out is None else dr.select(row >= start, val, out)
        start += w
    return out


def batch_span(ys, tabulated, layout, base_f64):
    """The light functions of a batch of views ``ys`` (each ``[L, H, W, 3]``).

    ``tabulated``: the tabulated bases with functions (layout order);
    ``base_f64``: the base's functions ``Q`` ``[L, n_base]`` (float64 tensor).
    Returns ``(bases, projections)``: per view a :class:`ViewBasis`, and per
    tabulated basis name the batch's ``M = U^T V`` as one flat array
    ``[view][n_span][n_stored]``.
    """
    L, c = ys[0].shape[0], len(ys)
    nf, na = layout.n_functions, layout.n_span
    functions, tables = [], {}
    span, U = base_f64, None
    for basis in tabulated:
        V, tables[basis.name] = basis.batch_functions(ys)            # [c, L, K]
        W = batch_complete(span, V)                                 # span^T W = 0
        parts = ([(base_f64.array, layout.n_base, True)] if U is None
                 else [(U.array, U.shape[2], False)])
        U = span = _join_columns(parts + [(W.array, basis.n_stored, False)], c, L)
        functions.append((basis, V))
    F = C.Float(_join_rows([(U.array, na)] + [(V.array, b.n_stored) for b, V in functions],
                           c, L))
    U32 = C.Float(U.array)
    M = {b.name: C.Float(dr.matmul(U, V, At=True).array) for b, V in functions}   # [c][na][K]
    dr.eval(F, U32, *M.values())
    bases = [ViewBasis(C.TensorXf(take_blocks(F, [v], nf * L), shape=(nf, L)),
                       C.TensorXf(take_blocks(U32, [v], L * na), shape=(L, na)),
                       {name: t[v] for name, t in tables.items()})
             for v in range(c)]
    return bases, M
