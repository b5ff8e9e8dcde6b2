"""The Polynomial Wavelet Tree encoder (Baril et al. 2008): BTF -> ``.pwt``.

Per view, following the paper:

1. **fit** every texel's light dependence with the orthonormal graded
   polynomial basis of :func:`encoder.fit.light_basis` in the paraboloid light
   coordinates (one ``dr.matmul`` for the whole view), in an orthonormal
   opponent colour space (:data:`pwt_mitsuba.pwtfile.OPPONENT`);
2. **wavelet packet** decomposition (:mod:`pwt_mitsuba.wavelets`) of each
   coefficient image -- linear, so identical to fitting the wavelet
   coefficients of the light images, but ``n_basis`` instead of ``n_lights``
   transforms;
3. **importance statistics** per band (view, subband, channel, basis
   function): energy, plus per-subband energy of the light-varying part, mean
   and variance (reported);
4. **rate-distortion allocation**: a global quantiser step ``delta`` (per
   subband ``delta / sqrt(w_s)``, ``w_s`` the wavelet synthesis weight, so the
   pixel-domain error is uniform); for every (view, subband, channel) the
   polynomial degree (``-1`` = subband pruned) minimising
   ``distortion + lambda * bytes`` with ``lambda = (4 ln 2 / 3) delta**2``,
   bytes estimated from the empirical entropy of the quantised integers
   (measured at grid steps ``exp(g * STEP_GRID)`` and interpolated between,
   so a search costs a few passes over the coefficients); ``delta`` is found
   by regula falsi on these estimates so that the stopping criterion holds,
   then checked against the real file (actual LZMA2 bytes; exact distortion
   by inverse transform), and corrected until it does.
   Size budgets first solve roughly on the model of a sample of the views
   (every ``n_views // 16``-th) and calibrate it with those views' real LZMA
   bytes, so one full entropy-coding pass normally suffices; quality targets
   check the exact distortion without entropy coding and code the blocks
   once.  LZMA runs on a thread pool.

Stopping criteria (exactly one): ``psnr`` (dB, peak = max reference value),
``rmse``, ``energy`` (fraction of the BTF's energy sum(value**2) kept, i.e.
error energy <= (1 - F) * energy), ``size`` (bytes) or ``ratio`` (fraction of
the PTM-RGB size 18 x texels x views).  Default: ``ratio 0.25``.

Streaming: views are read in batches (a reader thread decodes ahead; each
batch's principal light functions come from one batched solve,
:mod:`encoder.subspace`); the fitted wavelet coefficients
(``n_basis / n_lights`` of the data) are kept in memory, or in a temporary
spill file when they exceed ``spill_bytes``.

Example
-------
>>> import os, tempfile
>>> from pwt_mitsuba.btf import FunctionBTF
>>> from pwt_mitsuba.directions import Directions
>>> from pwt_mitsuba import compute as C
>>> d = Directions.from_rings(((0.0, 1, 0.0), (30.0, 6, 0.0), (60.0, 8, 0.0)))
>>> b = FunctionBTF(lambda i: C.full((15, 8, 8, 3), 0.5), d, d, 8, 8)
>>> p = os.path.join(tempfile.mkdtemp(), "x.pwt")
>>> r = encode_pwt(b, p, target=Target("ratio", 0.5), depth=1, max_degree=2, progress=False)
>>> r["bytes"] <= r["budget_bytes"], r["rmse"] < 1e-3
(True, True)
"""

from __future__ import annotations

import lzma
import math
import os
import tempfile
import time
from dataclasses import dataclass

import drjit as dr

from pwt_mitsuba import compute as C
from pwt_mitsuba import wavelets
from pwt_mitsuba.btf import BTF
from pwt_mitsuba.errors import BTFError
from pwt_mitsuba.progress import Progress
from pwt_mitsuba.pwtfile import (LZMA_FILTERS, OPPONENT, header_bytes, pwt_header, pwt_payload,
                                 quantise_functions, tabulated_basis, write_pwt)

from .fit import fit_view, light_basis

__all__ = ["Target", "TARGETS", "BASES", "encode_pwt", "ptm_rgb_bytes", "default_depth",
           "default_pca_components", "PWTEncoder"]

TARGETS = ("psnr", "rmse", "energy", "size", "ratio")
#: light bases a subband may use: polynomials only, tabulated principal functions only, or both
BASES = ("poly", "pca", "auto")
#: principal light functions a view may store by default (--pca-components) when the
#: encoder is not told the budget; :func:`default_pca_components` scales it with the budget
DEFAULT_PCA_COMPONENTS = 8
_BASIS_VALUE_BYTES = 1.6                 # estimated LZMA bytes per stored int16 function value
_LAMBDA = 4.0 * math.log(2.0) / 3.0       # distortion per byte, in units of delta**2
_BAND_OVERHEAD = 0.25                    # bytes charged per stored band (LZMA bookkeeping)
_VIEW_OVERHEAD = 20 + 16                 # view-table entry + LZMA stream end, per view
#: rate control measures the per-band statistics at steps exp(g * STEP_GRID), g integer
STEP_GRID = math.log(2.0) / 2.0
_MAG_BINS = 64                           # rate model: magnitudes 1..63 binned, larger escaped


@dataclass(frozen=True)
class Target:
    """A stopping criterion: ``kind`` in :data:`TARGETS` and its value."""

    kind: str
    value: float

    def __post_init__(self):
        if self.kind not in TARGETS:
            raise BTFError(None, f"unknown stopping criterion {self.kind!r}; use one of "
                                 f"{', '.join(TARGETS)}")
        v = float(self.value)
        ok = {"psnr": v > 0, "rmse": v > 0, "energy": 0 < v < 1, "size": v >= 1,
              "ratio": v > 0}[self.kind]
        if not (ok and math.isfinite(v)):
            raise BTFError(None, f"--{self.kind} {self.value} is out of range")

    @property
    def is_size(self) -> bool:
        return self.kind in ("size", "ratio")


def ptm_rgb_bytes(btf: BTF) -> int:
    """Size of an RGB-PTM of ``btf``: 18 bytes per texel per view."""
    return 18 * btf.width * btf.height * btf.n_views


def default_pca_components(btf: BTF, target: Target) -> int:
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


def default_depth(width: int, height: int) -> int:
    """Packet depth leaving subbands of at least 16 x 16 texels (at most 3 levels)."""
    d = 0
    while d < 3 and min(width, height) >> (d + 1) >= 16 and wavelets.max_depth(height, width) > d:
        d += 1
    return d


class _Store:
    """Chunks of per-view float arrays, in memory or in a temporary spill file."""

    def __init__(self, total_bytes, spill_bytes):
        self.mem = {}
        self.index = {}
        self.fh = None
        if total_bytes > spill_bytes:
            self.fh = tempfile.TemporaryFile(prefix="pwt-encode-")

    def put(self, key, arr):
        if self.fh is None:
            self.mem[key] = arr
        else:
            self.fh.seek(0, 2)
            self.index[key] = (self.fh.tell(), dr.width(arr))
            self.fh.write(memoryview(C.to_numpy(arr)))      # no bytes copy of the chunk

    def get(self, key):
        if self.fh is None:
            return self.mem[key]
        import numpy as np
        off, n = self.index[key]
        self.fh.seek(off)
        return C.Float(np.frombuffer(self.fh.read(n * 4), dtype=np.float32))

    def close(self):
        if self.fh is not None:
            self.fh.close()


def _to_opponent_planes(c, nb, hw):
    """[nb, hw * 3] RGB coefficients -> [nb * 3, hw] opponent planes (flat)."""
    p = dr.arange(C.UInt32, nb * 3 * hw)
    t = p % hw
    q = p // hw
    ch = q % 3
    k = q // 3
    base = (k * hw + t) * 3
    out = C.Float(0.0)
    for j in range(3):
        w = dr.select(ch == 0, OPPONENT[0][j], dr.select(ch == 1, OPPONENT[1][j], OPPONENT[2][j]))
        out = out + w * dr.gather(C.Float, c.array, base + j)
    return out


