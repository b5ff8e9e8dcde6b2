"""The state of one encoding: options, band layout, store, analysis and rate model.

:class:`PWTEncoder` ties the stages together for :func:`encoder.pwt.encode_pwt`:
:meth:`~PWTEncoder.analyse` (phase 1, :mod:`encoder.pwt.analysis`), then the
rate control's queries -- :meth:`~PWTEncoder.estimate` (the rate model and
the allocation), :meth:`~PWTEncoder.limit_planes`,
:meth:`~PWTEncoder.encode_all` (the bitstream) -- and
:meth:`~PWTEncoder.subset`, an encoder that sees only some views (the rate
control's sample).  Views are processed in chunks of ``views_per_chunk``
views whose coefficients are concatenated, so rate control runs a handful of
kernels per step, not a handful per view.
"""

from __future__ import annotations

import copy
import dataclasses
import math
from dataclasses import dataclass

import drjit as dr

from pwt_mitsuba import compute as C
from pwt_mitsuba import wavelets
from pwt_mitsuba.btf import BTF
from pwt_mitsuba.principal import DEFAULT_RANK
from pwt_mitsuba.sampling import light_table

from .allocation import Allocation, PlaneLimit, choose, limit_planes
from .analysis import analyse
from .bases import BASES, selected
from .bitstream import Encoded, encode_all, header, header_size
from .layout import CHUNK_ELEMENTS, BandLayout, chunk_ranges
from .options import DEFAULT_CODER, resolve_options
from .ratemodel import RANGE_DEAD_ZONE, RateModel
from .store import CoefficientStore, take_blocks

__all__ = ["PWTEncoder", "Estimate", "MEASURE"]

#: :class:`PWTEncoder`'s ``sampling`` default: measure the light-sampling table of the input
MEASURE = object()


@dataclass(frozen=True)
class Estimate:
    """The rate model's total distortion and file bytes at one step."""

    distortion: float
    bytes: float


