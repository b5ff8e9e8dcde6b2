"""Small dense linear algebra in double precision, on the host.

The matrices this project decomposes are small -- a per-view polynomial design
matrix (e.g. 81 lights x 28 monomials) or a K x K Gram matrix of a truncated
SVD -- while the big products run as ``dr.matmul`` on the compute backend.
Writing these few routines directly (cyclic Jacobi) keeps them exact, free of
extra dependencies and independent of the Dr.Jit backend.

Matrices are lists of rows (lists of floats).

Example
-------
>>> A = [[2.0, 1.0], [1.0, 2.0]]
>>> w, V = eigh(A)
>>> [round(x, 9) for x in w]
[3.0, 1.0]
>>> U, s, Vt = svd([[3.0, 0.0], [0.0, -2.0], [0.0, 0.0]])
>>> [round(x, 9) for x in s]
[3.0, 2.0]
>>> P = pinv([[1.0, 0.0], [0.0, 2.0], [0.0, 0.0]])
>>> [[round(x, 9) for x in r] for r in P]
[[1.0, 0.0, 0.0], [0.0, 0.5, 0.0]]
"""

from __future__ import annotations

import math

import drjit as dr
from drjit.scalar import ArrayXf64 as _Vec

__all__ = ["eigh", "svd", "pinv", "matmul", "transpose", "identity", "orthonormalize"]


def transpose(A):
    """Transpose of a list-of-rows matrix."""
    return [list(c) for c in zip(*A)] if A else []


def identity(n):
    return [[1.0 if i == j else 0.0 for j in range(n)] for i in range(n)]


def matmul(A, B):
    """Product of two list-of-rows matrices."""
    cols = [_Vec(c) for c in zip(*B)] if B else []
    out = []
    for row in A:
        r = _Vec(row)
        out.append([dr.sum(r * c) for c in cols])
    return out


def orthonormalize(cols, against=(), tol: float = 1e-9):
    """Orthonormal columns spanning ``cols`` minus the span of ``against``.

    ``cols`` and ``against`` are lists of column vectors (``against`` must be
    orthonormal).  Modified Gram-Schmidt, run twice per column; a column whose
    remaining norm is below ``tol`` times its original norm is replaced by
    zeros (so the output has as many columns as ``cols``).

    >>> q = orthonormalize([[1.0, 1.0, 0.0], [1.0, 0.0, 0.0]])
    >>> [round(x, 9) for x in q[1]]
    [0.707106781, -0.707106781, 0.0]
    """
    # vectors as Dr.Jit scalar float64 arrays: each dot product is one C++ loop
    # (sequential, so deterministic: encoder and decoder get identical bits)
    basis = [_Vec(c) for c in against]
    out = []
    for c in cols:
        v = _Vec(c)
        n0 = math.sqrt(dr.sum(v * v))
        for _ in range(2):
            for b in basis:
                v = v - dr.sum(b * v) * b
        n1 = math.sqrt(dr.sum(v * v))
        if n0 == 0.0 or n1 <= tol * n0:
            out.append([0.0] * len(v))
            continue
        v = v * (1.0 / n1)
        basis.append(v)
        out.append([float(x) for x in v])
    return out


def _check(A, name):
    if not A or not A[0]:
        raise ValueError(f"{name}: empty matrix")
    n = len(A[0])
    for r in A:
        if len(r) != n:
            raise ValueError(f"{name}: rows of different lengths")
        for x in r:
            if not math.isfinite(x):
                raise ValueError(f"{name}: matrix holds NaN or Inf")


