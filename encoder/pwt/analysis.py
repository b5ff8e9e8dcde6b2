"""Phase 1 of the encoder: read, fit, transform and measure every view.

Per view, following the paper:

1. **fit** every texel's light dependence with the orthonormal graded
   polynomial basis of :func:`encoder.fit.light_basis` (one ``dr.matmul``
   for the whole view) and, with ``n_principal > 0``, the view's principal
   light functions (:func:`batch_principal_functions`), in the orthonormal
   opponent colour space (:data:`pwt_mitsuba.kinds.OPPONENT`);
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
from pwt_mitsuba import wavelets
from pwt_mitsuba.errors import BTFError
from pwt_mitsuba.progress import Progress
from pwt_mitsuba.kinds import OPPONENT, quantise_functions, tabulated_basis

from ..fit import fit_view
from .store import CoefficientStore, ViewReader, host, take_blocks

__all__ = ["Analysis", "ViewStatistics", "ViewBasis", "analyse", "to_opponent_planes"]


@dataclass(frozen=True)
class ViewStatistics:
    """One view's statistics, as :func:`analyse` measures them."""

    residual_energy: float       # squared error of the fit over the measured lights
    energy: float                # sum(value ** 2)
    peak: float                  # largest value
    max_scaled_coefficient: float   # largest |coefficient| / step multiplier of its subband
    non_finite: float            # count of NaN / Inf values


_N_VIEW_STATISTICS = len(fields(ViewStatistics))


@dataclass(frozen=True)
class ViewBasis:
    """A view's light functions (``n_principal > 0``).

    ``fit_operator`` ``F = [Q^T; W^T; V^T]`` ``[n_functions, L]``, ``span``
    ``U = [Q | W]`` ``[L, n_span]`` (orthonormal basis of the span of the
    polynomials ``Q`` and principal functions ``V``) and ``stored``, the
    principal functions as the file stores them (int16 lists of L values).
    """

    fit_operator: object
    span: object
    stored: list


