"""Batched dominant eigenvectors (pwt_mitsuba.subspace) against a known spectrum."""

import math
import random

import drjit as dr
import pytest

from pwt_mitsuba.subspace import batch_top_eigvecs
from pwt_mitsuba import compute as C
from pwt_mitsuba import linalg


def _batch(n, spectra, seed):
    """Matrices Q diag(w) Q^T with random orthonormal Q; returns (tensor, list of Q)."""
    r = random.Random(seed)
    flat, qs = [], []
    for w in spectra:
        Q = linalg.orthonormalize([[r.gauss(0, 1) for _ in range(n)] for _ in range(n)])
        G = [[sum(Q[k][i] * w[k] * Q[k][j] for k in range(n)) for j in range(n)]
             for i in range(n)]
        flat += [x for row in G for x in row]
        qs.append(Q)
    return C.TensorXf(C.Float(flat), shape=(len(spectra), n, n)), qs


def test_recovers_top_eigenvectors_of_every_matrix_in_order():
    n, k = 30, 5
    spectra = [[10.0 * 0.5 ** j for j in range(n)],            # geometric decay
               [100.0 / (1 + j) ** 2 for j in range(n)],       # another, per matrix
               [3.0] + [2.0 * 0.3 ** j for j in range(n - 1)]]
    G, qs = _batch(n, spectra, 1)
    out = batch_top_eigvecs(G, k)
    assert len(out) == 3
    for V, Q, w in zip(out, qs, spectra):
        cols = [[r[c] for r in V] for c in range(k)]
        for c in range(k):
            for d in range(k):
                dot = sum(a * b for a, b in zip(cols[c], cols[d]))
                assert abs(dot - (c == d)) < 1e-9
        # nested: every prefix of t columns captures the top-t eigenvalues' energy
        for t in range(1, k + 1):
            got = sum(w[j] * sum(a * b for a, b in zip(cols[c], Q[j])) ** 2
                      for c in range(t) for j in range(n))
            assert got > sum(w[:t]) * (1 - 1e-4), (t, got, sum(w[:t]))
    # with well separated eigenvalues each column is the eigenvector itself
    cols = [[r[c] for r in out[0]] for c in range(k)]
    for c in range(k):
        assert abs(sum(a * b for a, b in zip(cols[c], qs[0][c]))) > 1 - 1e-6


def test_rank_deficient_matrices_give_zero_columns():
    n, k = 12, 6
    # rank 2 and rank 0 (all zero) matrices
    G, _ = _batch(n, [[5.0, 1.0] + [0.0] * (n - 2), [0.0] * n], 2)
    V, Z = batch_top_eigvecs(G, k)
    norms = [math.sqrt(sum(r[c] ** 2 for r in V)) for c in range(k)]
    assert norms[0] == pytest.approx(1.0, abs=1e-9) and norms[1] == pytest.approx(1.0, abs=1e-9)
    assert all(x < 1e-3 for x in norms[2:]), norms
    assert all(x == 0.0 for r in Z for x in r)


def test_not_square_is_refused():
    G = C.TensorXf(dr.zeros(C.Float, 2 * 3 * 4), shape=(2, 3, 4))
    with pytest.raises(ValueError, match="not square"):
        batch_top_eigvecs(G, 2)
