"""Kind ``pwt``: Polynomial Wavelet Trees (see ``docs/format.md``)."""

from __future__ import annotations

import lzma
import math

import drjit as dr

from .. import compute as C
from .. import limits as L
from ..errors import BTFError
from .base import (
    LZMA_FILTERS,
    OPPONENT,
    PCA_SCALE,
    Kind,
    _all_finite,
    monomial_exponents,
    monomial_rows,
    n_monomials,
)


def _colour_to_rgb(opp, n, hw):
    """[n, 3 (opponent), hw] flat -> [n, hw, 3] RGB flat."""
    p = dr.arange(C.UInt32, n * hw * 3)
    c = p % 3
    q = p // 3
    k = q // hw
    t = q - k * hw
    out = C.Float(0.0)
    for j in range(3):
        v = dr.gather(C.Float, opp, (k * 3 + j) * hw + t)
        w = dr.select(c == 0, OPPONENT[j][0], dr.select(c == 1, OPPONENT[j][1], OPPONENT[j][2]))
        out = out + w * v
    return out


class PWTKind(Kind):
    """``pwt``: wavelet packet trees of light-basis coefficient images (LZMA2 blocks);
    polynomials in paraboloid light coordinates, opponent colour, and (version 2) a
    view's tabulated principal light functions."""

    name = "pwt"

    def parse(self, h):
        from .. import wavelets
        path, hw = self.path, self.width * self.height

        def num(key, default=None):
            if key not in h and default is not None:
                return float(default)
            return L.check_number(path, key, h[key])

        self.wavelet = h["wavelet"]
        if not isinstance(self.wavelet, str):
            raise ValueError(f"wavelet must be a string, not {self.wavelet!r}")
        # before anything computes 4 ** depth or 1 << depth
        self.depth = L.check_int(path, "depth", h["depth"], 0, 30)
        self.max_degree = L.check_int(path, "max_degree", h["max_degree"], 0, 64)
        if not isinstance(h["basis"], list) or not isinstance(h["shells"], list) or \
                not isinstance(h["subband_scale"], list) or \
                not all(isinstance(r, list) for r in h["basis"]):
            raise ValueError("basis, shells and subband_scale must be lists")
        self.shells = [L.check_int(path, f"shells[{d}]", x, 0, n_monomials(d) - n_monomials(d - 1))
                       for d, x in enumerate(h["shells"])]
        self.basis = [[L.check_number(path, f"basis[{t}][{k}]", x) for k, x in enumerate(r)]
                      for t, r in enumerate(h["basis"])]
        self.step = num("step")
        self.subband_scale = [L.check_number(path, f"subband_scale[{s}]", x)
                              for s, x in enumerate(h["subband_scale"])]
        self.bits = L.check_int(path, "bits", h["bits"], 1, 32)
        self.n_basis = sum(self.shells)
        pmax = min(255, self.n_lights)
        self.pca_max = L.check_int(path, "pca_max", h.get("pca_max", 0), 0, pmax) \
            if self.version >= 2 else 0
        self.pca_scale = num("pca_scale", PCA_SCALE)
        if not (math.isfinite(self.pca_scale) and self.pca_scale > 0):
            raise ValueError(f"pca_scale {self.pca_scale} is not positive")
        if not math.isfinite(self.step):
            raise ValueError(f"step {self.step} is not finite")
        self.n_funcs = self.n_basis + self.pca_max
        wavelets.check_shape(self.height, self.width, self.depth)
        ns = 4 ** self.depth
        if len(self.subband_scale) != ns:
            raise ValueError(f"{len(self.subband_scale)} subband scales for {ns} subbands")
        if len(self.shells) != self.max_degree + 1:
            raise ValueError("shells do not match max_degree")
        if len(self.basis) != n_monomials(self.max_degree) or \
                any(len(r) != self.n_basis for r in self.basis):
            raise ValueError("basis matrix does not match max_degree and shells")
        what = f"{self.n_funcs} x 3 coefficient images of {hw} texels"
        L.check_elements(path, what, self.n_funcs * 3 * hw)
        L.check_alloc(path, what + " (float32)", self.n_funcs * 3 * hw * 4)
        self.cum = [0]
        for s in self.shells:
            self.cum.append(self.cum[-1] + s)
        # the largest payload a view block may decompress to (every band stored)
        self.max_payload = (2 * 3 * ns + 1 + 2 * self.pca_max * self.n_lights
                            + (self.bits + 7) // 8 * self.n_funcs * 3 * hw)
        self.render_wavelet = self.wavelet
        self.exponents = monomial_exponents(self.max_degree)

    def check_block(self, i, blob):
        return L.lzma_bounded(self.path, f"view {i} block", blob, self.max_payload,
                              format=lzma.FORMAT_RAW, filters=LZMA_FILTERS)

    def poly_rows(self, dirs):
        A = monomial_rows(dirs, self.max_degree)
        T = self.basis
        return [[math.fsum(a[t] * T[t][k] for t in range(len(a)))
                 for k in range(self.n_basis)] for a in A]

    def light_rows(self, f, dirs, view, tables):
        rows = f._poly_rows(dirs)
        if view is not None and self.pca_max:
            k, funcs = tables if tables is not None else f.pca_functions(view)
            extra = f._table_rows(dirs, k, funcs, self.pca_max)
            rows = [a + b for a, b in zip(rows, extra)]
        return rows

    def eval_view(self, f, i, blob, lights):
        c = f._pwt_coefficients(i, blob)
        hw = self.height * self.width
        _, _, k, funcs, _ = f._pwt_tables(i, blob)
        Q = f.light_matrix(lights, i, _tables=(k, funcs))               # [n, n_funcs]
        flat = C.TensorXf(c.array, shape=(self.n_funcs, 3 * hw))
        y = dr.matmul(Q, flat)                                          # [n, 3*hw] opponent
        rgb = _colour_to_rgb(y.array, len(lights), hw)
        return C.TensorXf(rgb, shape=(len(lights), self.height, self.width, 3))

    def n_basis_planes(self):
        return self.n_funcs, 3

    def view_planes(self, f, i):
        c = f.coefficients(i)                                           # [nb, 3, H, W]
        return C.TensorXf(c.array, shape=(3 * self.n_funcs, self.height, self.width))

    def tabulated_functions(self, f, i):
        """The view's principal light functions, padded with zeros to ``pca_max``."""
        if not self.pca_max:
            return 0, []
        k, funcs = f.pca_functions(i)
        K, nl = self.pca_max, self.n_lights
        return K, [funcs[t * nl + l] if t < k else 0.0 for l in range(nl) for t in range(K)]

    def summary_fields(self, version):
        return {"wavelet": self.wavelet, "depth": self.depth, "max_degree": self.max_degree,
                "bits": self.bits, "pca_max": self.pca_max, "format_version": version}

    def check_render(self, path):
        flat = [float(c) for row in self.basis for c in row]
        if flat and not _all_finite(C.Float(flat)):
            raise BTFError(path, "the light basis (orthonormalisation "
                                 "matrix) has non-finite (NaN/Inf) entries")

    def nonzero_planes(self, f, i):
        return f.nonzero_planes(i)                      # from the quantised bands, cheap

    def render_basis(self, u, v):
        """The polynomials ``monomials(u, v) @ T`` (zero entries of T skipped)."""
        import mitsuba as mi
        powu, powv = [mi.Float(1.0)], [mi.Float(1.0)]
        dmax = max(i + j for i, j in self.exponents)
        for _ in range(dmax):
            powu.append(powu[-1] * u)
            powv.append(powv[-1] * v)
        mono = [powu[i] * powv[j] for i, j in self.exponents]
        out = []
        for k in range(self.n_basis):
            acc = mi.Float(0.0)
            for t, m in enumerate(mono):
                c = self.basis[t][k]
                if c != 0.0:
                    acc = dr.fma(m, c, acc)
            out.append(acc)
        return out

    def to_rgb(self, acc):
        return [OPPONENT[0][ch] * acc[0] + OPPONENT[1][ch] * acc[1]
                + OPPONENT[2][ch] * acc[2] for ch in range(3)]