@dataclass
class Analysis:
    """What :func:`analyse` measures, for the rate control and the report."""

    band_energy: object          # Float [view][band]: sum of squared coefficients
    principal_projection: object  # Float [view][n_span][n_principal]: U^T V (None: poly)
    principal_functions: list    # per view, the stored principal functions ([] : poly)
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
        self.poly_fit = enc.poly_basis.qt()             # Q^T [n_poly, L]
        self.poly_at_lights = enc.poly_basis.q()        # Q [L, n_poly]
        self.poly_f64 = None                            # Q in float64 (principal functions)
        self.step_per_band = None

    def view(self, y, basis):
        """One view's fit, opponent planes, wavelet packets and statistics (lazy arrays).

        ``basis``: the view's :class:`ViewBasis` (``None``: polynomials only).
        Returns ``(coefficients, band_energy, band_sum, statistics)``: the
        wavelet coefficients of every (function, channel) image, per-band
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
            c = fit_view(self.poly_fit, y)                             # [n_poly, hw*3]
            yhat = dr.matmul(self.poly_at_lights, c)
        r = y.array - yhat.array
        planes = to_opponent_planes(c, lay.n_functions, texels)
        cw = wavelets.wp_decompose(C.TensorXf(planes, shape=(lay.n_functions * 3, btf.height,
                                                             btf.width, 1)),
                                   self.enc.wavelet, self.enc.depth).array
        band_energy = dr.block_sum(cw * cw, lay.subband_texels)
        scaled_max = dr.block_reduce(dr.ReduceOp.Max, dr.abs(cw),
                                     lay.subband_texels) / self.step_per_band
        band_sum = dr.block_sum(cw, lay.subband_texels)
        stats = dr.concat([dr.sum(r * r), dr.sum(y.array * y.array), dr.max(y.array),
                           dr.max(scaled_max),
                           dr.sum(dr.select(dr.isfinite(y.array), 0.0, 1.0))])
        dr.eval(cw, band_energy, band_sum, stats)
        return cw, band_energy, band_sum, stats

    def principal_bases(self, ys):
        """:func:`batch_principal_functions` of a batch of views."""
        if self.poly_f64 is None:
            F64, T64 = C._mod.Float64, C._mod.TensorXf64
            self.poly_f64 = T64(F64([x for r in self.enc.poly_basis.Q for x in r]),
                                shape=(self.btf.n_lights, self.layout.n_poly))
        return batch_principal_functions(ys, self.layout, self.poly_f64)


def batch_principal_functions(ys, layout, poly_f64):
    """The light functions of a batch of views ``ys`` (each ``[L, H, W, 3]``).

    Returns ``(bases, projection)``: per view a :class:`ViewBasis`, and the
    batch's ``M = U^T V`` as one flat array ``[view][n_span][n_principal]``.
    ``V`` are the top-``n_principal`` eigenvectors of each view's light Gram
    matrix ``Y Y^T`` (all texels and channels), found for all views of the
    batch at once (:func:`encoder.subspace.batch_top_eigvecs`), then quantised
    as stored and made orthonormal exactly as the decoder does
    (:func:`pwt_mitsuba.kinds.tabulated_basis`); ``W`` completes the span of
    the polynomials ``Q`` (``poly_f64``, ``[L, n_poly]`` float64) with zero
    columns where ``V`` adds nothing; ``W``, ``U``, ``F`` and ``M`` are
    computed for the whole batch on the backend in double precision
    (:func:`encoder.subspace.batch_complete`).
    """
    from ..subspace import batch_complete, batch_top_eigvecs
    L = ys[0].shape[0]
    K, nb, na, nf = layout.n_principal, layout.n_poly, layout.n_span, layout.n_functions
    F64, T64 = C._mod.Float64, C._mod.TensorXf64
    grams = []
    for y in ys:
        Y = C.TensorXf(y.array, shape=(L, dr.width(y.array) // L))
        grams.append(dr.matmul(Y, Y, Bt=True).array)
    c = len(ys)
    G = C.TensorXf(grams[0] if c == 1 else dr.concat(grams), shape=(c, L, L))
    stored_all, flat = [], []
    for vecs in batch_top_eigvecs(G, K):
        stored = quantise_functions([[r[j] for r in vecs] for j in range(K)])
        funcs = tabulated_basis(stored)                             # orthonormal, K x L
        stored_all.append(stored)
        flat += [funcs[j][l] for l in range(L) for j in range(K)]
    V = T64(F64(flat), shape=(c, L, K))                             # [c, L, K]
    W = batch_complete(poly_f64, V)                                 # Q^T W = 0
    # U = [Q | W] [c, L, n_span]; F = [U^T; V^T] [c, n_functions, L]; M = U^T V
    i = dr.arange(C.UInt32, c * L * na)
    b, r = i // (L * na), i % (L * na)
    l, j = r // na, r % na
    U = T64(dr.select(j < nb, dr.gather(F64, poly_f64.array, l * nb + dr.minimum(j, nb - 1)),
                      dr.gather(F64, W.array, (b * L + l) * K + dr.maximum(j, nb) - nb)),
            shape=(c, L, na))
    i = dr.arange(C.UInt32, c * nf * L)
    b, r = i // (nf * L), i % (nf * L)
    row, l = r // L, r % L
    F = dr.select(row < na, dr.gather(F64, U.array, (b * L + l) * na + dr.minimum(row, na - 1)),
                  dr.gather(F64, V.array, (b * L + l) * K + dr.maximum(row, na) - na))
    F = C.Float(F)
    U32 = C.Float(U.array)
    M = C.Float(dr.matmul(U, V, At=True).array)                     # [c][n_span][K]
    dr.eval(F, U32, M)
    bases = [ViewBasis(C.TensorXf(take_blocks(F, [v], nf * L), shape=(nf, L)),
                       C.TensorXf(take_blocks(U32, [v], L * na), shape=(L, na)), stored_all[v])
             for v in range(c)]
    return bases, M


def _concat(parts):
    return parts[0] if len(parts) == 1 else dr.concat(parts)


def analyse(enc):
    """Fit, transform and measure every view of ``enc.btf``: ``(Analysis, CoefficientStore)``.

    The store holds the wavelet coefficients in ``enc.chunks``; the timings
    ``read_s`` (waiting for views) and ``fit_s`` go to ``enc.timings``.
    """
    btf, lay = enc.btf, enc.layout
    n_views = btf.n_views
    analyser = _Analyser(enc)
    store = CoefficientStore(n_views * lay.view_elements * 4, enc.spill_bytes)
    analyser.step_per_band = dr.gather(C.Float, enc.step_multipliers_array,
                                       dr.arange(C.UInt32, lay.n_bands) % lay.n_subbands)
    try:
        per_view, principal, t_read, t_fit = _fit_views(enc, analyser, store)
        t1 = time.perf_counter()
        band_energy, band_sum, stats, projections = per_view
        analysis = _summarise(enc, _concat(band_energy), _concat(band_sum), stats,
                              _concat(projections) if projections else None, principal)
    except BaseException:
        store.close()
        raise
    enc.timings["read_s"] = t_read
    enc.timings["fit_s"] = t_fit + time.perf_counter() - t1
    return analysis, store


def _fit_views(enc, analyser, store):
    """The per-view loop of :func:`analyse`: batches of views, chunks into the store."""
    btf, lay = enc.btf, enc.layout
    band_energy, band_sum, stats, pending, projections, principal = [], [], [], [], [], []
    t_read = t_fit = 0.0
    prog = Progress(btf.n_views, "pwt-encode: fit", enabled=enc.progress)
    reader = ViewReader(btf, ahead=2 * enc.views_per_chunk)
    chunk = 0
    try:
        for v0, v1 in view_batches(btf.n_views, enc.views_per_chunk):
            t0 = time.perf_counter()
            ys = [reader.get(i) for i in range(v0, v1)]
            t1 = time.perf_counter()
            t_read += t1 - t0
            bases = None
            if lay.n_principal:
                bases, projection = analyser.principal_bases(ys)
                projections.append(projection)
            for j, i in enumerate(range(v0, v1)):
                y, ys[j] = ys[j], None
                basis = bases[j] if bases is not None else None
                if basis is not None:
                    principal.append(basis.stored)
                cw, e_b, sums, st = analyser.view(y, basis)
                del y
                pending.append(cw)
                band_energy.append(e_b)
                band_sum.append(sums)
                stats.append(st)
                if i + 1 == enc.chunks[chunk][1]:          # a store chunk is complete
                    arr = _concat(pending)
                    dr.eval(arr)
                    store.put(chunk, arr)
                    pending = []
                    chunk += 1
                prog.update()
            t_fit += time.perf_counter() - t1
    finally:
        reader.close()
    return (band_energy, band_sum, stats, projections), principal, t_read, t_fit


def _summarise(enc, band_energy, band_sum, stats, projection, principal) -> Analysis:
    """Per-view and per-subband statistics, read back in one transfer."""
    btf, lay = enc.btf, enc.layout
    n_views, ns = btf.n_views, lay.n_subbands
    dr.eval(band_energy, band_sum)       # band_energy is gathered by every rate-control step
    # importance per subband: light-varying energy (functions k >= 1), sum and sum of
    # squares of the DC (k = 0) coefficients, summed over views
    b = dr.arange(C.UInt32, n_views * lay.n_bands) % lay.n_bands
    s = b % ns
    imp = dr.zeros(C.Float, 3 * ns)
    dr.scatter_add(imp, band_energy, s, active=(b >= 3 * ns) & (b < lay.n_poly * 3 * ns))
    dr.scatter_add(imp, band_sum, s + ns, active=b < 3 * ns)
    dr.scatter_add(imp, band_energy, s + 2 * ns, active=b < 3 * ns)
    h = host(dr.concat([dr.concat(stats), imp]))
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
        band_energy=band_energy, principal_projection=projection, principal_functions=principal,
        fit_residual=[max(v.residual_energy, 0.0) for v in views],
        energy=sum(v.energy for v in views), peak=max(v.peak for v in views),
        max_scaled_coefficient=max(v.max_scaled_coefficient for v in views),
        importance=importance, n_values=n_views * btf.n_lights * btf.width * btf.height * 3)
