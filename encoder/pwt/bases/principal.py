"""The principal light functions: each view's own tabulated light basis.

The top-``K`` eigenvectors of a view's light Gram matrix ``Y Y^T`` (all
texels and channels; ``--pca-components`` K), found for a batch of views at
once (:func:`pwt_mitsuba.subspace.batch_top_eigvecs`), stored in the view's block
as int16 tables and made orthonormal exactly as the decoder does
(:func:`pwt_mitsuba.kinds.tabulated_basis`).  A band group's choice is a
count ``t`` (0: none) of the view's first functions; a view stores the most
any of its groups uses, each function costing :data:`BASIS_VALUE_BYTES` per
light.  "PCA" in the flags and the header (``pca_max``) is this basis; the
per-view PCA *baseline* is :mod:`encoder.pca`.

>>> from pwt_mitsuba.btf import FunctionBTF
>>> from pwt_mitsuba.directions import Directions
>>> b = FunctionBTF(lambda i: None, Directions.ubo81(), Directions.ubo81(), 8, 8)
>>> p = PrincipalFunctions(b, 3, selected=True)
>>> p.candidates(), p.histogram_key(2), p.values_per_function
([(1, 1), (2, 2), (3, 3)], 'pca2', 81)
"""

from __future__ import annotations

import math

import drjit as dr

from pwt_mitsuba import compute as C
from pwt_mitsuba.btf import BTF
from pwt_mitsuba.errors import BTFError
from pwt_mitsuba.kinds import PCA_SCALE, quantise_functions, tabulated_basis

from ...ptm import ptm_rgb_bytes
from pwt_mitsuba.subspace import batch_top_eigvecs
from .base import LightBasis

__all__ = ["PrincipalFunctions", "DEFAULT_PCA_COMPONENTS", "BASIS_VALUE_BYTES",
           "default_pca_components"]

#: principal light functions a view may store by default (--pca-components) when the
#: encoder is not told the budget; :func:`default_pca_components` scales it with the budget
DEFAULT_PCA_COMPONENTS = 8
#: estimated LZMA bytes per stored int16 principal function value
BASIS_VALUE_BYTES = 1.6
#: ``--coder range``: the header's ``pca_scale`` (the encoder then stores each function at
#: its own scale, :func:`function_scales`)
RANGE_FUNCTION_SCALE = 2047.0
#: ``--coder range``: the allocation's estimate of the bytes of a stored function value
#: (range coded, ``range-laplace-v2``: measured 0.54-0.59 on corduroy and leather at 32^2
#: with :func:`function_scales`; the size search's kappa calibrates it with the rest)
RANGE_VALUE_BYTES = 0.6
#: the coarsest stored scale of a principal function (:func:`function_scales`)
MIN_FUNCTION_SCALE = 31.0
#: ``--coder range``: the share of a view's truncation energy its functions' rounding
#: may add (:func:`function_scales`)
RANGE_FUNCTION_SHARE = 0.01