def _take_blocks(a, blocks, size):
    """The blocks ``blocks`` (indices) of ``size`` consecutive elements of ``a``, concatenated."""
    j = dr.arange(C.UInt32, len(blocks) * size)
    return dr.gather(C.Float, a, dr.gather(C.UInt32, C.UInt32(blocks), j // size) * size
                     + j % size)


def _host(a, dtype="float64") -> list:
    return C.to_numpy(a, dtype).tolist()


_CHUNK_ELEMS = 1 << 24
_POOL = None
_POOL_WORKERS = max(1, min(8, os.cpu_count() or 1))

#: LZMA2 encoder settings of the view blocks.  The match finder, its depth and
#: nice length only steer the encoder's search: the stream is plain LZMA2 that
#: :data:`pwt_mitsuba.pwtfile.LZMA_FILTERS` (same dictionary, same lc/lp/pb)
#: decodes.  On quantised coefficient planes, hash-chain-3 with nice length 8
#: and depth 1 is ~4x faster than preset 6, and 25 % faster than binary-tree-2
#: (nice length 16, depth 4) with 1.5-2.6 % fewer bytes (leather, corduroy).
ENCODE_FILTERS = [dict(LZMA_FILTERS[0], mode=lzma.MODE_NORMAL, mf=lzma.MF_HC3, nice_len=8,
                       depth=1)]


def _block(payload: bytes) -> bytes:
    """One PWT view block (see :func:`pwt_mitsuba.pwtfile.pwt_block`), fast search."""
    return lzma.compress(payload, format=lzma.FORMAT_RAW, filters=ENCODE_FILTERS)


def _pool():
    """A shared thread pool for LZMA (which releases the GIL)."""
    global _POOL
    if _POOL is None:
        from concurrent.futures import ThreadPoolExecutor
        _POOL = ThreadPoolExecutor(max_workers=_POOL_WORKERS, thread_name_prefix="pwt-lzma")
    return _POOL


def _new_scope():
    """Separate Dr.Jit's basic blocks before a thread uses another thread's arrays."""
    if C.backend_name == "llvm":
        dr.detail.new_scope(dr.JitBackend.LLVM)


class _Prefetch:
    """Views of a BTF decoded ahead by one reader thread, in order.

    The readers spend their time in zlib, image decoders and numpy copies,
    which release the GIL, so decoding overlaps the encoder's kernels.  Each
    view is decoded without the finiteness check (a backend reduction that
    would wait for the encoder's queued kernels); :meth:`PWTEncoder.analyse`
    counts non-finite values in its own per-view statistics.  Errors (a
    corrupt view) are raised by :meth:`get`.
    """

    def __init__(self, btf: BTF, ahead: int):
        from concurrent.futures import ThreadPoolExecutor
        self.btf = btf
        self.ahead = max(1, int(ahead))
        self.pool = ThreadPoolExecutor(max_workers=1, thread_name_prefix="pwt-read")
        self.futures = {}
        self.next = 0
        import inspect
        try:          # a reader class that overrides view() may not take check_finite
            self.kw = ({"check_finite": False}
                       if "check_finite" in inspect.signature(btf.view).parameters else {})
        except (TypeError, ValueError):
            self.kw = {}

    def _load(self, i):
        _new_scope()                  # Dr.Jit: a new scope at each cross-thread hand-off
        y = self.btf.view(i, **self.kw)       # finiteness: checked by the encoder's statistics
        dr.eval(y)
        return y

    def get(self, i: int):
        while self.next < min(i + 1 + self.ahead, self.btf.n_views):
            self.futures[self.next] = self.pool.submit(self._load, self.next)
            self.next += 1
        try:
            y = self.futures.pop(i).result()
            _new_scope()
            return y
        except BaseException:
            self.close()
            raise

    def close(self):
        for f in self.futures.values():
            f.cancel()
        self.futures.clear()
        self.pool.shutdown(wait=True)


class PWTEncoder:
    """Streaming PWT encoder of one BTF (see the module docstring).

    Use :func:`encode_pwt`; the class keeps the state of the two phases
    (:meth:`analyse`, then rate control with :meth:`estimate` and
    :meth:`encode_all`).  Views are processed in chunks of ``cv`` views whose
    coefficients are concatenated, so rate control runs a handful of kernels
    per step, not a handful per view.
    """

    def __init__(self, btf: BTF, *, wavelet="cdf97", depth=None, max_degree=6, bits=16,
                 basis="auto", pca_components=None, spill_bytes=1 << 30, progress=True):
        wavelets._steps(wavelet)
        if basis not in BASES:
            raise BTFError(btf.path, f"unknown --basis {basis!r}; use one of {', '.join(BASES)}")
        k_max = min(64, btf.n_lights - 1)
        if pca_components is None:                 # default: 8, or fewer for small light sets
            pca_components = max(1, min(DEFAULT_PCA_COMPONENTS, k_max))
        if basis != "poly" and not 1 <= int(pca_components) <= k_max:
            raise BTFError(btf.path, f"--pca-components {pca_components} is out of range "
                                     f"[1, {k_max}]")
        if basis == "pca":
            max_degree = 0          # the constant is fitted (residual bookkeeping), never stored
        if depth is None:
            depth = default_depth(btf.width, btf.height)
        try:
            wavelets.check_shape(btf.height, btf.width, depth)
        except BTFError as e:
            raise BTFError(btf.path, e.problem) from None
        if not 2 <= int(bits) <= 24:
            raise BTFError(btf.path, f"--bits {bits} is out of range [2, 24]")
        if max_degree < 0 or max_degree > 12:
            raise BTFError(btf.path, f"--max-degree {max_degree} is out of range [0, 12]")
        self.btf = btf
        self.wavelet = wavelet
        self.depth = int(depth)
        self.bits = int(bits)
        self.max_degree = int(max_degree)
        self.progress = progress
        self.spill_bytes = spill_bytes
        self.basis = light_basis(btf.light_dirs, self.max_degree)
        if self.basis.n_basis > btf.n_lights:
            raise BTFError(btf.path, f"degree {self.max_degree} needs {self.basis.n_basis} "
                                     f"basis functions but there are {btf.n_lights} lights; "
                                     f"lower --max-degree")
        self.nb = self.basis.n_basis
        self.cum = self.basis.cum
        self.basis_mode = basis
        self.K = 0 if basis == "poly" else int(pca_components)
        # coefficient functions per view: nb polynomials, K directions completing the
        # span of the view's principal light functions (never stored), K principal ones
        self.n_a = self.nb + self.K
        self.n_funcs = self.nb + 2 * self.K
        self.ns = 4 ** self.depth
        self.h, self.w = btf.height >> self.depth, btf.width >> self.depth
        self.hw = self.h * self.w
        self.n_bands = self.n_funcs * 3 * self.ns
        self.n_elem = self.n_bands * self.hw
        self.nv = btf.n_views           # views the rate model sees (a subset: fewer)
        self.cv = max(1, min(btf.n_views, _CHUNK_ELEMS // self.n_elem))
        self.chunks = [(v, min(v + self.cv, btf.n_views)) for v in range(0, btf.n_views, self.cv)]
        self.weights = wavelets.synthesis_weights(self.wavelet, self.depth)
        self.mult = [1.0 / math.sqrt(w) for w in self.weights]   # step multiplier per subband
        self._mult = C.Float(self.mult)
        self._w = C.Float(self.weights)
        self.timings = {}
        self.header_bytes = self.header_size()
        self._stats_memo = {}
        self._Q64 = None                # the polynomial basis Q in float64 (principal functions)
        self.n_stat_passes = 0          # passes over all coefficients by the rate control
        # per colour channel: highest polynomial degree (-1: none) and most principal
        # functions a band may use (the render budget of --max-planes); None: no limit
        self.caps = None

    # -- phase 1: read, fit, transform, statistics --------------------------------
    def analyse(self):
        btf = self.btf
        nv, hw_full = btf.n_views, btf.width * btf.height
        self._Qt, self._Qm = self.basis.qt(), self.basis.q()
        self.store = _Store(nv * self.n_elem * 4, self.spill_bytes)
        E, S, ST, pending = [], [], [], []
        self.n_values = nv * btf.n_lights * hw_full * 3
        t_read = t_fit = 0.0
        prog = Progress(nv, "pwt-encode: fit", enabled=self.progress)
        mult_b = dr.gather(C.Float, self._mult, dr.arange(C.UInt32, self.n_bands) % self.ns)
        # No host read-back inside the loop: Dr.Jit runs a view's kernels while a
        # reader thread decodes the next views; all statistics come back in one
        # transfer.  ``read_s`` is the time spent waiting for views.
        self.functions, M_all = [], []
        reader = _Prefetch(btf, ahead=2 * self.cv)
        # views go in batches whose principal light functions come from one batched
        # eigen-solve (encoder.subspace); a batch is read before it is solved, so the
        # first batches are small (the compute starts early) and later ones grow to the
        # chunk size (few solves)
        batches, v, size = [], 0, min(4, self.cv)
        while v < nv:
            batches.append((v, min(v + size, nv)))
            v += size
            size = min(2 * size, self.cv)
        ci = 0
        try:
            for v0, v1 in batches:
                t0 = time.perf_counter()
                ys = [reader.get(i) for i in range(v0, v1)]
                t1 = time.perf_counter()
                t_read += t1 - t0
                bases, M = self._batch_bases(ys) if self.K else (None, None)
                if M is not None:
                    M_all.append(M)
                for j, i in enumerate(range(v0, v1)):
                    y, ys[j] = ys[j], None
                    if self.K:
                        F, U, funcs = bases[j]
                        self.functions.append(funcs)
                    else:
                        F = U = None
                    cw, e_b, sums, st = self._analyse_view(y, F, U, mult_b)
                    del y
                    pending.append(cw)
                    E.append(e_b)
                    S.append(sums)
                    ST.append(st)
                    if i + 1 == self.chunks[ci][1]:          # a store chunk is complete
                        arr = pending[0] if len(pending) == 1 else dr.concat(pending)
                        dr.eval(arr)
                        self.store.put(ci, arr)
                        pending = []
                        ci += 1
                    prog.update()
                t_fit += time.perf_counter() - t1
        finally:
            reader.close()
        t1 = time.perf_counter()
        self.M = (M_all[0] if len(M_all) == 1 else dr.concat(M_all)) if M_all else None
        self.E = dr.concat(E) if len(E) > 1 else E[0]
        S = dr.concat(S) if len(S) > 1 else S[0]
        dr.eval(self.E, S)            # E is gathered by every rate-control step
        # importance per subband: light-varying energy (basis functions k >= 1),
        # mean and mean square of the DC (k = 0) coefficients, summed over views
        ns = self.ns
        b = dr.arange(C.UInt32, nv * self.n_bands) % self.n_bands
        s = b % ns
        imp = dr.zeros(C.Float, 3 * ns)
        dr.scatter_add(imp, self.E, s, active=(b >= 3 * ns) & (b < self.nb * 3 * ns))
        dr.scatter_add(imp, S, s + ns, active=b < 3 * ns)
        dr.scatter_add(imp, self.E, s + 2 * ns, active=b < 3 * ns)
        st = _host(dr.concat([dr.concat(ST), imp]))
        t_fit += time.perf_counter() - t1
        for i, bad in enumerate(st[4:5 * nv:5]):
            if bad:
                btf.view(i)                        # raises, naming the first non-finite value
                raise BTFError(btf.path, f"view {i} holds {int(bad)} NaN or Inf values")
        self.resid = [max(x, 0.0) for x in st[0:5 * nv:5]]
        self.energy = sum(st[1:5 * nv:5])
        self.peak = max(st[2:5 * nv:5])
        self.maxabs = max(st[3:5 * nv:5])
        imp_var, imp_sum, imp_sq = (st[5 * nv + j * ns:5 * nv + (j + 1) * ns] for j in range(3))
        self.resid_total = sum(self.resid)
        n_dc = nv * 3 * self.hw
        paths = wavelets.subband_paths(self.depth)
        self.importance = {
            p: {"light_varying_energy": imp_var[s], "mean": imp_sum[s] / n_dc,
                "variance": imp_sq[s] / n_dc - (imp_sum[s] / n_dc) ** 2}
            for s, p in enumerate(paths)}
        self.timings["read_s"] = t_read
        self.timings["fit_s"] = t_fit

    def _analyse_view(self, y, F, U, mult_b):
        """One view's fit, opponent planes, wavelet packets and statistics (lazy arrays).

        ``F``/``U``: the view's fit operator and span basis (``None``: polynomials
        only).  Returns ``(cw, e_b, sums, st)``: the wavelet coefficients of every
        (function, channel) image, per-band energy and sum, and the view's
        residual energy, energy, peak, largest scaled coefficient and count of
        non-finite values.
        """
        btf = self.btf
        hw_full = btf.width * btf.height
        if F is not None:
            c = fit_view(F, y)                                         # [n_funcs, hw*3]
            ca = C.TensorXf(dr.gather(C.Float, c.array, dr.arange(
                C.UInt32, self.n_a * hw_full * 3)), shape=(self.n_a, hw_full * 3))
            yhat = dr.matmul(U, ca)
        else:
            c = fit_view(self._Qt, y)                                  # [nb, hw*3]
            yhat = dr.matmul(self._Qm, c)
        r = y.array - yhat.array
        planes = _to_opponent_planes(c, self.n_funcs, hw_full)
        cw = wavelets.wp_decompose(C.TensorXf(planes, shape=(self.n_funcs * 3, btf.height,
                                                             btf.width, 1)),
                                   self.wavelet, self.depth).array
        e_b = dr.block_sum(cw * cw, self.hw)
        m_b = dr.block_reduce(dr.ReduceOp.Max, dr.abs(cw), self.hw) / mult_b
        sums = dr.block_sum(cw, self.hw)
        st = dr.concat([dr.sum(r * r), dr.sum(y.array * y.array), dr.max(y.array),
                        dr.max(m_b), dr.sum(dr.select(dr.isfinite(y.array), 0.0, 1.0))])
        dr.eval(cw, e_b, sums, st)
        return cw, e_b, sums, st

    def _batch_bases(self, ys):
        """The light functions of a batch of views ``ys`` (each ``[L, H, W, 3]``, ``K > 0``).

        Returns ``(per_view, M)``: per view ``(F, U, functions)`` and the
        batch's ``M`` as one flat array ``[view][n_a][K]``: the fit operator
        ``F = [Q^T; W^T; V^T]`` (``[n_funcs, L]``), the orthonormal basis
        ``U = [Q | W]`` of the span of the polynomials and the view's principal
        light functions ``V`` (``[L, n_a]``; ``W`` completes it, zero columns where
        ``V`` adds nothing), the ``K`` functions as stored (int16 lists of L
        values) and ``M = U^T V``.  ``V`` are the top-K
        eigenvectors of each view's light Gram matrix ``Y Y^T`` (all texels and
        channels), found for all views of the batch at once
        (:func:`encoder.subspace.batch_top_eigvecs`), then quantised as stored
        and made orthonormal exactly as the decoder does
        (:func:`pwt_mitsuba.pwtfile.tabulated_basis`); ``W``, ``U``, ``F`` and
        ``M`` are computed for the whole batch on the backend in double
        precision (:func:`encoder.subspace.batch_complete`).
        """
        from .subspace import batch_complete, batch_top_eigvecs
        L, K, nb, na, nf = self.btf.n_lights, self.K, self.nb, self.n_a, self.n_funcs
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
        if self._Q64 is None:
            self._Q64 = T64(F64([x for r in self.basis.Q for x in r]), shape=(L, nb))
        W = batch_complete(self._Q64, V)                                # Q^T W = 0
        # U = [Q | W] [c, L, n_a]; F = [U^T; V^T] [c, n_funcs, L]; M = U^T V [c, n_a, K]
        i = dr.arange(C.UInt32, c * L * na)
        b, r = i // (L * na), i % (L * na)
        l, j = r // na, r % na
        U = T64(dr.select(j < nb, dr.gather(F64, self._Q64.array, l * nb + dr.minimum(j, nb - 1)),
                          dr.gather(F64, W.array, (b * L + l) * K + dr.maximum(j, nb) - nb)),
                shape=(c, L, na))
        i = dr.arange(C.UInt32, c * nf * L)
        b, r = i // (nf * L), i % (nf * L)
        row, l = r // L, r % L
        F = dr.select(row < na, dr.gather(F64, U.array, (b * L + l) * na + dr.minimum(row, na - 1)),
                      dr.gather(F64, V.array, (b * L + l) * K + dr.maximum(row, na) - na))
        F = C.Float(F)
        U32 = C.Float(U.array)
        M = C.Float(dr.matmul(U, V, At=True).array)                     # [c][n_a][K]
        dr.eval(F, U32, M)
        out = [(C.TensorXf(_take_blocks(F, [v], nf * L), shape=(nf, L)),
                C.TensorXf(_take_blocks(U32, [v], L * na), shape=(L, na)), stored_all[v])
               for v in range(c)]
        return out, M

    # -- phase 2: rate-distortion ---------------------------------------------------
    def _quantise(self, cw, delta):
        band = dr.arange(C.UInt32, dr.width(cw)) // self.hw
        step = dr.gather(C.Float, self._mult, band % self.ns) * dr.opaque(C.Float, delta)
        q = dr.round(cw / step)
        return q, step, band

    def _chunk_stats(self, ci, delta):
        """Per band of a chunk at step delta: (quantisation error, estimated bits).

        Only bands that can be stored (polynomials and principal functions) are
        quantised; the completion functions ``W`` (never stored) get zeros.
        The bits are the empirical entropy of the band's quantised magnitudes
        (magnitudes beyond 63 escaped at ~2 log2|q| + 2 bits) plus a sign bit
        per non-zero integer.
        """
        cw = self.store.get(ci)
        nv_c = dr.width(cw) // self.n_elem
        nb_c = nv_c * self.n_bands
        # candidate elements: per view, [0, nb*3*ns*hw) and [n_a*3*ns*hw, n_elem)
        lo_n = self.nb * 3 * self.ns * self.hw
        gap = self.K * 3 * self.ns * self.hw
        per_v = self.n_elem - gap
        e = dr.arange(C.UInt32, nv_c * per_v)
        ve = e // per_v
        off = e - ve * per_v
        src = ve * self.n_elem + off + dr.select(off >= lo_n, gap, 0)
        x = dr.gather(C.Float, cw, src)
        sel = e // self.hw                             # candidate band, compact numbering
        step = dr.gather(C.Float, self._mult, (src // self.hw) % self.ns) * dr.opaque(C.Float,
                                                                                      delta)
        q = dr.round(x / step)
        err = x - q * step
        a = dr.abs(q)
        nz = a > 0.0
        esc = a > float(_MAG_BINS - 1)
        n_sel = dr.width(e) // self.hw
        # one pass: per-band sums by packet-local reduction (a band is hw consecutive
        # lanes), the magnitude histogram of the non-zero integers by atomics
        qerr_s = dr.zeros(C.Float, n_sel)
        nnz = dr.zeros(C.Float, n_sel)
        escb = dr.zeros(C.Float, n_sel)
        hist = dr.zeros(C.Float, n_sel * _MAG_BINS)
        dr.scatter_add(qerr_s, err * err, sel, mode=dr.ReduceMode.Local)
        dr.scatter_add(nnz, 1.0, sel, active=nz, mode=dr.ReduceMode.Local)
        dr.scatter_add(escb, 2.0 * dr.log2(dr.maximum(a, 1.0)) + 2.0, sel, active=esc,
                       mode=dr.ReduceMode.Direct)
        dr.scatter_add(hist, 1.0, sel * _MAG_BINS + dr.select(esc, 0, C.UInt32(a)), active=nz,
                       mode=dr.ReduceMode.Direct)
        dr.eval(qerr_s, nnz, escb, hist)
        inv = 1.0 / self.hw
        ent = dr.select(hist > 0, -hist * dr.log2(hist * inv), 0.0)
        n0 = self.hw - nnz
        # bits: entropy of the magnitudes (bin 0 = escape), a sign bit per non-zero
        # integer, escaped magnitudes' own bits
        bits_s = (dr.block_sum(ent, _MAG_BINS) + dr.select(n0 > 0, -n0 * dr.log2(n0 * inv), 0.0)
                  + nnz + escb)
        # back to the full band numbering (W bands: 0)
        j = dr.arange(C.UInt32, n_sel)
        dst = dr.gather(C.UInt32, src, j * self.hw) // self.hw
        qerr = dr.zeros(C.Float, nb_c)
        bits = dr.zeros(C.Float, nb_c)
        dr.scatter(qerr, qerr_s, dst)
        dr.scatter(bits, bits_s, dst)
        dr.eval(qerr, bits)
        return qerr, bits

    def _grid_stats(self, g):
        """:meth:`_chunk_stats` of every view at the grid step ``exp(g * STEP_GRID)``."""
        hit = self._stats_memo.get(g)
        if hit is not None:
            return hit
        delta = math.exp(g * STEP_GRID)
        if delta * 0.5 > self.maxabs:          # every coefficient quantises to 0
            out = self._zero_stats()
        else:
            parts = [self._chunk_stats(ci, delta) for ci in range(len(self.chunks))]
            if len(parts) == 1:
                out = parts[0]
            else:
                out = dr.concat([p[0] for p in parts]), dr.concat([p[1] for p in parts])
            self.n_stat_passes += 1
        if len(self._stats_memo) >= 24:
            self._stats_memo.pop(next(iter(self._stats_memo)))
        self._stats_memo[g] = out
        return out

    def _zero_stats(self):
        """Stats of a step at which every coefficient quantises to 0: error = energy."""
        band = dr.arange(C.UInt32, dr.width(self.E)) % self.n_bands
        k = band // (3 * self.ns)
        cand = (k < self.nb) | (k >= self.n_a)
        return dr.select(cand, self.E, 0.0), dr.zeros(C.Float, dr.width(self.E))

    def _stats(self, delta):
        """Per band of every view at step delta: (quantisation error, estimated bits).

        Measured at the grid steps ``exp(g * STEP_GRID)`` (memoised: the rate
        control revisits them) and interpolated in between: bits linearly and
        the error geometrically in ``log delta`` (rate and log distortion are
        nearly linear in it), so finding a step costs a few passes over the
        coefficients, not one per trial.
        """
        x = math.log(delta) / STEP_GRID
        if abs(x - round(x)) < 1e-9:             # a grid step (up to rounding)
            x = float(round(x))
        g0 = math.floor(x)
        t = x - g0
        q0, b0 = self._grid_stats(g0)
        if t < 1e-9:
            return q0, b0
        q1, b1 = self._grid_stats(g0 + 1)
        tt = dr.opaque(C.Float, t)
        bits = b0 + (b1 - b0) * tt
        pos = (q0 > 0) & (q1 > 0)
        geo = dr.exp2(dr.log2(dr.select(pos, q0, 1.0)) * (1.0 - tt)
                      + dr.log2(dr.select(pos, q1, 1.0)) * tt)
        qerr = dr.select(pos, geo, q0 + (q1 - q0) * tt)
        return qerr, bits

    def _choose(self, delta, qerr, bits, kappa):
        """Light basis per (view, subband, channel) minimising D + lambda R, for all views.

        The options of a band group are: pruned, the polynomials up to degree d
        (nested), and (``K > 0``) the view's first t principal light functions
        (nested).  Distortions are over the measured lights: the group's energy
        in the span ``U`` of all light functions of the view, minus what the kept
        coefficients represent, plus their quantisation error (both bases are
        orthonormal over the measured lights).  A view's principal functions cost
        their own bytes, so the number a view stores (``K_v``, the most any of its
        groups uses) is chosen per view by the same Lagrangian.

        Returns (degrees Int32 [view][subband][channel] (-1: not polynomial), pca
        counts Int32 (same layout), K_v per view (list), D, bytes, estimated bytes
        per view (list)).
        """
        lam = dr.opaque(C.Float, _LAMBDA * delta * delta)
        kap = dr.opaque(C.Float, kappa / 8.0)
        ns, K = self.ns, self.K
        nv = self.nv
        ng = nv * ns * 3
        g = dr.arange(C.UInt32, ng)
        v = g // (ns * 3)
        r = g - v * (ns * 3)
        s = r // 3
        ch = r - s * 3
        ws = dr.gather(C.Float, self._w, s)
        base = v * self.n_bands + ch * ns + s
        etot = dr.zeros(C.Float, ng)
        for k in range(self.n_a):
            etot += dr.gather(C.Float, self.E, base + k * 3 * ns)
        etot = etot * ws
        best_j, best_deg = C.Float(etot), dr.full(C.Int32, -1, ng)
        best_d, best_r = C.Float(etot), dr.zeros(C.Float, ng)
        if self.caps is not None:
            dcap = dr.gather(C.Int32, C.Int32(self.caps[0]), ch)
            tcap = dr.gather(C.Int32, C.Int32(self.caps[1]), ch)
        if self.basis_mode != "pca":
            tail = C.Float(etot)
            acc_d = dr.zeros(C.Float, ng)
            acc_r = dr.zeros(C.Float, ng)
            k = 0
            for deg in range(self.max_degree + 1):
                n_sh = self.cum[deg + 1] - self.cum[deg]
                for _ in range(n_sh):
                    b = base + k * 3 * ns
                    acc_d += ws * dr.gather(C.Float, qerr, b)
                    acc_r += kap * dr.gather(C.Float, bits, b) + _BAND_OVERHEAD
                    tail -= ws * dr.gather(C.Float, self.E, b)
                    k += 1
                if n_sh == 0:
                    continue
                dist = acc_d + dr.maximum(tail, 0.0)
                j = dist + lam * acc_r
                better = j < best_j
                if self.caps is not None:
                    better &= dcap >= deg
                best_j = dr.select(better, j, best_j)
                best_deg = dr.select(better, deg, best_deg)
                best_d = dr.select(better, dist, best_d)
                best_r = dr.select(better, acc_r, best_r)
        best_pca = dr.zeros(C.Int32, ng)
        kv = [0] * nv
        if K:
            # running best over the options allowed when the view stores kk functions
            run = [(best_j, best_deg, best_pca, best_d, best_r)]
            tail = C.Float(etot)
            acc_d = dr.zeros(C.Float, ng)
            acc_r = dr.zeros(C.Float, ng)
            for t in range(K):
                b = base + (self.n_a + t) * 3 * ns
                acc_d += ws * dr.gather(C.Float, qerr, b)
                acc_r += kap * dr.gather(C.Float, bits, b) + _BAND_OVERHEAD
                tail -= ws * dr.gather(C.Float, self.E, b)
                dist = acc_d + dr.maximum(tail, 0.0)
                j = dist + lam * acc_r
                bj, bdeg, bp, bd, br = run[-1]
                better = j < bj
                if self.caps is not None:
                    better &= tcap >= t + 1
                run.append((dr.select(better, j, bj), dr.select(better, -1, bdeg),
                            dr.select(better, t + 1, bp), dr.select(better, dist, bd),
                            dr.select(better, acc_r, br)))
            per_fn = kap * 8.0 * _BASIS_VALUE_BYTES * self.btf.n_lights
            jv = dr.concat([dr.block_sum(x[0], ns * 3) for x in run])
            dr.eval(jv)
            jh = _host(jv)
            lam_h = _LAMBDA * delta * delta
            per_fn_h = kappa * _BASIS_VALUE_BYTES * self.btf.n_lights
            for vi in range(nv):
                kv[vi] = min(range(K + 1), key=lambda kk: jh[kk * nv + vi] + lam_h * per_fn_h * kk)
            kvv = dr.gather(C.UInt32, C.UInt32(kv), v)
            best_deg, best_pca, best_d, best_r = run[0][1], run[0][2], run[0][3], run[0][4]
            for kk in range(1, K + 1):
                m = kvv == kk
                best_deg = dr.select(m, run[kk][1], best_deg)
                best_pca = dr.select(m, run[kk][2], best_pca)
                best_d = dr.select(m, run[kk][3], best_d)
                best_r = dr.select(m, run[kk][4], best_r)
            best_r = best_r + dr.gather(C.Float, C.Float(kv), v) * (per_fn / (ns * 3))
        tot = dr.concat([dr.sum(best_d), dr.block_sum(best_r, ns * 3)])
        dr.eval(best_deg, best_pca, tot)
        d_tot, *r_view = _host(tot)
        r_view = [r + _VIEW_OVERHEAD + ns * 3 * (0.35 if K else 0.25) for r in r_view]
        return best_deg, best_pca, kv, d_tot + self.resid_total, sum(r_view), r_view

    def planes_of(self, caps) -> int:
        """Coefficient planes the ``pwt`` BSDF stores at most under per-channel ``caps``."""
        return count_planes(self.cum, caps)

    def used_caps(self, degrees, pca):
        """The per-channel (degree, principal-function count) maxima of a solution."""
        return channel_maxima(_host(degrees, "int32"), _host(pca, "int32"))

    def limit_planes(self, delta, max_planes, kappa=1.0) -> dict:
        """Per-channel caps so the ``pwt`` BSDF stores at most ``max_planes`` planes.

        Greedy at step ``delta``: starting from the maxima the unconstrained
        solution uses, repeatedly lower the cap (a channel's polynomial degree
        or its number of principal functions) that raises the Lagrangian
        ``D + lambda R`` least per plane saved, then make any raise that still
        fits and lowers it.  ``max_planes="auto"`` keeps lowering only while
        the distortion at ``delta`` stays within ``AUTO_PLANES_LOSS`` of the
        unconstrained one (planes that are worth almost nothing).  Sets
        :attr:`caps` (later rate control respects them) and returns a summary.
        """
        auto = max_planes == "auto"
        self.caps = None
        qerr, bits = self._stats(delta)
        deg, pca, _, d, r, _ = self._choose(delta, qerr, bits, kappa)
        lam = _LAMBDA * delta * delta
        top = self.used_caps(deg, pca)          # what the unconstrained solution uses
        caps, j_now = top, d + lam * r
        start = self.planes_of(caps)
        d_limit = d * (1.0 + AUTO_PLANES_LOSS)

        def lagrangian(trial):
            """(D + lambda R, D) at ``delta`` under ``trial`` caps."""
            self.caps = trial
            _, _, _, d_, r_, _ = self._choose(delta, qerr, bits, kappa)
            return d_ + lam * r_, d_

        def moves(step):
            """Caps one step from ``caps`` (any channel, either kind), within range."""
            for ch in range(3):
                for kind, lowest in ((0, -1), (1, 0)):
                    trial = [list(caps[0]), list(caps[1])]
                    trial[kind][ch] += step
                    if lowest <= trial[kind][ch] <= top[kind][ch]:
                        yield trial

        while auto or self.planes_of(caps) > max_planes:
            best = None
            for trial in moves(-1):
                j, d_trial = lagrangian(trial)
                if auto and d_trial > d_limit:
                    continue
                cost = (j - j_now) / (self.planes_of(caps) - self.planes_of(trial))
                if best is None or cost < best[0]:
                    best = (cost, trial, j)
            if best is None:
                break
            _, caps, j_now = best
        if auto:
            max_planes = self.planes_of(caps)
        # a degree step frees several planes at once: spend what is left of the budget
        # on the raise that lowers the Lagrangian most per plane added
        while True:
            best = None
            for trial in moves(+1):
                if self.planes_of(trial) > max_planes:
                    continue
                j, _ = lagrangian(trial)
                gain = (j_now - j) / max(self.planes_of(trial) - self.planes_of(caps), 1)
                if gain > 0 and (best is None or gain > best[0]):
                    best = (gain, trial, j)
            if best is None:
                break
            _, caps, j_now = best
        self.caps = (list(caps[0]), list(caps[1]))
        return {"max_planes": "auto" if auto else int(max_planes), "planes_before": start,
                "planes": self.planes_of(self.caps),
                "max_degree_per_channel": list(self.caps[0]),
                "pca_per_channel": list(self.caps[1])}

    def subset(self, views) -> "PWTEncoder":
        """An analysed encoder that sees only ``views`` (their coefficients copied).

        Its rate model runs over that fraction of the coefficients: the rate
        control's first, rough round and the rate calibration use a sample of
        the views.  :meth:`close` it when done.
        """
        import copy
        views = sorted(set(int(v) for v in views))
        sub = copy.copy(self)
        sub.nv = len(views)
        nb_, ne = self.n_bands, self.n_elem
        # the sample's chunks hold at most cv views each, like the parent's: its passes
        # then need no more memory than the parent's (a 400^2 x 151^2 view is 60 MB)
        sub.store = _Store(sub.nv * ne * 4, self.spill_bytes)
        sub.chunks = [(g, min(g + self.cv, sub.nv)) for g in range(0, sub.nv, self.cv)]
        for j, (g0, g1) in enumerate(sub.chunks):
            parts = []
            for ci, (v0, v1) in enumerate(self.chunks):
                mine = [v - v0 for v in views[g0:g1] if v0 <= v < v1]
                if mine:
                    parts.append(_take_blocks(self.store.get(ci), mine, ne))
            arr = parts[0] if len(parts) == 1 else dr.concat(parts)
            dr.eval(arr)
            sub.store.put(j, arr)
        sub.E = _take_blocks(self.E, views, nb_)
        dr.eval(sub.E)
        if self.K:
            sub.M = _take_blocks(self.M, views, self.n_a * self.K)
            dr.eval(sub.M)
            sub.functions = [self.functions[v] for v in views]
        sub.resid = [self.resid[v] for v in views]
        sub.resid_total = sum(sub.resid)
        sub._stats_memo = {}
        sub.n_stat_passes = 0
        return sub

    def close(self):
        """Release the coefficient store (and its spill file)."""
        if hasattr(self, "store"):
            self.store.close()

    def estimate(self, delta, kappa=1.0):
        """(total distortion, total bytes) estimated at step ``delta``."""
        qerr, bits = self._stats(delta)
        _, _, _, d, r, _ = self._choose(delta, qerr, bits, kappa)
        return d, r + self.header_bytes

    def _kept_bands(self, degrees, pca):
        """Stored bands of a view in file order ([subband][channel][function])."""
        ns = self.ns
        out = []
        for s in range(ns):
            for ch in range(3):
                d, t = degrees[s * 3 + ch], pca[s * 3 + ch]
                ks = (range(self.n_a, self.n_a + t) if t else
                      range(self.cum[d + 1] if d >= 0 else 0))
                for k in ks:
                    out.append((k * 3 + ch) * ns + s)
        return out

    def encode_all(self, delta, kappa, label=None, *, views=None, exact=True, blocks=True):
        """Encode at step ``delta``: (blocks, exact distortion, choices per view, estimate).

        ``views`` restricts the work to some views (rate calibration on a
        sample); ``exact=False`` skips the distortion (returned as ``None``),
        ``blocks=False`` the entropy coding (blocks returned as ``None``).
        ``choices[v]`` is ``(degrees, pca counts)`` per (subband, channel);
        ``estimate`` is the model's bytes per returned view (for calibration).
        The exact distortion reconstructs the error of every light function's
        coefficient image (the polynomials and the completion ``W``; a band
        coded with principal functions contributes ``M`` times their
        dequantised coefficients).  Blocks are LZMA-compressed on a thread pool
        (LZMA releases the GIL).
        """
        import numpy as np
        qerr, bits = self._stats(delta)
        deg_arr, pca_arr, kv, _, _, r_view = self._choose(delta, qerr, bits, kappa)
        ns3 = self.ns * 3
        nv = self.nv
        want = list(range(nv)) if views is None else sorted(set(int(v) for v in views))
        wanted = set(want)
        degs_flat = _host(deg_arr, "int32")
        pcas_flat = _host(pca_arr, "int32")
        degs = [degs_flat[v * ns3:(v + 1) * ns3] for v in range(nv)]
        pcas = [pcas_flat[v * ns3:(v + 1) * ns3] for v in range(nv)]
        cum = C.Int32(self.cum)
        nbytes = (self.bits + 7) // 8
        futures, dist, coded = [], 0.0, 0
        prog = Progress(len(want), label or "pwt-encode: write",
                        enabled=self.progress and label is not None)
        pool = _pool() if blocks else None
        na, K = self.n_a, self.K
        for ci, (v0, v1) in enumerate(self.chunks):
            if not any(v0 <= v < v1 for v in want):
                continue
            cw = self.store.get(ci)
            q, step, band = self._quantise(cw, delta)
            # entropy coding first: LZMA (on the pool) runs while the exact distortion's
            # kernels do
            if blocks:
                qi = C.Int32(q)
                zz = C.UInt32((qi << 1) ^ (qi >> 31))
                dr.eval(zz)
                for v in range(v0, v1):
                    if v not in wanted:
                        continue
                    kept_b = self._kept_bands(degs[v], pcas[v])
                    if kept_b:
                        n = len(kept_b) * self.hw
                        p = dr.arange(C.UInt32, n)
                        j = p // self.hw
                        src = (dr.gather(C.UInt32, C.UInt32(kept_b), j) * self.hw
                               + (p - j * self.hw)
                               + (v - v0) * self.n_elem)
                        u = C.to_numpy(dr.gather(C.UInt32, zz, src), "uint32")
                        planes = b"".join(((u >> np.uint32(8 * i)) & np.uint32(255))
                                          .astype(np.uint8).tobytes() for i in range(nbytes))
                    else:
                        planes = b""
                    funcs = self.functions[v][:kv[v]] if K else ()
                    payload = pwt_payload(degs[v], planes, pcas[v], funcs)
                    futures.append(pool.submit(_block, payload))
                    del payload, planes
                    # at most a few views' payloads wait for the coder (a 400^2 x 151^2
                    # view's is tens of MB)
                    while len(futures) - coded > 2 * _POOL_WORKERS:
                        futures[coded].result()
                        coded += 1
                    prog.update()
            if exact:
                bl = dr.arange(C.UInt32, (v1 - v0) * self.n_bands)
                vl = bl // self.n_bands
                b = bl - vl * self.n_bands
                k = b // (3 * self.ns)
                ch = (b // self.ns) % 3
                s = b % self.ns
                g = (vl + v0) * ns3 + s * 3 + ch
                dg = dr.gather(C.Int32, deg_arr, g)
                pc = dr.gather(C.Int32, pca_arr, g)
                kept = (pc == 0) & (C.UInt32(k) < C.UInt32(dr.gather(C.Int32, cum, dg + 1)))
                kept |= (pc > 0) & (k >= na) & (C.Int32(k) - na < pc)
                mask = dr.gather(C.Float, dr.select(kept, 1.0, 0.0), band)
                deq = q * step * mask
                # error of the a-functions (first n_a) of every band of the chunk
                n_ae = (v1 - v0) * na * 3 * self.ns * self.hw
                e = dr.arange(C.UInt32, n_ae)
                per_v = na * 3 * self.ns * self.hw
                ve = e // per_v
                off = e - ve * per_v                      # within the view's a-part
                src = ve * self.n_elem + off
                err = dr.gather(C.Float, cw, src) - dr.gather(C.Float, deq, src)
                if K:
                    ka = off // (3 * self.ns * self.hw)
                    rest = off - ka * (3 * self.ns * self.hw)   # (ch, s, texel) offset
                    for t in range(K):
                        m = dr.gather(C.Float, self.M, ((ve + v0) * na + ka) * K + t)
                        dq = dr.gather(C.Float, deq, ve * self.n_elem
                                       + (na + t) * 3 * self.ns * self.hw + rest)
                        err -= m * dq
                img = wavelets.wp_reconstruct(
                    C.TensorXf(err, shape=((v1 - v0) * na * 3, self.ns, self.h, self.w, 1)),
                    self.wavelet)
                dv = dr.block_sum(img.array * img.array, per_v)
                dr.eval(dv)
                dist += sum(x for j, x in enumerate(_host(dv)) if v0 + j in wanted)
        out = [f.result() for f in futures] if blocks else None
        return (out, dist + self.resid_total if exact else None,
                [(degs[v], pcas[v]) for v in range(nv)], [r_view[v] for v in want])

    def header(self, delta):
        btf = self.btf
        T = [[float(f"{x:.12g}") for x in r] for r in self.basis.T]
        return pwt_header(name=btf.name, width=btf.width, height=btf.height,
                          view_dirs=btf.view_dirs, light_dirs=btf.light_dirs,
                          wavelet=self.wavelet, depth=self.depth, max_degree=self.max_degree,
                          basis=T, shells=self.basis.shells, step=delta,
                          subband_scale=self.mult, bits=self.bits, pca_max=self.K,
                          basis_mode=self.basis_mode,
                          cosine_included=btf.cosine_included,
                          meta=dict(btf.meta, encoder="pwt-encode"))

    def header_size(self):
        return 8 + 8 + len(header_bytes(self.header(1.0))) + 4 + 4 + 16


#: ``--max-planes auto``: planes are dropped while the distortion grows by at most this fraction
AUTO_PLANES_LOSS = 0.01


def count_planes(cum, caps) -> int:
    """Coefficient planes per view under per-channel ``caps = (degrees, principal counts)``.

    Degree d uses the first ``cum[d + 1]`` polynomials, t principal functions
    the first t (both nested), one plane each per channel.
    """
    dcap, tcap = caps
    return sum((cum[d + 1] if d >= 0 else 0) + t for d, t in zip(dcap, tcap))


def channel_maxima(degrees, pca):
    """Per opponent channel, the highest polynomial degree (-1: none) and the most
    principal functions any band uses; flat ``[..][subband][channel]`` host lists."""
    dcap, tcap = [-1, -1, -1], [0, 0, 0]
    for i, (d, t) in enumerate(zip(degrees, pca)):
        ch = i % 3
        if t > 0:
            tcap[ch] = max(tcap[ch], t)
        elif d >= 0:
            dcap[ch] = max(dcap[ch], d)
    return dcap, tcap


# -- driver ---------------------------------------------------------------------------
def _solve(f, goal, lo, hi, increasing, rtol=0.004, iters=24, guess=None):
    """Step ``delta`` in [lo, hi] with f(delta) <= goal, as close to ``goal`` as found.

    ``f`` is monotone in ``delta`` (distortion increases, bytes decrease).
    Illinois regula falsi on (log delta, log f), which converges in a few
    evaluations because rate and log distortion are nearly linear in log delta;
    it aims at the middle of the acceptance window goal * [1 - rtol, 1] so that
    it lands in the window from either side.  With a ``guess`` (the previous
    round's step), the bracket is first searched for around it (factors of 1.25
    either way), which saves most evaluations.  Returns an accepted step, else
    the feasible end of the final bracket.
    """
    lo_x, hi_x = math.log(lo), math.log(hi)

    def h(x):
        return math.log(max(f(math.exp(x)), 1e-300)) - math.log(goal)

    def ok(hv):
        return -rtol < hv <= 0.0

    def g(x):                                 # root at the window's middle
        hv = h(x)
        return hv, hv + 0.5 * rtol

    fe, ie = (lo_x, hi_x) if increasing else (hi_x, lo_x)
    if guess is not None and lo < guess < hi:
        x0, step = math.log(guess), math.log(1.25)
        h0, g0 = g(x0)
        if ok(h0):
            return math.exp(x0)
        sgn = 1.0 if increasing else -1.0      # direction of increasing g
        d = -sgn if g0 > 0 else sgn            # walk toward g = 0
        x1, h1, g1 = x0, h0, g0
        for _ in range(12):
            x1 = min(max(x1 + d * step, lo_x), hi_x)
            h1, g1 = g(x1)
            if ok(h1):
                return math.exp(x1)
            if (g1 > 0) != (g0 > 0) or x1 in (lo_x, hi_x):
                break
            x0, h0, g0 = x1, h1, g1
        if (g1 > 0) != (g0 > 0):
            (fe, gf), (ie, gi) = ((x0, g0), (x1, g1)) if g0 <= 0 else ((x1, g1), (x0, g0))
        elif x1 in (lo_x, hi_x):               # the answer is an end of [lo, hi]
            return math.exp(x1)
        else:
            guess = None                       # not bracketed nearby: search [lo, hi]
    if guess is None or not lo < guess < hi:
        hf, gf = g(fe)
        _, gi = g(ie)
        if gf > 0 or ok(hf):                   # even the feasible extreme is (about) at goal
            return math.exp(fe)
        if gi <= 0:                            # even the infeasible extreme is feasible
            return math.exp(ie)
    side = 0
    for _ in range(iters):
        m = fe - gf * (ie - fe) / (gi - gf) if gi != gf else 0.5 * (fe + ie)
        if not min(fe, ie) < m < max(fe, ie):
            m = 0.5 * (fe + ie)
        hm, gm = g(m)
        if ok(hm):
            return math.exp(m)
        if gm <= 0:
            fe, gf = m, gm
            if side == -1:
                gi *= 0.5
            side = -1
        else:
            ie, gi = m, gm
            if side == 1:
                gf *= 0.5
            side = 1
        if abs(ie - fe) < 1e-6:
            break
    return math.exp(fe)


def encode_pwt(btf: BTF, path, *, target: Target | None = None, wavelet="cdf97", depth=None,
               max_degree=6, bits=16, basis="auto", pca_components=None, max_planes=None,
               progress=True, inputs=(), spill_bytes=1 << 30) -> dict:
    """Encode ``btf`` into a ``.pwt`` file at ``path``; returns a report dict.

    The report holds ``bytes`` (file size), ``budget_bytes`` (size targets),
    ``ptm_rgb_bytes``, ``mse``/``rmse``/``psnr`` over the measured lights
    (exact, computed from the written coefficients), ``delta``, the degree
    histogram, per-subband ``importance`` and ``timings``.

    ``max_degree="auto"`` chooses the highest polynomial degree by held-out
    lights (:func:`encoder.degree.select_max_degree`): the degree whose fit
    predicts unmeasured lights best, which is what rendering needs (a high
    degree lowers the error at the measured lights but oscillates between
    them); the report then holds ``degree_selection``.

    ``max_planes`` is a render budget: the ``pwt`` BSDF's lookup cost grows
    with the coefficient planes it stores per view (one per light function
    and colour channel any band uses), so with ``max_planes`` the encoder caps,
    per colour channel, the polynomial degree and the number of principal
    functions until at most that many planes remain (greedy, by the smallest
    rate-distortion loss per plane saved; :meth:`PWTEncoder.limit_planes`),
    then runs the rate control within those caps; ``max_planes="auto"`` drops
    only planes whose loss is negligible (the distortion grows by at most
    ``AUTO_PLANES_LOSS``, 1 %, at the step the rate control starts from).
    The report's ``planes`` is what the file's bands use.

    Raises :class:`BTFError` with a clear message when a quality target cannot
    be met (e.g. the max-degree fit alone is too coarse) or a size budget is
    smaller than the smallest possible file.
    """
    if max_planes is not None and max_planes != "auto":
        if not isinstance(max_planes, int) or max_planes < 1:
            raise BTFError(getattr(btf, "path", None),
                           f"--max-planes {max_planes} must be 'auto' or at least 1")
    target = target or Target("ratio", 0.25)
    t_start = time.perf_counter()
    degree_selection = None
    if max_degree == "auto" and basis != "pca":      # (pca: PWTEncoder fits degree 0)
        from .degree import select_max_degree
        max_degree, degree_selection = select_max_degree(btf)
    if pca_components is None and basis != "poly":
        pca_components = default_pca_components(btf, target)
    enc = PWTEncoder(btf, wavelet=wavelet, depth=depth, max_degree=max_degree, bits=bits,
                     basis=basis, pca_components=pca_components, spill_bytes=spill_bytes,
                     progress=progress)
    try:
        enc.analyse()
        ptm = ptm_rgb_bytes(btf)
        n = enc.n_values
        lo = max(enc.maxabs / (2 ** (enc.bits - 1) - 2), 1e-30)
        hi = max(enc.maxabs * 4.0, lo * 2)
        # on the rate control's grid: an end of the search range costs one pass, not two
        lo = math.exp(math.ceil(math.log(lo) / STEP_GRID) * STEP_GRID)
        hi = math.exp(math.ceil(math.log(hi) / STEP_GRID) * STEP_GRID)
        resid = enc.resid_total
        t_rc = time.perf_counter()
        report = {"target": {"kind": target.kind, "value": target.value}}
        if target.is_size:
            budget = int(target.value if target.kind == "size" else target.value * ptm)
            report["budget_bytes"] = budget
            # the rate model's scale kappa is calibrated on a sample of views (real LZMA
            # bytes), then every round encodes all views; the size is the real file's
            nv = btf.n_views
            sample = list(range(0, nv, max(2, nv // 16))) if nv >= 16 else None
            kappa, best, delta = 1.0, None, None
            if max_planes is not None:
                d0 = _solve(lambda x: enc.estimate(x)[1], budget * 0.99, lo, hi,
                            increasing=False, rtol=0.03)
                report["plane_limit"] = enc.limit_planes(d0, max_planes)
            sub = enc.subset(sample) if sample is not None else None
            try:
                if sub is not None:
                    # first, rough round on the sample's own rate model (its bytes scaled
                    # to all views; a fraction of the passes' cost), then kappa from the
                    # real LZMA bytes of the sample's blocks
                    hdr, scale = enc.header_bytes, nv / len(sample)

                    def sample_bytes(x):
                        return (sub.estimate(x, kappa)[1] - hdr) * scale + hdr

                    delta = _solve(sample_bytes, budget * 0.99, lo, hi, increasing=False,
                                   rtol=0.03)
                    enc.timings["rc_sample_solve_s"] = time.perf_counter() - t_rc
                    blks, _, _, est_v = sub.encode_all(delta, kappa, exact=False)
                    enc.timings["rc_sample_encode_s"] = time.perf_counter() - t_rc
                    kappa *= max(sum(len(b_) + 20 for b_ in blks), 1) / max(sum(est_v), 1)
                rounds = report["rate_rounds"] = []
                for _round in range(8):
                    if sub is not None:
                        # the step the sample's model gives with this round's kappa is
                        # where the full model's search starts: each grid step the search
                        # walks across costs a pass over every view's coefficients
                        delta = _solve(sample_bytes, budget * 0.99, lo, hi, increasing=False,
                                       guess=delta, rtol=0.03)
                    delta = _solve(lambda x: enc.estimate(x, kappa)[1], budget * 0.99, lo, hi,
                                   increasing=False, guess=delta, rtol=0.004)
                    enc.timings[f"rc_round{_round}_solve_s"] = time.perf_counter() - t_rc
                    blocks, dist, degs, est_v = enc.encode_all(delta, kappa)
                    enc.timings[f"rc_round{_round}_encode_s"] = time.perf_counter() - t_rc
                    size = enc.header_bytes + sum(len(b_) + 20 for b_ in blocks)
                    rounds.append({"delta": delta, "kappa": kappa, "bytes": size,
                                   "estimated_bytes": enc.header_bytes + sum(est_v)})
                    if size <= budget and (best is None or dist < best[1]):
                        best = (delta, dist, blocks, degs, size)
                    if best is not None and size >= 0.975 * budget:
                        break
                    if size <= budget and (delta <= lo * (1.0 + 1e-9) or (
                            len(rounds) > 1 and delta == rounds[-2]["delta"])):
                        # the finest step --bits allows, or a step the corrected model
                        # repeats: another round would write the same file
                        break
                    kappa *= max(size - enc.header_bytes, 1) / max(sum(est_v), 1)
            finally:
                if sub is not None:
                    report["sample_stat_passes"] = sub.n_stat_passes
                    sub.close()
            if best is None:
                # fall back: coarsen until it fits (all-pruned is the smallest file)
                delta = hi
                blocks, dist, degs, _ = enc.encode_all(delta, kappa)
                size = enc.header_bytes + sum(len(b_) + 20 for b_ in blocks)
                if size > budget:
                    raise BTFError(path, f"the size budget of {budget} bytes is below the "
                                         f"smallest possible .pwt of this BTF ({size} bytes: "
                                         f"header, direction tables and one mean per view)")
                best = (delta, dist, blocks, degs, size)
            delta, dist, blocks, degs, _ = best
        else:
            if target.kind == "psnr":
                dmax = n * enc.peak ** 2 / 10 ** (target.value / 10.0)
            elif target.kind == "rmse":
                dmax = n * target.value ** 2
            else:
                dmax = (1.0 - target.value) * enc.energy
            if resid > dmax:
                got = _quality(resid, n, enc.peak, enc.energy)
                what = (f"degree-{enc.max_degree} polynomial fit" if not enc.K else
                        f"fit by degree-{enc.max_degree} polynomials and {enc.K} principal "
                        f"light functions")
                raise BTFError(btf.path, f"cannot reach --{target.kind} {target.value:g}: the "
                                         f"{what} alone gives {got[target.kind]:.6g}; raise "
                                         f"--max-degree" + (" or --pca-components" if enc.K
                                                            else ""))
            if max_planes is not None:
                d0 = _solve(lambda x: enc.estimate(x)[0], dmax, lo, hi, increasing=True,
                            rtol=0.03)
                report["plane_limit"] = enc.limit_planes(d0, max_planes)
            # rounds check the exact distortion only; the blocks are coded once at the end
            rho = 1.0
            delta = None
            for _round in range(6):
                goal = resid + (dmax - resid) * rho
                delta = _solve(lambda x: enc.estimate(x)[0], goal, lo, hi, increasing=True,
                               guess=delta)
                _, dist, degs, _ = enc.encode_all(delta, 1.0, blocks=False)
                if dist <= dmax * (1 + 1e-6):
                    break
                if delta <= lo * 1.0001:
                    got = _quality(dist, n, enc.peak, enc.energy)
                    hint = ("raise --bits" if not enc.K else
                            "each subband uses one light basis (polynomials or principal "
                            "functions); raise --max-degree or --pca-components, or --bits")
                    if enc.caps is not None:
                        hint += ", or --max-planes"
                    raise BTFError(btf.path, f"cannot reach --{target.kind} {target.value:g} "
                                             f"with --bits {enc.bits}: best is "
                                             f"{got[target.kind]:.6g}; {hint}")
                est_d = enc.estimate(delta)[0]
                rho *= max(min((est_d - resid) / max(dist - resid, 1e-300), 1.0), 0.05) * 0.98
            else:
                got = _quality(dist, n, enc.peak, enc.energy)
                raise BTFError(btf.path, f"cannot reach --{target.kind} {target.value:g}: best "
                                         f"reached {got[target.kind]:.6g}")
            blocks = enc.encode_all(delta, 1.0, exact=False)[0]
        enc.timings["rate_control_s"] = time.perf_counter() - t_rc
        size = write_pwt(path, enc.header(delta), blocks, inputs=[btf.path, *inputs])
        report.update(_quality(dist, n, enc.peak, enc.energy))
        hist, uses = {}, {"poly": 0, "pca": 0, "pruned": 0}
        for dg, pc in degs:
            for d, t in zip(dg, pc):
                key = f"pca{t}" if t else str(d)
                hist[key] = hist.get(key, 0) + 1
                uses["pca" if t else ("poly" if d >= 0 else "pruned")] += 1
        report.update({
            "path": os.fspath(path), "bytes": size, "ptm_rgb_bytes": ptm,
            "planes": enc.planes_of(channel_maxima([d for dg, _ in degs for d in dg],
                                                   [t for _, pc in degs for t in pc])),
            "ratio_vs_ptm_rgb": size / ptm, "delta": delta, "wavelet": enc.wavelet,
            "depth": enc.depth, "max_degree": enc.max_degree, "bits": enc.bits,
            "degree_histogram": dict(sorted(hist.items())), "basis": enc.basis_mode,
            "pca_components": enc.K, "basis_use": uses,
            "fit_residual_mse": resid / n, "peak": enc.peak,
            "importance": enc.importance,
            "degree_selection": degree_selection,
        })
        enc.timings["total_s"] = time.perf_counter() - t_start
        report["timings"] = dict(enc.timings)
        report["stat_passes"] = enc.n_stat_passes
        return report
    finally:
        enc.close()


def _quality(dist, n, peak, energy) -> dict:
    mse = max(dist, 0.0) / n
    rmse = math.sqrt(mse)
    psnr = float("inf") if mse == 0 else 10.0 * math.log10(peak * peak / mse)
    return {"mse": mse, "rmse": rmse, "psnr": psnr,
            "energy": 1.0 - max(dist, 0.0) / energy if energy > 0 else 1.0}
