"""Phase 1 of the encoder: read, fit, transform and measure every view.

Per view, following the paper:

1. **fit** every texel's light dependence with the light bases
   (:mod:`encoder.pwt.bases`): the base's functions alone (one ``dr.matmul``
   for the whole view), or with tabulated bases the view's fit operator
   (:func:`encoder.pwt.span.batch_span`, one batched solve per batch of
   views), in the orthonormal opponent colour space
   (:data:`pwt_mitsuba.kinds.OPPONENT`);
2. **wavelet packet** decomposition (:mod:`pwt_mitsuba.wavelets`) of each
   coefficient image -- linear, so identical to fitting the wavelet
   coefficients of the light images;
3. **statistics**: per band energy and sum, per view the fit residual,
   energy, peak, largest scaled coefficient and count of non-finite values
   (:class:`ViewStatistics`), per subband the importance (reported).

Views go in batches (a reader thread decodes ahead,
:class:`encoder.pwt.store.ViewReader`); there is no host read-back inside the
loop: all statistics come back in one transfer at the end.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, fields

import drjit as dr

from pwt_mitsuba import compute as C
from pwt_mitsuba import linalg, wavelets
from pwt_mitsuba.errors import BTFError
from pwt_mitsuba.progress import Progress
from pwt_mitsuba.kinds import OPPONENT

from ..fit import fit_view, rows_tensor
from .span import batch_span
from .store import CoefficientStore, ViewReader, host

__all__ = ["Analysis", "ViewStatistics", "ViewParts", "analyse", "measure_views", "summarise",
           "to_opponent_planes", "view_batches"]


@dataclass(frozen=True)
class ViewStatistics:
    """One view's statistics, as :func:`analyse` measures them."""

    residual_energy: float       # squared error of the fit over the measured lights
    energy: float                # sum(value ** 2)
    peak: float                  # largest value
    max_scaled_coefficient: float   # largest |coefficient| / step multiplier of its subband
    non_finite: float            # count of NaN / Inf values


_N_VIEW_STATISTICS = len(fields(ViewStatistics))


@dataclass
class Analysis:
    """What :func:`analyse` measures, for the rate control and the report."""

    band_energy: object          # Float [view][band]: sum of squared coefficients
    projections: dict            # per tabulated basis with functions: Float [view][n_span][K], U^T V
    tables: dict                 # per tabulated basis with functions: per view, its stored tables
    fit_residual: list           # per view, residual energy of the fit (>= 0)
    energy: float                # sum(value ** 2) over the BTF
    peak: float                  # largest value
    max_scaled_coefficient: float
    importance: dict             # per subband path: light-varying energy, mean, variance
    n_values: int                # values of the BTF (views x lights x texels x 3)

    @property
    def fit_residual_total(self) -> float:
        return sum(self.fit_residual)


def to_opponent_planes(c, n_functions, texels):
    """[n_functions, texels * 3] RGB coefficients -> [n_functions * 3, texels] opponent planes."""
    p = dr.arange(C.UInt32, n_functions * 3 * texels)
    t = p % texels
    q = p // texels
    ch = q % 3
    k = q // 3
    base = (k * texels + t) * 3
    out = C.Float(0.0)
    for j in range(3):
        w = dr.select(ch == 0, OPPONENT[0][j], dr.select(ch == 1, OPPONENT[1][j], OPPONENT[2][j]))
        out = out + w * dr.gather(C.Float, c.array, base + j)
    return out


def view_batches(n_views: int, views_per_chunk: int) -> list:
    """Batches of views read before one batched solve: 4, 8, ... up to the chunk size.

    The first batches are small (the compute starts early), later ones grow
    to the chunk size (few solves).

    >>> view_batches(20, 8)
    [(0, 4), (4, 12), (12, 20)]
    """
    batches, v, size = [], 0, min(4, views_per_chunk)
    while v < n_views:
        batches.append((v, min(v + size, n_views)))
        v += size
        size = min(2 * size, views_per_chunk)
    return batches