def function_scales(G, vecs, share: float) -> list:
    """Per view, the stored scale of each principal function, chosen by rate-distortion.

    Rounding function ``k`` (unit norm over ``L`` lights) with step ``s`` moves the
    view's reconstruction by about ``lambda_k L s^2 / 12`` of squared error, where
    ``lambda_k = v_k^T G v_k`` is the energy of its coefficients; its ``L`` values cost
    ``L log2(1 / s)`` bits.  The split of a distortion over the functions that costs the
    fewest bits gives each the same share, so with the view's truncation energy ``R``
    (what the ``K`` functions leave, ``trace G - sum lambda``: the floor no coefficient
    budget removes) each function gets ``share R / K``:
    ``scale = 1 / s = sqrt(K L lambda_k / (12 share R))``, clamped to
    [:data:`MIN_FUNCTION_SCALE`, 32767].  Strong functions get finer steps than the
    fixed 12 bits, weak ones coarser: the decoder normalises each function, so the
    scales need not be stored.

    ``G``: the views' Gram matrices ``[c, L, L]``; ``vecs``: per view ``L`` rows of ``K``
    entries (:func:`pwt_mitsuba.subspace.batch_top_eigvecs`).  Returns ``c`` lists of
    ``K`` floats.
    """
    c, L, _ = G.shape
    K = len(vecs[0][0]) if c and L else 0
    if not K:
        return [[] for _ in range(c)]
    F64, T64 = C._mod.Float64, C._mod.TensorXf64
    V = T64(F64([x for v in vecs for row in v for x in row]), shape=(c, L, K))
    G64 = T64(F64(G.array), shape=(c, L, L))
    prod = (V * dr.matmul(G64, V)).array                  # [c, L, K]
    j = dr.arange(C.UInt32, c * K * L)                       # (b, k, l) order
    b, r = j // (K * L), j % (K * L)
    lam = C.block_sum(dr.gather(F64, prod, (b * L + r % L) * K + r // L), L)
    i = dr.arange(C.UInt32, c * L)
    tr = C.block_sum(dr.gather(F64, G64.array, i * L + i % L), L)
    lam, tr = C.to_numpy(lam, "float64").tolist(), C.to_numpy(tr, "float64").tolist()
    out = []
    for v in range(c):
        lv = [max(x, 0.0) for x in lam[v * K:(v + 1) * K]]
        rest = max(tr[v] - sum(lv), 1e-12 * max(tr[v], 1e-30))
        out.append([min(32767.0, max(MIN_FUNCTION_SCALE,
                                     math.sqrt(K * L * x / (12.0 * share * rest))))
                    for x in lv])
    return out


def default_pca_components(btf: BTF, target) -> int:
    """Default ``--pca-components``: the most principal functions a view may store.

    More functions lower the fit floor (the error no budget gets below) but
    cost encoding time, and pay only when the budget can afford their
    coefficients.  So the default grows with the budget: ``round(32 * R)``
    clamped to [8, 16] for a budget of ``R`` times the PTM-RGB bytes (8 at
    the default 25 %, 16 from 50 %), and 16 for quality targets; above 8 only
    with at least 5 lights per function (small light sets keep
    ``min(8, n_lights - 1)``).  (Measured on the built-in corduroy at 50 %: 8
    functions +2.9 dB over PTM-RGB, 16 functions +3.1 dB.)

    >>> from pwt_mitsuba.btf import FunctionBTF
    >>> from pwt_mitsuba.directions import Directions
    >>> from encoder.pwt.options import Target
    >>> d = Directions.from_rings(((0.0, 1, 0.0), (30.0, 6, 0.0), (60.0, 8, 0.0)))
    >>> b = FunctionBTF(lambda i: None, d, d, 8, 8)
    >>> [default_pca_components(b, Target("ratio", r)) for r in (0.1, 0.25, 0.375, 0.5)]
    [8, 8, 8, 8]
    >>> b = FunctionBTF(lambda i: None, Directions.ubo81(), Directions.ubo81(), 8, 8)
    >>> [default_pca_components(b, Target(k, v)) for k, v in (("ratio", 0.25), ("ratio", 0.375),
    ...                                                      ("ratio", 0.5), ("psnr", 40))]
    [8, 12, 16, 16]
    """
    if target.kind == "ratio":
        r = target.value
    elif target.kind == "size":
        r = target.value / ptm_rgb_bytes(btf)
    else:
        r = 1.0
    base = max(1, min(DEFAULT_PCA_COMPONENTS, btf.n_lights - 1))
    k = min(16, max(DEFAULT_PCA_COMPONENTS, int(round(32.0 * r))))
    return max(base, min(k, btf.n_lights // 5))


class PrincipalFunctions(LightBasis):
    """Up to ``size`` principal light functions per view (``--pca-components``)."""

    name = "pca"
    label = "principal functions"
    count_label = "principal functions"
    option = "pca_components"
    flag = "--pca-components"
    cli_type = int
    cli_help = ("most principal light functions a view stores (--basis pca/auto; "
                "default: round(32 R) in [8, 16] for a budget of R x PTM-RGB, "
                "16 for quality targets, at most lights / 5 beyond 8)")
    caps_key = "pca_per_channel"
    none = 0
    tabulated = True
    value_bytes = BASIS_VALUE_BYTES
    function_scale = PCA_SCALE
    precision = 0.0            # > 0: each function's scale by function_scales(share)

    @classmethod
    def plan(cls, btf, value, target, selected: bool) -> tuple:
        """Unset: :func:`default_pca_components` of the target."""
        if value is None and selected:
            value = default_pca_components(btf, target)
        return value, {}

    @classmethod
    def resolve(cls, btf, value, selected: bool) -> int:
        k_max = min(64, btf.n_lights - 1)
        if value is None:                  # default: 8, or fewer for small light sets
            value = max(1, min(DEFAULT_PCA_COMPONENTS, k_max))
        if selected and not 1 <= int(value) <= k_max:
            raise BTFError(btf.path, f"--pca-components {value} is out of range [1, {k_max}]")
        return int(value) if selected else 0

    @classmethod
    def options_from_header(cls, header: dict) -> dict:
        return {"pca_components": max(int(header.get("pca_max", 0)), 1)}

    @property
    def n_stored(self) -> int:
        return self.size

    def candidates(self) -> list:
        return [(t, t) for t in range(1, self.size + 1)]

    def n_kept(self, choice: int) -> int:
        return choice

    def kept_count(self, choices):
        return choices

    def histogram_key(self, choice: int) -> str:
        return f"pca{choice}"

    def batch_functions(self, ys) -> tuple:
        """The functions of a batch of views: top eigenvectors of each view's Gram
        matrix, quantised as stored, then orthonormal as the decoder makes them."""
        L, K = ys[0].shape[0], self.size
        F64, T64 = C._mod.Float64, C._mod.TensorXf64
        grams = []
        for y in ys:
            Y = C.TensorXf(y.array, shape=(L, dr.width(y.array) // L))
            grams.append(dr.matmul(Y, Y, Bt=True).array)
        c = len(ys)
        G = C.TensorXf(grams[0] if c == 1 else dr.concat(grams), shape=(c, L, L))
        stored_all, flat = [], []
        vecs_all = batch_top_eigvecs(G, K)
        scales = (function_scales(G, vecs_all, self.precision) if self.precision
                  else [[self.function_scale] * K] * c)
        for vecs, sc in zip(vecs_all, scales):
            stored = quantise_functions([[r[j] for r in vecs] for j in range(K)], sc)
            funcs = tabulated_basis(stored, self.function_scale)        # orthonormal, K x L
            stored_all.append(stored)
            flat += [funcs[j][l] for l in range(L) for j in range(K)]
        return T64(F64(flat), shape=(c, L, K)), stored_all

    @property
    def group_table_bytes(self) -> float:
        return 0.1 if self.size else 0.0      # the count table (degree table: 0.25)

    @property
    def values_per_function(self) -> int:
        return self.btf.n_lights

    def header_fields(self) -> dict:
        return {"pca_max": self.size, "pca_scale": self.function_scale}

    def use_coder(self, coder: str) -> None:
        """The stored functions' scale and their estimated bytes for ``coder``."""
        if coder == "range":
            self.function_scale, self.value_bytes = RANGE_FUNCTION_SCALE, RANGE_VALUE_BYTES
            self.precision = RANGE_FUNCTION_SHARE

    def payload_fields(self, choices: list, tables: list) -> dict:
        return {"pca": choices, "functions": tables}

    def size_text(self) -> str:
        return f"{self.size} principal light functions"
