"""``sampling="btf"`` at a lookup: :class:`LightSampler`.

Directions drawn from the captured reflectance (:mod:`pwt_mitsuba.sampling`'s
table, the three views' distributions mixed with their barycentric weights, plus a
cosine-weighted fraction that keeps every direction reachable).  Everything here
must be called after ``mi.set_variant``.
"""

from __future__ import annotations

from array import array

import drjit as dr
import mitsuba as mi

from .. import compute as C
from .choice import choose
from .gather import gather_f, jit

__all__ = ["LightSampler"]


class LightSampler:
    """``sampling="btf"``: light directions drawn from a :class:`~pwt_mitsuba.sampling.SamplingTable`.

    Per view a piecewise-constant density q over the unit square's cells
    (:meth:`~pwt_mitsuba.sampling.SamplingTable.distribution`), mapped onto the
    hemisphere by ``square_to_cosine_hemisphere`` (q cos(theta) / pi per
    steradian; a Lambertian BTF has a constant q).  A lookup at view corners
    ``(v_k, a_k)`` samples

        p(wo) = cos(theta_o) / pi (c + (1 - c) sum_k a_k q_{v_k}(wo)),

    ``c`` = ``sampling_cosine``: ``sample1 < c`` draws the cosine-weighted
    direction; otherwise ``sample1`` rescaled picks a view by its weight, and
    ``sample2`` picks that view's row (t) and cell (s) by binary searches of the
    cumulative tables (``log2(res)`` steps each) and a uniform point in the cell.
    :meth:`pdf` is that mixture's exact density (three table reads).  Both BSDFs
    build it from the same table with this code, so for the same lookup they
    sample the same directions.
    """

    def __init__(self, table, light_map, cosine_included: bool, cosine_fraction: float):
        d = table.distribution(light_map, cosine_included)
        self.res = int(d["res"])
        if self.res & (self.res - 1):
            raise ValueError(f"the sampling grid's side {self.res} must be a power of 2")
        self.steps = [1 << k for k in range(self.res.bit_length() - 2, -1, -1)]
        # the compute backend's arrays become the variant's (for scalar variants compact
        # host arrays of float32, indexed like the lists gather_f reads)
        self.pdf_t, self.rows, self.cols = (
            mi.Float(C.to_numpy(d[k])) if jit() else array("f", C.to_numpy(d[k]).tobytes())
            for k in ("pdf", "rows", "cols"))
        self.c = float(cosine_fraction)

    def _cell(self, st):
        r = self.res
        i = mi.UInt32(dr.clip(mi.Int32(dr.floor(st.x * r)), 0, r - 1))
        j = mi.UInt32(dr.clip(mi.Int32(dr.floor(st.y * r)), 0, r - 1))
        return j * r + i

    def pdf(self, views, wo, active=True):
        """Density of :meth:`sample` at local ``wo`` (upper hemisphere) for view corners
        ``views`` = ``((i0, i1, i2), (a0, a1, a2))``."""
        (v0, v1, v2), (a0, a1, a2) = views
        cell = self._cell(mi.warp.cosine_hemisphere_to_square(wo))
        g = self.res * self.res
        mix = (a0 * gather_f(self.pdf_t, v0 * g + cell) + a1 * gather_f(self.pdf_t, v1 * g + cell)
               + a2 * gather_f(self.pdf_t, v2 * g + cell))
        cos = dr.maximum(wo.z, 0.0) * dr.inv_pi
        return dr.select(active & (wo.z > 0), cos * (self.c + (1.0 - self.c) * mix), 0.0)

    def _search(self, table, base, u):
        """Index ``k`` in ``[0, res)`` with ``table[base + k - 1] <= u < table[base + k]``
        (a cumulative distribution ending at 1), and ``u`` rescaled into that entry."""
        lo = mi.UInt32(0) if jit() else 0
        for step in self.steps:
            below = gather_f(table, base + lo + (step - 1)) <= u
            lo = dr.select(below, lo + step, lo)
        k = dr.minimum(lo, self.res - 1)
        hi = gather_f(table, base + k)
        prev = dr.select(k > 0, gather_f(table, base + dr.maximum(k, 1) - 1), 0.0)
        f = dr.clip((u - prev) / dr.maximum(hi - prev, 1e-30), 0.0, 0.99999994)
        return k, f

    def sample(self, views, sample1, sample2, active=True):
        """A local direction in the upper hemisphere and its density :meth:`pdf`."""
        (v0, v1, v2), (a0, a1, a2) = views
        use_cos = sample1 < self.c
        s = dr.clip((sample1 - self.c) / (1.0 - self.c), 0.0, 1.0) if self.c < 1.0 else sample1
        view = choose((v0, v1, v2), (a0, a1, a2), s)
        r = self.res
        j, fy = self._search(self.rows, view * r, sample2.y)
        i, fx = self._search(self.cols, (view * r + j) * r, sample2.x)
        st = mi.Point2f((mi.Float(i) + fx) * (1.0 / r), (mi.Float(j) + fy) * (1.0 / r))
        wo = mi.warp.square_to_cosine_hemisphere(dr.select(use_cos, sample2, st))
        return wo, self.pdf(views, wo, active)