def eigh(A, tol: float = 1e-14, max_sweeps: int = 60):
    """Eigen-decomposition of a real symmetric matrix by cyclic Jacobi rotations.

    Returns ``(w, V)``: eigenvalues in descending order and the matrix whose
    **columns** are the matching orthonormal eigenvectors, so A = V diag(w) V^T.
    """
    _check(A, "eigh")
    n = len(A)
    if len(A[0]) != n:
        raise ValueError("eigh: matrix is not square")
    a = [[float(0.5 * (A[i][j] + A[j][i])) for j in range(n)] for i in range(n)]
    v = identity(n)
    scale = max(abs(x) for r in a for x in r) or 1.0
    for _ in range(max_sweeps):
        off = math.sqrt(sum(a[i][j] ** 2 for i in range(n) for j in range(n) if i != j))
        if off <= tol * scale * n:
            break
        for p in range(n - 1):
            for q in range(p + 1, n):
                apq = a[p][q]
                if abs(apq) <= 1e-300:
                    continue
                theta = (a[q][q] - a[p][p]) / (2.0 * apq)
                t = math.copysign(1.0, theta) / (abs(theta) + math.sqrt(theta * theta + 1.0))
                c = 1.0 / math.sqrt(t * t + 1.0)
                s = t * c
                for k in range(n):  # A <- A J (columns p, q)
                    akp, akq = a[k][p], a[k][q]
                    a[k][p] = c * akp - s * akq
                    a[k][q] = s * akp + c * akq
                rp, rq = a[p], a[q]  # A <- J^T A (rows p, q)
                for k in range(n):
                    apk, aqk = rp[k], rq[k]
                    rp[k] = c * apk - s * aqk
                    rq[k] = s * apk + c * aqk
                for k in range(n):
                    vkp, vkq = v[k][p], v[k][q]
                    v[k][p] = c * vkp - s * vkq
                    v[k][q] = s * vkp + c * vkq
    w = [a[i][i] for i in range(n)]
    order = sorted(range(n), key=lambda i: -w[i])
    return [w[i] for i in order], [[v[k][i] for i in order] for k in range(n)]


def svd(A, tol: float = 1e-15, max_sweeps: int = 60):
    """Thin singular value decomposition by one-sided Jacobi (Hestenes).

    For an m x n matrix returns ``(U, s, Vt)`` with k = min(m, n): U is m x k
    (orthonormal columns where s > 0), s descending, Vt is k x n, and
    A = U diag(s) Vt.
    """
    _check(A, "svd")
    m, n = len(A), len(A[0])
    if m < n:
        U, s, Vt = svd(transpose(A), tol, max_sweeps)
        return transpose(Vt), s, transpose(U)
    cols = [[float(A[i][j]) for i in range(m)] for j in range(n)]  # column-major work copy
    v = identity(n)  # rows of v are columns of V
    for _ in range(max_sweeps):
        rotated = False
        for p in range(n - 1):
            cp = cols[p]
            for q in range(p + 1, n):
                cq = cols[q]
                alpha = math.fsum(x * x for x in cp)
                beta = math.fsum(x * x for x in cq)
                gamma = math.fsum(x * y for x, y in zip(cp, cq))
                if abs(gamma) <= tol * math.sqrt(alpha * beta) or gamma == 0.0:
                    continue
                rotated = True
                zeta = (beta - alpha) / (2.0 * gamma)
                t = math.copysign(1.0, zeta) / (abs(zeta) + math.sqrt(1.0 + zeta * zeta))
                c = 1.0 / math.sqrt(1.0 + t * t)
                s = c * t
                cols[p] = [c * x - s * y for x, y in zip(cp, cq)]
                cols[q] = [s * x + c * y for x, y in zip(cp, cq)]
                cp = cols[p]
                vp, vq = v[p], v[q]
                v[p] = [c * x - s * y for x, y in zip(vp, vq)]
                v[q] = [s * x + c * y for x, y in zip(vp, vq)]
        if not rotated:
            break
    norms = [math.sqrt(math.fsum(x * x for x in c)) for c in cols]
    order = sorted(range(n), key=lambda j: -norms[j])
    s = [norms[j] for j in order]
    U_cols = []
    for j in order:
        nj = norms[j]
        U_cols.append([x / nj for x in cols[j]] if nj > 0 else [0.0] * m)
    U = [[U_cols[j][i] for j in range(n)] for i in range(m)]
    Vt = [list(v[j]) for j in order]
    return U, s, Vt


def pinv(A, rcond: float = 1e-10):
    """Moore-Penrose pseudo-inverse (n x m) through :func:`svd`.

    Singular values below ``rcond * max(s)`` are treated as zero.
    """
    U, s, Vt = svd(A)
    m, n = len(A), len(A[0])
    smax = s[0] if s else 0.0
    inv = [1.0 / x if x > rcond * smax and x > 0 else 0.0 for x in s]
    # pinv = V diag(inv) U^T
    return [[math.fsum(Vt[k][i] * inv[k] * U[j][k] for k in range(len(s))) for j in range(m)]
            for i in range(n)]
