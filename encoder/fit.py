"""Least-squares fits over the light directions of one view (PWT and PTM).

Every texel (or wavelet coefficient) of a view is sampled at the same light
directions, so its fit is ``coefficients = P @ samples`` with one small matrix
``P`` per light table -- the whole view is fitted by one ``dr.matmul``.

* :func:`polynomial_basis` -- PWT's polynomial light basis (the base of
  :mod:`encoder.pwt.bases`): graded bivariate polynomials in
  the paraboloid coordinates (u, v) = (x, y) / (1 + z), made orthonormal over
  the measured lights shell by shell (degree 0, 1, ...) with SVDs of
  :mod:`pwt_mitsuba.linalg`.  Because the basis is orthonormal and nested,
  the least-squares fit of degree d is the first ``cum[d + 1]`` coefficients
  of the max-degree fit, and dropping a coefficient costs exactly its square
  in squared error over the measured lights.  Directions for which a degree
  adds no new function (rank deficiency) are detected by the SVD and left
  out, so the fit never divides by a vanishing singular value.
* :func:`ptm_pinv` -- Malzbender's PTM: the SVD pseudo-inverse of the
  (n_lights x 6) biquadratic design matrix in the light's (x, y).

Both are cached per light-direction table.

Example
-------
>>> from pwt_mitsuba.directions import Directions
>>> b = polynomial_basis(Directions.ubo81(), 3)
>>> b.shells, b.n_basis
([1, 2, 3, 4], 10)
>>> Q = b.Q  # 81 x 10, orthonormal columns
>>> round(sum(Q[i][2] * Q[i][2] for i in range(81)), 9), abs(round(sum(Q[i][1] * Q[i][4] for i in range(81)), 9))
(1.0, 0.0)
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache

import drjit as dr

from pwt_mitsuba import compute as C
from pwt_mitsuba import linalg
from pwt_mitsuba.directions import Directions
from pwt_mitsuba.errors import BTFError
from pwt_mitsuba.kinds import monomial_exponents, monomial_rows, n_monomials, ptm_rows

__all__ = ["PolynomialBasis", "polynomial_basis", "ptm_pinv", "ptm_design", "fit_view",
           "rows_tensor"]


@dataclass(frozen=True)
class PolynomialBasis:
    """An orthonormal graded polynomial basis over one light table.

    Attributes
    ----------
    max_degree : int
    shells : list of int
        Number of basis functions of each degree (``<= d + 1``).
    T : list of rows
        ``n_monomials(max_degree) x n_basis``: basis function k is
        ``sum_t monomial_t(u, v) * T[t][k]``.
    Q : list of rows
        ``n_lights x n_basis``: the basis at the measured lights
        (orthonormal columns).
    """

    max_degree: int
    shells: list
    T: list
    Q: list

    @property
    def n_basis(self) -> int:
        return len(self.Q[0])

    @property
    def cum(self) -> list:
        """``cum[d + 1]`` = number of basis functions of degree <= d."""
        out = [0]
        for s in self.shells:
            out.append(out[-1] + s)
        return out


def rows_tensor(rows):
    """A matrix given as a list of equally long rows (Python floats) as a tensor
    ``[len(rows), len(rows[0])]``."""
    return C.tensor([x for r in rows for x in r], (len(rows), len(rows[0])))


@lru_cache(maxsize=32)
def _basis_cached(theta, phi, max_degree, rcond):
    dirs = Directions(theta, phi)
    A = monomial_rows(dirs, max_degree)
    nl = len(A)
    ex = monomial_exponents(max_degree)
    nm = n_monomials(max_degree)
    qcols = []          # orthonormal vectors over the lights
    tcols = []          # their monomial coefficients (length nm)
    shells = []
    scale = math.sqrt(nl)
    for d in range(max_degree + 1):
        idx = [t for t, (i, j) in enumerate(ex) if i + j == d]
        B = [[A[l][t] for t in idx] for l in range(nl)]               # nl x (d+1)
        G = [[0.0] * len(idx) for _ in qcols]                          # Q^T B, accumulated
        R = [row[:] for row in B]
        for _ in range(2):                                             # Gram-Schmidt, twice
            for k, qv in enumerate(qcols):
                for c in range(len(idx)):
                    g = math.fsum(qv[l] * R[l][c] for l in range(nl))
                    G[k][c] += g
                    for l in range(nl):
                        R[l][c] -= g * qv[l]
        U, s, Vt = linalg.svd(R)
        n_prev = len(qcols)
        new_q, new_t = [], []
        for j, sj in enumerate(s):
            if sj <= rcond * scale:
                continue
            vj = Vt[j]
            qv = [U[l][j] for l in range(nl)]
            t = [0.0] * nm
            for c, tc in enumerate(idx):
                t[tc] += vj[c] / sj
            for k in range(n_prev):
                gk = math.fsum(G[k][c] * vj[c] for c in range(len(idx))) / sj
                for m in range(nm):
                    t[m] -= gk * tcols[k][m]
            new_q.append(qv)
            new_t.append(t)
        qcols += new_q
        tcols += new_t
        shells.append(len(new_q))
    if not qcols:
        raise BTFError(None, "the light table supports no polynomial basis")
    # evaluate the basis through T exactly as the decoder does
    T = [[tcols[k][m] for k in range(len(tcols))] for m in range(nm)]
    Q = [[math.fsum(A[l][m] * T[m][k] for m in range(nm)) for k in range(len(tcols))]
         for l in range(nl)]
    return PolynomialBasis(max_degree, shells, T, Q)


def polynomial_basis(lights: Directions, max_degree: int, rcond: float = 1e-6) -> PolynomialBasis:
    """The orthonormal PWT polynomial basis up to ``max_degree`` for a light table (cached)."""
    if max_degree < 0:
        raise BTFError(None, f"max degree {max_degree} is negative")
    return _basis_cached(lights.theta, lights.phi, int(max_degree), float(rcond))


@lru_cache(maxsize=32)
def _ptm_cached(theta, phi):
    dirs = Directions(theta, phi)
    if len(dirs) < 6:
        raise BTFError(None, f"a PTM needs at least 6 lights, the table has {len(dirs)}")
    return rows_tensor(linalg.pinv(ptm_rows(dirs), rcond=1e-10))


def ptm_pinv(lights: Directions):
    """``[6, n_lights]`` pseudo-inverse of the PTM design matrix (cached)."""
    return _ptm_cached(lights.theta, lights.phi)


@lru_cache(maxsize=32)
def _ptm_design_cached(theta, phi):
    return rows_tensor(ptm_rows(Directions(theta, phi)))


def ptm_design(lights: Directions):
    """``[n_lights, 6]`` PTM design matrix as a tensor (cached)."""
    return _ptm_design_cached(lights.theta, lights.phi)


def fit_view(P, view):
    """Fit every texel and channel of ``view`` ``[L, H, W, 3]`` with operator ``P`` ``[K, L]``.

    Returns the coefficients ``[K, H * W * 3]`` (one ``dr.matmul``).
    """
    L = view.shape[0]
    if P.shape[1] != L:
        raise BTFError(None, f"fit operator takes {P.shape[1]} lights, the view has {L}")
    y = C.TensorXf(view.array, shape=(L, dr.width(view.array) // L))
    out = dr.matmul(P, y)
    dr.eval(out)
    return out