class _Analyser:
    """The fit operators and per-view kernels of one encoder's analysis."""

    def __init__(self, enc):
        self.enc = enc
        self.btf = enc.btf
        self.layout = enc.layout
        self.base_rows = enc.base.at_lights()                 # Q, L rows of n_base
        self.base_fit = rows_tensor(linalg.transpose(self.base_rows))   # Q^T [n_base, L]
        self.base_at_lights = rows_tensor(self.base_rows)     # Q [L, n_base]
        self.base_f64 = None                                  # Q in float64 (tabulated bases)
        self.tabulated = [b for b in enc.bases.values() if b.tabulated and b.n_stored]
        self.step_per_band = None

    def view(self, y, basis):
        """One view's fit, opponent planes, wavelet packets and statistics (lazy arrays).

        ``basis``: the view's :class:`~encoder.pwt.span.ViewBasis` (``None``: the
        base alone).  Returns ``(coefficients, band_energy, band_sum, statistics)``:
        the wavelet coefficients of every (function, channel) image, per-band
        energy and sum, and the view's :class:`ViewStatistics` as one array.
        """
        lay, btf = self.layout, self.btf
        texels = btf.width * btf.height
        if basis is not None:
            c = fit_view(basis.fit_operator, y)                        # [n_functions, hw*3]
            c_span = C.TensorXf(dr.gather(C.Float, c.array, dr.arange(
                C.UInt32, lay.n_span * texels * 3)), shape=(lay.n_span, texels * 3))
            yhat = dr.matmul(basis.span, c_span)
        else:
            c = fit_view(self.base_fit, y)                             # [n_base, hw*3]
            yhat = dr.matmul(self.base_at_lights, c)
        r = y.array - yhat.array
        planes = to_opponent_planes(c, lay.n_functions, texels)
        cw = wavelets.wp_decompose(C.TensorXf(planes, shape=(lay.n_functions * 3, btf.height,
                                                             btf.width, 1)),
                                   self.enc.wavelet, self.enc.depth).array
        band_energy = C.block_sum(cw * cw, lay.subband_texels)     # (bits: data only)
        scaled_max = dr.block_reduce(dr.ReduceOp.Max, dr.abs(cw),
                                     lay.subband_texels) / self.step_per_band
        band_sum = C.block_sum(cw, lay.subband_texels)
        stats = dr.concat([C.ordered_sum(r * r), C.ordered_sum(y.array * y.array),
                           dr.max(y.array), dr.max(scaled_max),
                           C.ordered_sum(dr.select(dr.isfinite(y.array), 0.0, 1.0))])
        dr.eval(cw, band_energy, band_sum, stats)
        return cw, band_energy, band_sum, stats

    def view_bases(self, ys):
        """:func:`encoder.pwt.span.batch_span` of a batch of views."""
        if self.base_f64 is None:
            F64, T64 = C._mod.Float64, C._mod.TensorXf64
            self.base_f64 = T64(F64([x for r in self.base_rows for x in r]),
                                shape=(self.btf.n_lights, self.layout.n_base))
        return batch_span(ys, self.tabulated, self.layout, self.base_f64)


def _concat(parts):
    return parts[0] if len(parts) == 1 else dr.concat(parts)


def analyse(enc):
    """Fit, transform and measure every view of ``enc.btf``: ``(Analysis, CoefficientStore)``.

    The store holds the wavelet coefficients in ``enc.chunks``; the timings
    ``read_s`` (waiting for views) and ``fit_s`` go to ``enc.timings``.
    """
    parts, store, t_read, t_fit = measure_views(enc)
    try:
        t1 = time.perf_counter()
        analysis = summarise(enc, parts)
    except BaseException:
        store.close()
        raise
    enc.timings["read_s"] = t_read
    enc.timings["fit_s"] = t_fit + time.perf_counter() - t1
    return analysis, store


@dataclass
class ViewParts:
    """What :func:`measure_views` measures of consecutive views, before the summary:
    per view its band energies and sums (``[view][band]``), its
    :class:`ViewStatistics` (one array each), per tabulated basis its ``M = U^T V``
    (``[view][n_span][K]``) and its stored tables."""

    band_energy: object
    band_sum: object
    stats: list
    projections: dict
    tables: dict


def measure_views(enc, first: int = 0, end: int | None = None, on_view=None) -> tuple:
    """The per-view stage of :func:`analyse` on views ``first .. end - 1`` (default:
    every view): ``(ViewParts, CoefficientStore, read seconds, fit seconds)``; the
    store's chunks are ``enc.chunks`` counted from ``first``.  ``on_view()`` is called
    after each view.  Every view's results depend on that view only (not on which
    views are measured with it), so views measured apart, e.g. by Dask tasks
    (:mod:`encoder.batch.views`), add up to the same analysis."""
    lay = enc.layout
    end = enc.btf.n_views if end is None else end
    analyser = _Analyser(enc)
    store = CoefficientStore((end - first) * lay.view_elements * 4, enc.spill_bytes)
    analyser.step_per_band = dr.gather(C.Float, enc.step_multipliers_array,
                                       dr.arange(C.UInt32, lay.n_bands) % lay.n_subbands)
    try:
        per_view, tables, t_read, t_fit = _fit_views(enc, analyser, store, first, end, on_view)
        band_energy, band_sum, stats, projections = per_view
        parts = ViewParts(_concat(band_energy), _concat(band_sum), stats,
                          {n: _concat(p) for n, p in projections.items()}, tables)
    except BaseException:
        store.close()
        raise
    return parts, store, t_read, t_fit