class PWTEncoder:
    """Streaming PWT encoder of one BTF (see the module docstring).

    Options as :func:`encoder.pwt.encode_pwt`'s (checked by
    :func:`encoder.pwt.options.resolve_options`; ``sizes``: each light basis's
    size option, ``max_degree`` and ``pca_components``).  ``sampling``: the
    light-sampling table the header stores (:data:`MEASURE`, the default: measured from
    ``btf`` here; ``None``: none yet, e.g. measured by the workers of a distributed
    encode, :mod:`encoder.batch.single`).
    """

    def __init__(self, btf: BTF, *, wavelet="cdf97", depth=None, bits=16, basis="auto",
                 coder=DEFAULT_CODER, spill_bytes=1 << 30, progress=True, sampling=MEASURE,
                 **sizes):
        options = resolve_options(btf, wavelet=wavelet, depth=depth, bits=bits, basis=basis,
                                  coder=coder, spill_bytes=spill_bytes, progress=progress,
                                  **sizes)
        self.btf = btf
        self.options = options
        self.wavelet = options.wavelet
        self.depth = options.depth
        self.bits = options.bits
        self.coder = options.coder
        #: the quantiser's dead zone (:func:`encoder.pwt.ratemodel.round_to_steps`): the
        #: range coder's models pay for it, LZMA's byte planes hardly
        self.dead_zone = RANGE_DEAD_ZONE if self.coder == "range" else 0.0
        self.basis_mode = options.basis_mode
        self.progress = options.progress
        self.spill_bytes = options.spill_bytes
        #: the light bases of this encoding, by name in registry order (absent ones: size 0)
        self.bases = {name: cls(btf, options.sizes[name], selected(self.basis_mode, name))
                      for name, cls in BASES.items()}
        for b in self.bases.values():
            b.use_coder(self.coder)
        self.base = next(iter(self.bases.values()))
        self.layout = BandLayout(n_base=self.base.n_stored,
                                 n_tabulated=tuple(b.n_stored for b in self.bases.values()
                                                   if b.tabulated),
                                 n_subbands=4 ** self.depth,
                                 subband_height=btf.height >> self.depth,
                                 subband_width=btf.width >> self.depth,
                                 # the base's functions kept by each choice c, at c + 1
                                 # (the file's degree tables: poly_cum[d + 1])
                                 poly_cum=tuple(self.base.n_kept(c) for c in
                                                range(self.base.none, self.base.size + 1)))
        self.n_model_views = btf.n_views        # views the rate model sees (a subset: fewer)
        self.views_per_chunk = max(1, min(btf.n_views,
                                          CHUNK_ELEMENTS // self.layout.view_elements))
        self.chunks = chunk_ranges(btf.n_views, self.views_per_chunk)
        self.synthesis_weights = wavelets.synthesis_weights(self.wavelet, self.depth)
        # quantiser step multiplier per subband: the pixel-domain error is uniform
        self.step_multipliers = [1.0 / math.sqrt(w) for w in self.synthesis_weights]
        self.step_multipliers_array = C.Float(self.step_multipliers)
        self.synthesis_weights_array = C.Float(self.synthesis_weights)
        self.timings = {}
        # the light-sampling table of the raw data, stored in the header (sampling="btf")
        self.sampling = light_table(btf, progress=progress) if sampling is MEASURE else sampling
        #: the header's render rank (the default until :func:`encoder.render_plan.plan_render`
        #: chooses it for the written file; the header's size does not depend on it)
        self.render_rank = DEFAULT_RANK
        #: the header's principal subspace (:func:`pwt_mitsuba.principal.encode_rotation`),
        #: when the render plan stores it; the rate control's reserve is its room
        self.render_rotation = None
        self.header_bytes = header_size(self)
        self.store = None
        self.analysis = None
        self.rate_model = None

    @property
    def n_planes(self) -> int:
        """Coefficient planes of the file's plane layout (light functions of every basis
        x colour channels): the rows of the header's principal subspace."""
        lay = self.layout
        return 3 * (lay.n_base + sum(lay.n_tabulated))

    def drop_sampling_table(self):
        """Leave the sampling table out of the header (a budget too small for it)."""
        self.sampling = None
        self.header_bytes = header_size(self)

    # -- phase 1 ----------------------------------------------------------------------
    def analyse(self):
        """Read, fit, transform and measure every view (:func:`encoder.pwt.analysis.analyse`)."""
        self.analysis, self.store = analyse(self)
        self.rate_model = self._rate_model()

    def _rate_model(self):
        return RateModel(self.layout, self.store, self.chunks, self.step_multipliers_array,
                         self.analysis.band_energy, self.analysis.max_scaled_coefficient,
                         self.dead_zone)

    @property
    def n_stat_passes(self) -> int:
        """Passes over all coefficients by the rate model so far."""
        return self.rate_model.n_stat_passes if self.rate_model is not None else 0

    # -- phase 2: queries of the rate control -------------------------------------------
    def choose(self, delta, kappa=1.0, caps=None) -> Allocation:
        """The rate-distortion choice at step ``delta`` (:func:`encoder.pwt.allocation.choose`)."""
        return choose(self, delta, self.rate_model.stats(delta), kappa, caps)

    def estimate(self, delta, kappa=1.0, caps=None) -> Estimate:
        """Total distortion and file bytes estimated at step ``delta``."""
        a = self.choose(delta, kappa, caps)
        return Estimate(a.distortion, a.bytes + self.header_bytes)

    def planes_of(self, caps) -> int:
        """Coefficient planes the ``pwt`` BSDF stores at most under per-channel ``caps``
        (one per kept light function and channel)."""
        return sum(b.n_kept(c) for b, cs in zip(self.bases.values(), caps.per_basis)
                   for c in cs)

    def limit_planes(self, delta, max_planes, kappa=1.0) -> PlaneLimit:
        """Caps for at most ``max_planes`` planes (:func:`encoder.pwt.allocation.limit_planes`)."""
        return limit_planes(self, delta, max_planes, kappa)

    def encode_all(self, delta, kappa, caps=None, label=None, *, views=None, exact=True,
                   blocks=True) -> Encoded:
        """Blocks and exact distortion at step ``delta`` (:func:`encoder.pwt.bitstream.encode_all`)."""
        return encode_all(self, delta, kappa, caps, label, views=views, exact=exact,
                          blocks=blocks)

    def header(self, delta) -> dict:
        return header(self, delta)

    def subset(self, views) -> "PWTEncoder":
        """An analysed encoder that sees only ``views`` (their coefficients copied).

        Its rate model runs over that fraction of the coefficients: the rate
        control's first, rough round and the rate calibration use a sample of
        the views.  :meth:`close` it when done.
        """
        views = sorted(set(int(v) for v in views))
        lay = self.layout
        sub = copy.copy(self)
        sub.n_model_views = len(views)
        # the sample's chunks hold at most views_per_chunk views each, like the parent's:
        # its passes then need no more memory than the parent's (a 400^2 x 151^2 view is 60 MB)
        sub.store = CoefficientStore(sub.n_model_views * lay.view_elements * 4, self.spill_bytes)
        sub.chunks = chunk_ranges(sub.n_model_views, self.views_per_chunk)
        for j, (g0, g1) in enumerate(sub.chunks):
            parts = []
            for ci, (v0, v1) in enumerate(self.chunks):
                mine = [v - v0 for v in views[g0:g1] if v0 <= v < v1]
                if mine:
                    parts.append(take_blocks(self.store.get(ci), mine, lay.view_elements))
            arr = parts[0] if len(parts) == 1 else dr.concat(parts)
            dr.eval(arr)
            sub.store.put(j, arr)
        sub.analysis = self.subset_analysis(views)
        sub.rate_model = sub._rate_model()
        return sub

    def subset_analysis(self, views):
        """The analysis of the (sorted) ``views`` alone, as :meth:`subset` sees it."""
        lay = self.layout
        a = self.analysis
        band_energy = take_blocks(a.band_energy, views, lay.n_bands)
        dr.eval(band_energy)
        projections = {name: take_blocks(m, views, lay.n_span * self.bases[name].n_stored)
                       for name, m in a.projections.items()}
        if projections:
            dr.eval(*projections.values())
        tables = {name: [t[v] for v in views] for name, t in a.tables.items()}
        return dataclasses.replace(
            a, band_energy=band_energy, projections=projections, tables=tables,
            fit_residual=[a.fit_residual[v] for v in views])

    def close(self):
        """Release the coefficient store (and its spill file)."""
        if self.store is not None:
            self.store.close()
