"""``sampling="btf"`` at a lookup: :class:`LightSampler`.

Directions drawn from the captured reflectance (:mod:`pwt_mitsuba.sampling`'s
table, the three views' distributions mixed with their barycentric weights, plus a
cosine-weighted fraction that keeps every direction reachable).  Everything here
must be called after ``mi.set_variant``.
"""

from __future__ import annotations

import math
from array import array

import drjit as dr
import mitsuba as mi

from .. import compute as C
from .choice import choose
from .gather import gather_f, gather_u, jit
from .packets import WordParts

__all__ = ["LightSampler", "alias_tables"]

#: a sample's position stays this far inside the unit square (float32 resolves it at 1)
_INSIDE = 2.0 ** -20


class LightSampler:
    """``sampling="btf"``: light directions drawn from a :class:`~pwt_mitsuba.sampling.SamplingTable`.

    Per view a piecewise-constant density q over the unit square's cells
    (:meth:`~pwt_mitsuba.sampling.SamplingTable.distribution`), mapped onto the
    hemisphere by ``square_to_cosine_hemisphere`` (q cos(theta) / pi per
    steradian; a Lambertian BTF has a constant q).  A lookup at view corners
    ``(v_k, a_k)`` samples

        p(wo) = cos(theta_o) / pi (c + (1 - c) sum_k a_k q_{v_k}(wo)),

    ``c`` = ``sampling_cosine``: ``sample1 < c`` draws the cosine-weighted
    direction; otherwise ``sample1`` rescaled picks a view by its weight and
    ``sample2.x`` that view's cell from its *alias table* (Walker / Vose: one cell
    index and one probability-alias pair read, whatever the grid's size), whose
    left-over fraction and ``sample2.y`` place the point uniformly in the cell.
    :meth:`pdf` is that mixture's exact density (three table reads).  With
    ``filter_type`` ``stochastic`` the BSDFs pass one view corner ``((v, v, v),
    (1, 0, 0))``, the view the value reads (its choice depends on the lookup's site
    only, so ``sample`` and ``pdf`` of one path vertex agree): the density is then
    that view's, one table read.  Both BSDFs build the sampler from the same table
    with this code, so for the same lookup they sample the same directions.
    """

    def __init__(self, table, light_map, cosine_included: bool, cosine_fraction: float):
        d = table.distribution(light_map, cosine_included)
        self.res = int(d["res"])
        if self.res & (self.res - 1):
            raise ValueError(f"the sampling grid's side {self.res} must be a power of 2")
        self.steps = [1 << k for k in range(self.res.bit_length() - 2, -1, -1)]
        prob, alias = alias_tables(C.to_numpy(d["pdf"]).tolist(), self.res * self.res)
        # the compute backend's arrays become the variant's (for scalar variants compact
        # host arrays, indexed like the lists gather_f reads)
        if jit():
            self.pdf_t = mi.Float(C.to_numpy(d["pdf"]))
            # a cell's probability (float32 bits) and alias side by side: one packet read
            n = len(prob)
            words = dr.zeros(mi.UInt32, 2 * n)
            idx = dr.arange(mi.UInt32, n)
            dr.scatter(words, dr.reinterpret_array(mi.UInt32, mi.Float(prob)), 2 * idx)
            dr.scatter(words, mi.UInt32(alias), 2 * idx + 1)
            self.alias_rec = WordParts(words, n, 2)
        else:
            self.pdf_t = array("f", C.to_numpy(d["pdf"]).tobytes())
            self.prob, self.alias = array("f", prob), array("I", alias)
        self.c = float(cosine_fraction)

    def _cell(self, st):
        r = self.res
        i = mi.UInt32(dr.clip(mi.Int32(dr.floor(st.x * r)), 0, r - 1))
        j = mi.UInt32(dr.clip(mi.Int32(dr.floor(st.y * r)), 0, r - 1))
        return j * r + i

    def pdf(self, views, wo, active=True):
        """Density of :meth:`sample` at local ``wo`` (upper hemisphere) for view corners
        ``views`` = ``((i0, i1, i2), (a0, a1, a2))`` (a single view: ``a1 = a2 = 0``
        given as Python zeros reads one table entry)."""
        return self._density(views, self._cell(mi.warp.cosine_hemisphere_to_square(wo)),
                             wo, active)

    def _density(self, views, cell, wo, active):
        """:meth:`pdf` at ``wo`` whose grid cell is ``cell``."""
        (v0, v1, v2), (a0, a1, a2) = views
        g = self.res * self.res
        mix = a0 * gather_f(self.pdf_t, v0 * g + cell)
        if not (isinstance(a1, (int, float)) and a1 == 0 and isinstance(a2, (int, float))
                and a2 == 0):
            mix = mix + a1 * gather_f(self.pdf_t, v1 * g + cell) + \
                a2 * gather_f(self.pdf_t, v2 * g + cell)
        cos = dr.maximum(wo.z, 0.0) * dr.inv_pi
        return dr.select(active & (wo.z > 0), cos * (self.c + (1.0 - self.c) * mix), 0.0)

    def sample(self, views, sample1, sample2, active=True):
        """A local direction in the upper hemisphere and its density :meth:`pdf`.

        The density is read at the cell of the point the direction is mapped from
        (the alias table's cell, or the cosine-weighted sample's), not found again by
        inverting the map: one inverse mapping and its table read fewer."""
        (v0, v1, v2), (a0, a1, a2) = views
        use_cos = sample1 < self.c
        s = dr.clip((sample1 - self.c) / (1.0 - self.c), 0.0, 1.0) if self.c < 1.0 else sample1
        view = choose((v0, v1, v2), (a0, a1, a2), s)
        r = self.res
        g = r * r
        # the alias table: a cell index and its fraction, then the cell or its alias
        x = sample2.x * g
        k = dr.clip(dr.floor(x), 0, g - 1)
        f = x - k
        if jit():
            k = mi.UInt32(k)
            rec = self.alias_rec.read(view * g + k, lambda w: True, active)
            p, alias = dr.reinterpret_array(mi.Float, rec[0]), rec[1]
        else:
            k = int(k)
            p, alias = gather_f(self.prob, view * g + k), gather_u(self.alias, view * g + k)
        take = f < p
        cell = dr.select(take, k, alias)
        f = dr.select(take, f / dr.maximum(p, 1e-30), (f - p) / dr.maximum(1.0 - p, 1e-30))
        f = dr.clip(f, 0.0, 0.99999994)
        i = cell % r
        j = cell // r
        # strictly inside the square: its border maps to the horizon (cos = 0, density 0),
        # and sample2.x = 0.5 puts f exactly at 0 (the left edge of column 0's cells)
        st = dr.clip(mi.Point2f((mi.Float(i) + f) * (1.0 / r),
                                (mi.Float(j) + sample2.y) * (1.0 / r)), _INSIDE, 1.0 - _INSIDE)
        st = dr.select(use_cos, sample2, st)
        wo = mi.warp.square_to_cosine_hemisphere(st)
        # the cell of st itself (rounding may have put (i + f) / r in the next cell)
        return wo, self._density(views, self._cell(st), wo, active)


