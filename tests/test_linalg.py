"""Small dense algebra: Jacobi eigen-decomposition, one-sided Jacobi SVD, pseudo-inverse."""

import random

import pytest

from pwt_mitsuba.linalg import eigh, matmul, pinv, svd, transpose


def _rand(m, n, seed):
    r = random.Random(seed)
    return [[r.gauss(0.0, 1.0) for _ in range(n)] for _ in range(m)]


def _maxdiff(A, B):
    return max(abs(a - b) for ra, rb in zip(A, B) for a, b in zip(ra, rb))


@pytest.mark.parametrize("m,n", [(81, 28), (28, 81), (6, 6), (40, 1)])
def test_svd_reconstructs_and_is_orthonormal(m, n):
    A = _rand(m, n, m * 100 + n)
    U, s, Vt = svd(A)
    k = min(m, n)
    assert len(s) == k and all(s[i] >= s[i + 1] for i in range(k - 1))
    US = [[U[i][j] * s[j] for j in range(k)] for i in range(m)]
    assert _maxdiff(matmul(US, Vt), A) < 1e-12
    eye = [[float(i == j) for j in range(k)] for i in range(k)]
    assert _maxdiff(matmul(transpose(U), U), eye) < 1e-12
    assert _maxdiff(matmul(Vt, transpose(Vt)), eye) < 1e-12


def test_svd_rank_deficient_and_pinv():
    # rank 2 matrix of size 10 x 4: two singular values vanish, pinv is still exact on the range
    B = _rand(10, 2, 1)
    C = _rand(2, 4, 2)
    A = matmul(B, C)
    U, s, Vt = svd(A)
    assert s[2] < 1e-12 * s[0] and s[3] < 1e-12 * s[0]
    P = pinv(A)
    assert _maxdiff(matmul(matmul(A, P), A), A) < 1e-10   # Penrose condition 1
    assert _maxdiff(matmul(matmul(P, A), P), P) < 1e-10   # Penrose condition 2
    # least squares: pinv of a full-column-rank matrix solves the normal equations
    D = _rand(30, 6, 3)
    y = [[v] for v in [r[0] for r in _rand(30, 1, 4)]]
    x = matmul(pinv(D), y)
    grad = matmul(transpose(D), [[a[0] - b[0]] for a, b in zip(matmul(D, x), y)])
    assert max(abs(g[0]) for g in grad) < 1e-10


def test_eigh_matches_svd():
    A = _rand(20, 7, 5)
    G = matmul(transpose(A), A)
    w, V = eigh(G)
    _, s, _ = svd(A)
    assert all(abs(a - b * b) < 1e-9 * w[0] for a, b in zip(w, s))
    VW = [[V[i][j] * w[j] for j in range(7)] for i in range(7)]
    assert _maxdiff(matmul(VW, transpose(V)), G) < 1e-9 * w[0]


def test_bad_input():
    with pytest.raises(ValueError, match="NaN"):
        svd([[1.0, float("nan")]])
    with pytest.raises(ValueError, match="square"):
        eigh([[1.0, 2.0]])
