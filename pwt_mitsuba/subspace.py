"""Dominant eigenvectors of a batch of symmetric matrices, all at once.

The PWT encoder needs, for every view, the top-``k`` eigenvectors of the
view's ``n x n`` light Gram matrix (its principal light functions).  Solving
one small eigenproblem per view on the host costs more than the view's whole
fit, so :func:`batch_top_eigvecs` runs *orthogonal iteration* on a batch of
matrices as a handful of Dr.Jit kernels: every step is one batched
``dr.matmul`` (``Z = G V``) and a Cholesky QR of ``Z`` whose small
``m x m`` Cholesky factors are computed element by element with the batch as
the vector lanes.  Everything runs in double precision.

Orthogonal iteration keeps the columns nested: after enough steps the first
``t`` columns span (approximately) the top-``t`` eigenvectors for every
``t``, which is what the encoder's per-subband prefixes of principal functions
rely on.  A column that the matrix cannot fill (rank-deficient ``G``, e.g.
light-independent data) comes out as zeros.

Example
-------
>>> from pwt_mitsuba import compute as C
>>> G = C.TensorXf(C.Float([4.0, 0, 0, 0, 1, 0, 0, 0, 0]), shape=(1, 3, 3))
>>> V = batch_top_eigvecs(G, 2)[0]          # n rows of k entries
>>> [round(abs(r[0]), 3) for r in V], [round(abs(r[1]), 3) for r in V]
([1.0, 0.0, 0.0], [0.0, 1.0, 0.0])
"""

from __future__ import annotations

import math

import drjit as dr

from . import compute as C
from . import linalg

__all__ = ["batch_top_eigvecs", "batch_complete", "cholqr"]

#: a column whose squared norm falls below this fraction of its own (after
#: removing the previous columns) is dependent and becomes 0
_DEPENDENT = 1e-10


def cholqr(Z, c, n, m, dependent=_DEPENDENT, absolute=False):
    """Orthonormal columns spanning those of each ``Z[b]`` ``[c, n, m]`` (Cholesky QR).

    ``B = Z^T Z = R^T R`` per matrix, then ``Q = Z R^-1``; the ``m x m``
    factors are computed entry by entry, each entry an array over the ``c``
    matrices.  A column is dependent (a zero column in ``R^-1``) when its
    squared norm after removing the previous columns is at most ``dependent``
    times its own squared norm, or times 1 with ``absolute``.
    """
    F64, T64 = C.Float64, C.TensorXf64
    B = dr.matmul(Z, Z, At=True).array                       # [c, m, m]
    base = dr.arange(C.UInt32, c) * (m * m)

    def b(i, j):
        return dr.gather(F64, B, base + i * m + j)

    R = [[None] * m for _ in range(m)]
    inv = [None] * m
    for j in range(m):
        bjj = b(j, j)
        s = bjj
        for k in range(j):
            s = s - R[k][j] * R[k][j]
        ok = (bjj > 0.0) & (s > (dependent if absolute else dependent * bjj))
        rjj = dr.sqrt(dr.maximum(s, 0.0))
        inv[j] = dr.select(ok, 1.0 / dr.select(ok, rjj, 1.0), 0.0)
        R[j][j] = dr.select(ok, rjj, 0.0)
        for i in range(j + 1, m):
            t = b(j, i)
            for k in range(j):
                t = t - R[k][j] * R[k][i]
            R[j][i] = t * inv[j]
        # one kernel per row keeps kernels O(m^2) in size: LLVM compile time grows
        # faster than linearly with a kernel's size (m = 20 unrolled at once: ~1 min)
        dr.eval(R[j][j:], inv[j])
    # X = R^-1 (upper triangular), column by column: X[i][j] = -inv_i sum_k>i R[i][k] X[k][j]
    out = dr.zeros(F64, c * m * m)
    for j in range(m):
        X = [None] * (j + 1)
        X[j] = inv[j]
        for i in range(j - 1, -1, -1):
            acc = R[i][i + 1] * X[i + 1]
            for k in range(i + 2, j + 1):
                acc = acc + R[i][k] * X[k]
            X[i] = -inv[i] * acc
        for i in range(j + 1):
            dr.scatter(out, X[i], base + i * m + j)
        dr.eval(out)
    return dr.matmul(Z, T64(out, shape=(c, m, m)))


def batch_top_eigvecs(G, k: int, iters: int = 12):
    """Top-``k`` eigenvectors of every matrix of the batch ``G`` ``[c, n, n]``.

    Orthogonal iteration with a block of ``k + 4`` columns from a fixed smooth
    start (cosines of the index), ``iters`` steps.  Returns, per matrix, a
    list of ``n`` rows of ``k`` entries (host floats): orthonormal columns
    ordered by decreasing eigenvalue, zero columns where the matrix has fewer
    than ``k`` independent directions.
    """
    c, n, n2 = G.shape
    if n != n2:
        raise ValueError(f"batch_top_eigvecs: matrices of shape {n} x {n2} are not square")
    m = min(n, k + 4)
    F64, T64 = C.Float64, C.TensorXf64
    G64 = T64(F64(G.array), shape=(c, n, n))
    start = linalg.orthonormalize([[math.cos(math.pi * (i + 0.5) * j / n) for i in range(n)]
                                   for j in range(m)])
    V = T64(dr.tile(F64([start[j][i] for i in range(n) for j in range(m)]), c),
            shape=(c, n, m))
    for _ in range(iters):
        V = cholqr(dr.matmul(G64, V), c, n, m)
        dr.eval(V)
    V = cholqr(V, c, n, m)                                  # exactly orthonormal columns
    h = C.to_numpy(V.array, "float64").tolist()
    kk = min(k, m)
    out = []
    for b in range(c):
        rows = [h[(b * n + i) * m:(b * n + i) * m + kk] + [0.0] * (k - kk) for i in range(n)]
        out.append(rows)
    return out


def batch_complete(Q, V, tol: float = 1e-6):
    """Orthonormal completions ``W`` of the columns ``Q`` by the columns of each ``V[b]``.

    ``Q`` ``[n, p]`` has orthonormal columns (shared by the batch; or ``[c, n, p]``,
    one per matrix), ``V`` ``[c, n, k]`` (float64 tensors) orthonormal columns per
    matrix.  Returns
    ``W`` ``[c, n, k]``: column j spans what ``V[:, :j+1]`` adds to ``Q`` and
    the previous columns, orthonormal, ``Q^T W = 0``; a column of ``V`` whose
    part outside the span keeps at most ``tol`` of its norm gives a zero
    column (what :func:`pwt_mitsuba.linalg.orthonormalize` with ``against=Q``
    does one matrix at a time).  Projection twice, then Cholesky QR twice.
    """
    c, n, k = V.shape
    T64 = C.TensorXf64
    Qb = Q if len(Q.shape) == 3 else T64(dr.tile(Q.array, c), shape=(c,) + tuple(Q.shape))
    P = V
    for _ in range(2):
        P = P - dr.matmul(Qb, dr.matmul(Qb, P, At=True))
    # a column keeping at most tol of its (unit) norm is dependent
    W = cholqr(P, c, n, k, dependent=tol * tol, absolute=True)
    return cholqr(W, c, n, k)