def alias_tables(pdf, n: int) -> tuple:
    """Walker's alias tables (Vose's construction) of every block of ``n`` cells of the
    flat density list ``pdf`` (one block per view, mean 1): ``(prob, alias)`` flat lists,
    so that cell ``k`` taken with probability ``prob[k]``, else ``alias[k]``, after a
    uniform cell index, draws cell ``m`` with probability ``pdf[m] / n``.

    >>> prob, alias = alias_tables([2.0, 1.0, 1.0, 0.0], 4)
    >>> got = [0.0] * 4
    >>> for k in range(4):
    ...     got[k] += prob[k] / 4
    ...     got[alias[k]] += (1 - prob[k]) / 4
    >>> got
    [0.5, 0.25, 0.25, 0.0]
    """
    prob, alias = [0.0] * len(pdf), [i % n for i in range(len(pdf))]
    for b in range(0, len(pdf), n):
        tot = math.fsum(pdf[b:b + n])
        scaled = [x * n / tot if tot > 0 else 1.0 for x in pdf[b:b + n]]
        small = [i for i, x in enumerate(scaled) if x < 1.0]
        large = [i for i, x in enumerate(scaled) if x >= 1.0]
        while small and large:
            lo, hi = small.pop(), large.pop()
            prob[b + lo], alias[b + lo] = scaled[lo], hi
            scaled[hi] = (scaled[hi] + scaled[lo]) - 1.0
            (small if scaled[hi] < 1.0 else large).append(hi)
        for i in large + small:                  # what is left is 1 up to rounding
            prob[b + i], alias[b + i] = 1.0, i
    return prob, alias