def _fit_views(enc, analyser, store, first, end, on_view):
    """The per-view loop of :func:`measure_views`: batches of views, chunks into the store."""
    btf = enc.btf
    band_energy, band_sum, stats, pending = [], [], [], []
    projections = {b.name: [] for b in analyser.tabulated}
    tables = {b.name: [] for b in analyser.tabulated}
    t_read = t_fit = 0.0
    prog = Progress(end - first, "pwt-encode: fit", enabled=enc.progress)
    reader = ViewReader(btf, ahead=2 * enc.views_per_chunk, first=first, end=end)
    chunk = 0
    try:
        for b0, b1 in view_batches(end - first, enc.views_per_chunk):
            v0, v1 = first + b0, first + b1
            t0 = time.perf_counter()
            ys = [reader.get(i) for i in range(v0, v1)]
            t1 = time.perf_counter()
            t_read += t1 - t0
            bases = None
            if analyser.tabulated:
                bases, projection = analyser.view_bases(ys)
                for name, m in projection.items():
                    projections[name].append(m)
            for j, i in enumerate(range(v0, v1)):
                y, ys[j] = ys[j], None
                basis = bases[j] if bases is not None else None
                if basis is not None:
                    for name, t in basis.tables.items():
                        tables[name].append(t)
                cw, e_b, sums, st = analyser.view(y, basis)
                del y
                pending.append(cw)
                band_energy.append(e_b)
                band_sum.append(sums)
                stats.append(st)
                if i + 1 - first == enc.chunks[chunk][1]:      # a store chunk is complete
                    arr = _concat(pending)
                    dr.eval(arr)
                    store.put(chunk, arr)
                    pending = []
                    chunk += 1
                prog.update()
                if on_view is not None:
                    on_view()
            t_fit += time.perf_counter() - t1
    finally:
        reader.close()
    return (band_energy, band_sum, stats, projections), tables, t_read, t_fit


def summarise(enc, parts: ViewParts) -> Analysis:
    """Per-view and per-subband statistics of every view's :class:`ViewParts`, read back
    in one transfer."""
    btf, lay = enc.btf, enc.layout
    band_energy, band_sum, stats = parts.band_energy, parts.band_sum, parts.stats
    projections, tables = parts.projections, parts.tables
    n_views, ns = btf.n_views, lay.n_subbands
    dr.eval(band_energy, band_sum)       # band_energy is gathered by every rate-control step
    # importance per subband: light-varying energy (base functions k >= 1), sum and sum
    # of squares of the DC (k = 0, the base's constant) coefficients, summed over views
    # (summed on the host in a fixed order: float atomics would add in thread order)
    import numpy as np
    be = C.to_numpy(band_energy, "float64").reshape(n_views, lay.n_bands // ns, ns)
    bs = C.to_numpy(band_sum, "float64").reshape(n_views, lay.n_bands // ns, ns)
    imp = np.concatenate([be[:, 3:lay.n_base * 3].sum(axis=(0, 1)), bs[:, :3].sum(axis=(0, 1)),
                          be[:, :3].sum(axis=(0, 1))]).tolist()
    h = host(dr.concat(stats)) + imp
    n = _N_VIEW_STATISTICS
    views = [ViewStatistics(*h[i * n:(i + 1) * n]) for i in range(n_views)]
    for i, v in enumerate(views):
        if v.non_finite:
            btf.view(i)                        # raises, naming the first non-finite value
            raise BTFError(btf.path, f"view {i} holds {int(v.non_finite)} NaN or Inf values")
    light_varying, dc_sum, dc_square = (h[n * n_views + j * ns:n * n_views + (j + 1) * ns]
                                        for j in range(3))
    n_dc = n_views * 3 * lay.subband_texels
    importance = {
        p: {"light_varying_energy": light_varying[s], "mean": dc_sum[s] / n_dc,
            "variance": dc_square[s] / n_dc - (dc_sum[s] / n_dc) ** 2}
        for s, p in enumerate(wavelets.subband_paths(enc.depth))}
    return Analysis(
        band_energy=band_energy, projections=projections, tables=tables,
        fit_residual=[max(v.residual_energy, 0.0) for v in views],
        energy=sum(v.energy for v in views), peak=max(v.peak for v in views),
        max_scaled_coefficient=max(v.max_scaled_coefficient for v in views),
        importance=importance, n_values=n_views * btf.n_lights * btf.width * btf.height * 3)
