"""Principal planes: a compressed BTF's views at their best rank, what the ``pwt`` BSDF renders.

A ``.pwt`` view is ``p`` coefficient planes ``X`` ``[p, H*W]`` (light functions x colour
channels, :mod:`pwt_mitsuba.planes`) and a light basis; at the ``L`` measured lights its
RGB values are ``Y = A X`` ``[3L, H*W]`` (row ``l*3 + c``), with ``A`` ``[3L, p]`` the
basis functions at the lights (:meth:`~pwt_mitsuba.kinds.base.Kind.light_factors`) times
the kind's colour transform -- exactly what ``pwt-eval`` scores.  Rendering needs
``Y``, not ``X``, and ``Y`` is close to low rank: per view,

* ``G = X X^T`` ``[p, p]`` (Dr.Jit ``matmul`` over the texels), then the top
  eigenvectors ``U`` ``[3L, k]`` of ``H = Y Y^T = A G A^T`` by orthogonal iteration
  (``H`` is never formed: ``H V = A (G (A^T V))``), batched over views, with a block of
  :data:`BLOCK` columns whose first ``k`` are used (orthogonal iteration keeps the
  columns nested, so every ``k <= BLOCK`` is served by one solve);
* principal planes ``P = U^T Y = R X`` ``[k, H*W]``, ``R = U^T A`` ``[k, p]``.  ``H``
  is centred (the planes' means over the texels taken out of ``G``), so the model is
  affine: ``U P`` plus a per-light :func:`offset`, the mean outside ``U``'s span, which
  the table's bias column holds at no cost -- the best rank-``k`` affine approximation
  of ``Y`` that the iteration found; its error ``trace(H) - sum_j u_j^T H u_j`` is known
  without forming it (:attr:`Principal.captured`, :attr:`Principal.total`).

The ``pwt`` BSDF stores ``P`` as 8-bit planes (:func:`quantise`: per view and plane a
range ``[lo, lo + s]`` over every stored mip level, so ``P ~ lo + s q / 255``) and a
table per view and measured light, ``3 (k + 1)`` values: ``U diag(s)`` (each plane's
weight at full level) and the bias ``U lo`` (:func:`table_rows`).  A lookup blends the
table rows of its 3 light corners (as the ground truth blends its measured lights), the
8-bit planes of its 4 texels, and forms ``bias + T q / 255``: ``k`` bytes per texel
instead of 2 ``p`` (half floats).

Kinds that store their planes as wavelet packets (``pwt``:
:meth:`~pwt_mitsuba.kinds.base.Kind.view_packets`) are solved without synthesising
their ``p`` planes: ``G`` is taken from the packets, each subband weighted by its
synthesis energy (:func:`packet_gram`; exact for Haar, a subspace within 0.05-1.4 % of
the exact one's truncation energy for CDF 9/7), and since the synthesis is linear,
``P = synthesis(R Xc)`` synthesises ``k`` planes instead of ``p``
(:func:`packet_planes`).  The encoder measures that subspace's energies with the
exact Gram (``solve_gram(..., G_eval=)``).

The encoder chooses ``k`` (:func:`choose_rank`, stored in the header's ``render`` field,
:func:`render_field`), from the same solve run over the written file.  Where the file
has room, the header also stores the subspace (version 2): per view the columns
``W = G_c A^T U_k`` (:func:`rotation_columns`; float16, or range coded like the
bands of a range-coded file: :func:`encode_rotation`), from
which the plugin takes ``U = cholqr(A W)`` (:func:`solve_rotation`) in one read of each
view, no Gram and no solve; the encoder measures its choice with exactly those rounded
columns.  Without them the plugin solves again at load (deterministic: the same code and
sizes give the same ``U``).

Example
-------
>>> from pwt_mitsuba import compute as C
>>> X = C.TensorXf(C.Float([1.0, 2.0, 3.0, 4.0, 2.0, 4.0, 6.0, 8.0]), shape=(1, 2, 4))
>>> A = C.TensorXf64(C.Float64([1.0, 0.0, 0.0, 1.0, 1.0, 1.0]), shape=(1, 3, 2))
>>> pr = solve(X, A)
>>> pr.rank(), round(pr.captured[0][0] / pr.total[0], 6)     # X has rank 1
(1, 1.0)
>>> P = planes(pr, X, 1)
>>> Y = [1.0, 2.0, 3.0, 4.0, 2.0, 4.0, 6.0, 8.0, 3.0, 6.0, 9.0, 12.0]
>>> U = [pr.column(0, r, 0) for r in range(3)]
>>> b = offset(pr, 1)                                          # the mean outside U's span
>>> max(abs(U[r] * float(P.array[t]) + float(b[r]) - Y[r * 4 + t])
...     for r in range(3) for t in range(4)) < 1e-5
True
"""

from __future__ import annotations

import math

import drjit as dr

from . import compute as C
from . import linalg
from .errors import BTFError
from .subspace import cholqr
from .wavelets import packet_depth

__all__ = ["RANKS", "DEFAULT_RANK", "BLOCK", "ITERATIONS", "UNORM", "is_linear",
           "colour_matrix", "system", "decode", "decode_packets", "Chunk", "read_chunk", "gram", "packet_gram",
           "synthesise",
           "solve", "solve_gram", "centre", "plane_means", "packet_means", "Principal",
           "offset", "rotation", "planes", "packet_planes", "quantise", "quantise_views",
           "table_rows", "store_bytes", "packet_words", "render_field", "read_render_field", "choose_rank",
           "rotation_columns", "solve_rotation", "encode_rotation", "decode_rotation",
           "rotation_bytes", "rotation_rounded", "rotation_format", "first_columns",
           "chunks_of"]

#: the ranks a file may ask for (multiples of 4: 4 bytes of 8-bit planes per 32-bit word)
RANKS = (4, 8, 12, 16)
#: the rank of files whose header has no ``render`` field (written before it existed)
DEFAULT_RANK = 8
#: columns of the orthogonal iteration (every rank <= BLOCK - 4 served by one solve)
BLOCK = 20
#: steps of the orthogonal iteration
ITERATIONS = 24
#: levels of an 8-bit plane (UNORM)
UNORM = 255
#: the newest header ``render`` field version this module reads (2: with a rotation)
RENDER_VERSION = 2
#: how a ``render`` field's ``rotation`` stores its values (:func:`encode_rotation`):
#: float16 (files whose bands are LZMA2-coded) or, where the bands are range coded, the
#: same range coder (:mod:`pwt_mitsuba.kinds.rangecode`) on the columns as integers of
#: :data:`ROTATION_SCALE` (:func:`rotation_format` picks by the file's codec)
ROTATION_FORMAT = "float16-le-base64"
ROTATION_RANGE_FORMAT = "range-laplace-v2-base64"
ROTATION_FORMATS = (ROTATION_FORMAT, ROTATION_RANGE_FORMAT)
#: a range-coded rotation's value ``w`` (a column scaled to a largest magnitude of 1) is
#: the integer ``round(w * ROTATION_SCALE)``: steps of 2^-12, as fine as float16's
#: between 1/4 and 1/2 (finer above, coarser below)
ROTATION_SCALE = 4095
#: band values one matmul of :func:`packet_gram` reads
GRAM_LANES = 1 << 22
#: the counts a (view, subband)'s held planes are padded to (:func:`packet_gram`)
PAD_ROWS = (1, 2, 4, 8, 12, 16, 24, 32, 48, 64)
#: views solved at once hold at most this many bytes of float32 planes
CHUNK_BYTES = 128 << 20


def is_linear(kind) -> bool:
    """Whether ``kind``'s value is linear in its planes (``ptm-lrgb``, luminance times
    colour, is not; it renders from its coefficient planes)."""
    return kind.stochastic_groups is None


def colour_matrix(kind) -> list:
    """``M[c][j]``: RGB channel ``c`` of colour accumulator ``j`` (``kind.to_rgb`` is
    linear)."""
    nc = kind.plane_layout()["n_colour"]
    cols = [kind.to_rgb([1.0 if i == j else 0.0 for i in range(nc)]) for j in range(nc)]
    return [[float(cols[j][c]) for j in range(nc)] for c in range(3)]


def chunks_of(n_views: int, view_bytes: int, limit: int = CHUNK_BYTES) -> list:
    """Ranges ``(v0, v1)`` of views solved together (at most ``limit`` bytes of planes)."""
    per = max(1, min(n_views, limit // max(1, view_bytes)))
    return [(v0, min(n_views, v0 + per)) for v0 in range(0, n_views, per)]


def system(kind, views, plane_ids, factors=None):
    """``A`` ``[V, 3L, p]`` (float64): RGB at the measured lights of the planes
    ``plane_ids`` of each of ``views`` (``factors``: their
    :meth:`~pwt_mitsuba.kinds.base.Kind.light_factors`, when the caller has read them)."""
    nc = kind.plane_layout()["n_colour"]
    L = kind.n_lights
    arrs, nb = [], None
    for n_, i in enumerate(views):
        F = kind.light_factors(i) if factors is None else factors[n_]
        nb = F.shape[1]
        arrs.append(F.array)
    F = C.Float64(dr.concat(arrs) if len(arrs) > 1 else arrs[0])           # [V, L, nb]
    M = colour_matrix(kind)
    V, p = len(views), len(plane_ids)
    rows = 3 * L
    idx = dr.arange(C.UInt32, V * rows * p)
    v = idx // (rows * p)
    rem = idx - v * (rows * p)
    r = rem // p
    j = rem - r * p
    pid = dr.gather(C.UInt32, C.UInt32(list(plane_ids)), j)
    basis, acc = pid // nc, pid % nc
    l, c = r // 3, r % 3
    m = dr.gather(C.Float64, C.Float64([M[cc][jj] for cc in range(3) for jj in range(nc)]),
                  c * nc + acc)
    val = dr.gather(C.Float64, F, (v * L + l) * nb + basis) * m
    return C.TensorXf64(val, shape=(V, rows, p))


def _checked_planes(t, i, keep, n_planes: int, path, check: bool = True):
    """View ``i``'s planes (or packets) ``t`` ``[n_planes, ...]``: non-finite values
    refused (when ``check``), the rows ``keep`` taken (all of them: ``t`` itself),
    evaluated (flat)."""
    if check and not C.all_finite(t):
        raise BTFError(path, f"view {i}: the coefficient planes have non-finite "
                             "(NaN/Inf) values")
    a = t.array
    p = dr.width(keep)
    if p != n_planes:
        n = dr.width(a) // n_planes
        idx = dr.arange(C.UInt32, p * n)
        a = dr.gather(C.Float, a, dr.gather(C.UInt32, keep, idx // n) * n + idx % n)
    dr.eval(a)
    return a


def decode(kind, views, plane_ids, path=None):
    """The planes ``plane_ids`` of ``views``: ``[V, p, H*W]`` float32 (non-finite values
    refused)."""
    hw = kind.width * kind.height
    n_planes = kind.plane_layout()["n_planes"]
    keep = C.UInt32(list(plane_ids))
    arrs = [_checked_planes(kind.view_planes(i), i, keep, n_planes, path) for i in views]
    return C.TensorXf(dr.concat(arrs) if len(arrs) > 1 else arrs[0],
                      shape=(len(views), len(plane_ids), hw))


class Principal:
    """The solve of a batch of views (:func:`solve`).

    ``U`` ``[V, 3L, BLOCK]`` (float64, orthonormal columns, zero columns where a view's
    values have lower rank), ``A`` the system, ``ybar`` ``[V, 3L]`` the views' mean
    values over their texels (``None``: not centred), ``captured[v][j] = u_j^T H u_j``
    and ``total[v] = trace(H)`` (host floats; ``None`` when not measured: the plugin's
    load, :func:`solve_rotation` without a Gram), ``H`` the centred ``Y Y^T``.  The model
    of a view is affine: ``Y ~ ybar 1^T + U_k (P - U_k^T ybar 1^T)`` with ``P = U_k^T Y``
    (:func:`planes`), i.e. ``U_k P`` plus the :func:`offset` ``(I - U_k U_k^T) ybar``.
    """

    def __init__(self, U, A, captured, total, ybar=None):
        self.U, self.A, self.captured, self.total = U, A, captured, total
        self.ybar = ybar
        self._offsets = {}          # offset() per rank

    @property
    def n_views(self) -> int:
        return self.U.shape[0]

    def column(self, v: int, row: int, j: int) -> float:
        """``U[v, row, j]`` (host float; for tests and small checks)."""
        _, rows, m = self.U.shape
        return float(self.U.array[(v * rows + row) * m + j])

    def views(self, v0: int, v1: int) -> "Principal":
        """The solve of views ``v0 .. v1 - 1`` alone (the same columns, system and
        energies; the views are solved independently)."""
        V, rows, m = self.U.shape
        p = self.A.shape[2]

        def rows_of(a, n):
            return dr.gather(type(a), a, v0 * n + dr.arange(C.UInt32, (v1 - v0) * n))
        U = C.TensorXf64(rows_of(self.U.array, rows * m), shape=(v1 - v0, rows, m))
        A = C.TensorXf64(rows_of(self.A.array, rows * p), shape=(v1 - v0, rows, p))
        ybar = None if self.ybar is None else rows_of(self.ybar, rows)
        dr.eval(U, A, ybar)
        return Principal(U, A, None if self.captured is None else self.captured[v0:v1],
                         None if self.total is None else self.total[v0:v1], ybar)

    def rank(self, tol: float = 1e-9) -> int:
        """The largest number of columns any view fills (energy above ``tol`` x its total)."""
        out = 0
        for cap, tot in zip(self.captured, self.total):
            out = max(out, sum(1 for x in cap if x > tol * max(tot, 1e-300)))
        return out

    def residual(self, k: int) -> float:
        """``sum_v |Y_v - U_k P_v - offset_v 1^T|^2``: the rank-``k`` affine model's
        truncation energy of the batch."""
        return sum(max(0.0, t - math.fsum(c[:k])) for c, t in zip(self.captured, self.total))


def offset(pr: Principal, k: int):
    """``(I - U_k U_k^T) ybar`` ``[V, 3L]`` (float64): what the rank-``k`` planes add to
    ``U_k P`` at every texel (zeros when the solve was not centred)."""
    V, rows, _ = pr.U.shape
    if pr.ybar is None:
        return dr.zeros(C.Float64, V * rows)
    if k in pr._offsets:
        return pr._offsets[k]
    Uk = first_columns(pr.U, k)
    yb = C.TensorXf64(pr.ybar, shape=(V, rows, 1))
    proj = dr.matmul(Uk, dr.matmul(Uk, yb, At=True))               # [V, 3L, 1]
    out = pr.ybar - proj.array
    dr.eval(out)
    pr._offsets[k] = out
    return out


def plane_means(X):
    """Mean over the texels of each plane ``[V, p]`` (float64, flat) of ``X`` ``[V, p, n]``."""
    V, p, n = X.shape
    return C.block_sum(C.Float64(X.array), n) / n


def packet_means(Xc, wavelet: str, bands):
    """:func:`plane_means` of the planes packets ``Xc`` synthesise: the low-pass band's
    mean over the wavelet's DC gain to the depth
    (:func:`~pwt_mitsuba.wavelets.lowpass_gain`)."""
    V, p, _ = Xc.shape
    return _low_means(Xc.array, None, V, p, wavelet, bands)


def _low_means(x, row, V: int, p: int, wavelet: str, bands):
    """:func:`packet_means` of ``V`` views of ``p`` planes whose band ``b`` is the run
    ``row[b]`` of ``x`` (``row`` ``None``: run ``b``, dense packets)."""
    from .wavelets import lowpass_gain
    S, h, w = bands
    depth = packet_depth(S)
    hb = h * w
    idx = dr.arange(C.UInt32, V * p * hb)
    r = idx // hb
    band = r * S                                       # subband 0 of each plane
    run = band if row is None else dr.gather(C.UInt32, row, band)
    low = dr.gather(C.Float, x, run * hb + (idx - r * hb))
    return C.block_sum(C.Float64(low), hb) * (1.0 / (lowpass_gain(wavelet) ** depth * hb))


def _start(n: int, m: int):
    """A fixed, smooth, orthonormal start block ``[n, m]`` (host rows)."""
    cols = linalg.orthonormalize([[math.cos(math.pi * (i + 0.5) * j / n) for i in range(n)]
                                  for j in range(m)])
    return [cols[j][i] if j < len(cols) else 0.0 for i in range(n) for j in range(m)]


def gram(X):
    """``G = X X^T`` ``[V, p, p]`` (float64) of planes ``X`` ``[V, p, H*W]``."""
    V, p, _ = X.shape
    G = dr.matmul(X, X, Bt=True)                                   # [V, p, p] float32
    G = C.TensorXf64(C.Float64(G.array), shape=(V, p, p))
    dr.eval(G)
    return G


def decode_packets(kind, views, plane_ids, path=None):
    """The planes ``plane_ids`` of ``views`` as wavelet packets
    (:meth:`~pwt_mitsuba.kinds.base.Kind.view_packets`): ``(Xc [V, p, S*h*w], wavelet,
    (S, h, w))``, or ``None`` when the kind stores its planes as images."""
    chunk = read_chunk(kind, views, plane_ids, path)
    return None if chunk.wavelet is None else (chunk.X, chunk.wavelet, chunk.bands)


class Chunk:
    """What :func:`read_chunk` read of a run of views: the system ``A`` and the planes
    ``X`` ``[V, p, n]`` -- images (``wavelet`` ``None``, ``n = H*W``) or wavelet
    packets (``n = S*h*w``, ``bands = (S, h, w)``).  Packets read from their stored
    bands alone (``stored``: ``(values, row)``, the bands ``held`` one ``h*w`` run
    each in that order then a zero run, and ``row[band]`` a band's run, the zero run
    for bands not held) are made dense only when ``X`` is asked for."""

    def __init__(self, A, X, wavelet, bands, held=None, stored=None, shape=None):
        self.A, self._X, self.wavelet, self.bands, self.held = A, X, wavelet, bands, held
        self.stored = stored
        self.shape = tuple(X.shape) if X is not None else tuple(shape)

    @property
    def X(self):
        if self._X is None:
            values, _ = self.stored
            V, p, n = self.shape
            hb = self.bands[1] * self.bands[2]
            flat = dr.zeros(C.Float, V * p * n)
            if self.held:
                lane = dr.arange(C.UInt32, len(self.held) * hb)
                r = lane // hb
                dr.scatter(flat, dr.gather(C.Float, values, lane),
                           dr.gather(C.UInt32, C.UInt32(self.held), r) * hb + (lane - r * hb))
            self._X = C.TensorXf(flat, shape=self.shape)
        return self._X

    @property
    def packets(self):
        return (self.X, self.wavelet, self.bands)

    def nonzero_planes(self) -> list:
        """Indices (into the chunk's planes) of the planes non-zero in some view: from the
        stored bands for packets, from the values for images."""
        V, p, n = self.shape
        if self.held is not None:
            S = self.bands[0]
            return sorted({(b // S) % p for b in self.held})
        m = dr.block_reduce(dr.ReduceOp.Max, dr.abs(self.X.array), n)     # [V * p]
        flags = [x > 0 for x in C.to_numpy(m, "float32").tolist()]
        return sorted({j % p for j, f in enumerate(flags) if f})

    def _source(self):
        """``(values, row)`` the bands are read from: the stored runs, or the dense
        packets (``row`` ``None``: a band's run is its index)."""
        return self.stored if self.stored is not None else (self.X.array, None)

    def gram(self):
        """:func:`packet_gram` of the packets (from the bands the views store)."""
        V, p, _ = self.shape
        return _held_gram(*self._source(), V, p, self.bands, _flags(self.held, V * p *
                                                                    self.bands[0]),
                          self.wavelet)

    def moments(self):
        """``(G, means, texels)``: what the centred solve needs of the planes -- their
        Gram, means over the texels and texel count; from the packets where the chunk
        has packets (:func:`packet_gram`, :func:`packet_means`), else from its planes."""
        return (gram(self.X) if self.wavelet is None else self.gram(),) + self.means()

    def means(self) -> tuple:
        """``(means, texels)``: the planes' means over their texels ``[V * p]`` (float64)
        and the texel count, from the packets' low-pass bands where the chunk has
        packets (:func:`packet_means`), else from its planes."""
        if self.wavelet is None:
            return plane_means(self.X), self.X.shape[2]
        S, h, w = self.bands
        V, p, _ = self.shape
        return _low_means(*self._source(), V, p, self.wavelet, self.bands), S * h * w

    def solve(self, G_eval=None) -> Principal:
        """The centred solve of the chunk: from the packets' Gram and means where it has
        packets (``G_eval``: the exact Gram to measure with), else from its planes."""
        if self.A.shape[2] != self.shape[1] or self.A.shape[0] != self.shape[0]:
            raise ValueError(f"principal planes: system {tuple(self.A.shape)} does not "
                             f"match planes {self.shape}")
        G, means, texels = self.moments()
        return solve_gram(G, self.A, G_eval=G_eval, means=means, texels=texels)

    def principal_planes(self, pr: Principal, k: int, levels: int = 1) -> list:
        """The chunk's rank-``k`` principal planes ``[V, k, H*W]`` and, for packets and
        ``levels`` > 1, their mip levels on the way (:func:`packet_planes`,
        :func:`planes`): a list of levels."""
        if self.wavelet is None:
            return [planes(pr, self.X, k)]
        V, p, _ = self.shape
        Pc = _held_rotation(rotation(pr, k), *self._source(), V, p, self.bands,
                            _flags(self.held, V * p * self.bands[0]))
        out = synthesise(Pc, self.wavelet, self.bands, levels)
        return out if isinstance(out, list) else [out]


def _stored_runs(val, i, ids, S: int, hb: int, where, path, check: bool):
    """View ``i``'s stored bands ``val`` (``ids``: their ``plane * S + subband``) of the
    planes in ``where`` (plane -> index among the chunk's planes): ``(runs, kept ids)``
    (``runs`` ``None`` when none is kept), non-finite values refused when ``check``."""
    if check and not C.all_finite(C.TensorXf(val, shape=(dr.width(val),))):
        raise BTFError(path, f"view {i}: the coefficient planes have non-finite "
                             "(NaN/Inf) values")
    kept = [r for r, b in enumerate(ids) if b // S in where]
    if not kept:
        return None, []
    if len(kept) < len(ids):
        lane = dr.arange(C.UInt32, len(kept) * hb)
        r = lane // hb
        val = dr.gather(C.Float, val, dr.gather(C.UInt32, C.UInt32(kept), r) * hb
                        + (lane - r * hb))
    return val, [ids[r] for r in kept]


def read_chunk(kind, views, plane_ids, path=None, packets: bool = True,
               system_too: bool = True, check: bool = True) -> Chunk:
    """Views ``views`` read once each (a view's tables, light functions and planes come
    from one decompressed payload): the system (``A`` ``None`` unless ``system_too``)
    and the planes ``plane_ids``, as packets where the kind stores them so and
    ``packets`` is true -- from the bands the views store where the kind gives them
    (:meth:`~pwt_mitsuba.kinds.pwt.PWTKind.view_bands`; non-finite values refused,
    unless ``check`` is false: views already read and checked)."""
    n_planes = kind.plane_layout()["n_planes"]
    keep = C.UInt32(list(plane_ids))
    p = len(plane_ids)
    factors, arrs, held = [], [], []
    wavelet = bands = None
    where = {k: j for j, k in enumerate(plane_ids)}
    by_bands = packets and hasattr(kind, "view_bands")
    # a kind whose band values are finite by construction needs no per-view check (a
    # read back that would wait for the previous chunk's kernels)
    check_bands = check and not kind.finite_bands
    for n_, i in enumerate(views):
        if system_too:
            factors.append(kind.light_factors(i))
        if by_bands:
            val, wavelet, ids, bands = kind.view_bands(i)
            S = bands[0]
            if val is not None:
                val, ids = _stored_runs(val, i, ids, S, bands[1] * bands[2], where, path,
                                        check_bands)
                held.extend((n_ * p + where[b // S]) * S + b % S for b in ids)
                if val is not None:
                    arrs.append(val)
            continue
        pk = kind.view_packets(i) if packets and (n_ == 0 or wavelet is not None) else None
        if pk is not None:
            t, wavelet, ids = pk
            bands = tuple(t.shape[1:4])
            n = bands[0] * bands[1] * bands[2]
            S = bands[0]
            held.extend((n_ * p + where[b // S]) * S + b % S for b in ids if b // S in where)
        else:
            t = kind.view_planes(i)
            n = kind.width * kind.height
        arrs.append(_checked_planes(t, i, keep, n_planes, path, check))
    A = system(kind, views, plane_ids, factors) if system_too else None
    if A is not None and not C.all_finite(A):
        raise BTFError(path, f"views {views[0]}-{views[-1]}: the light functions have "
                             "non-finite (NaN/Inf) values")
    if by_bands:
        S, hb = bands[0], bands[1] * bands[2]
        arrs.append(dr.zeros(C.Float, hb))                 # the run of the bands not held
        values = dr.concat(arrs) if len(arrs) > 1 else arrs[0]
        row = [len(held)] * (len(views) * p * S)
        for r, b in enumerate(held):
            row[b] = r
        dr.eval(values)
        return Chunk(A, None, wavelet, bands, held, (values, C.UInt32(row)),
                     (len(views), p, S * hb))
    X = C.TensorXf(dr.concat(arrs) if len(arrs) > 1 else arrs[0], shape=(len(views), p, n))
    return Chunk(A, X, wavelet, bands, held if wavelet is not None else None)


def synthesise(Xc, wavelet: str, bands, levels: int = 1):
    """The planes ``[V, p, H*W]`` that packets ``Xc`` (:func:`decode_packets`) hold.

    With ``levels`` > 1, a list: the planes, then their mip levels ``l = 1 ..`` (at
    most the packets' depth; ``[V, p, (H >> l) * (W >> l)]``) -- the synthesis passes
    through them: level ``l`` is the low-pass node of the depth-``l`` packet tree over
    the wavelet's DC gain to the ``l`` (:func:`~pwt_mitsuba.wavelets.lowpass_gain`), what :func:`~pwt_mitsuba.plugins.mipmaps.mip_chain` computes from the
    planes by analysis."""
    from . import wavelets
    S, h, w = bands
    V, p, _ = Xc.shape
    depth = packet_depth(S)
    x = C.TensorXf(Xc.array, shape=(V * p, S, h, w, 1))
    g = wavelets.lowpass_gain(wavelet)
    lows = {}
    for lev in range(depth, 0, -1):
        if lev < levels:
            s_, hh, ww = x.shape[1], x.shape[2], x.shape[3]
            n = hh * ww
            idx = dr.arange(C.UInt32, V * p * n)
            r = idx // n
            low = dr.gather(C.Float, x.array, r * (s_ * n) + (idx - r * n)) * g ** -lev
            dr.eval(low)
            lows[lev] = C.TensorXf(low, shape=(V, p, n))
        x = wavelets.wp_reconstruct(x, wavelet, levels=1)
        if len(x.shape) == 4:
            x = C.TensorXf(x.array, shape=(x.shape[0], 1) + tuple(x.shape[1:]))
    X = C.TensorXf(x.array, shape=(V, p, x.shape[2] * x.shape[3]))
    dr.eval(X)
    if levels <= 1:
        return X
    return [X] + [lows[l] for l in sorted(lows)]


def packet_gram(Xc, wavelet: str, bands, held=None):
    """``G' = Xc D Xc^T`` ``[V, p, p]`` (float64): the Gram of the planes that the
    packets ``Xc`` ``[V, p, S*h*w]`` synthesise, with each subband weighted by its
    synthesis function's energy ``D`` (:func:`~pwt_mitsuba.wavelets.synthesis_weights`;
    ``held``: the bands ``(v * p + plane) * S + subband`` that may be non-zero, default
    those that are)
    and the cross terms of the (biorthogonal) synthesis left out: exact for Haar, within
    a few % of :func:`gram` for CDF 9/7, and all a subspace needs -- an error in ``G``
    moves the captured energy only to second order (measured: the rank-8 truncation
    energy 0.05-1.4 % above the exact Gram's, issue 27)."""
    S, h, w = bands
    V, p, n = Xc.shape
    hb = h * w
    if held is None:          # the bands holding a non-zero value
        m = dr.block_reduce(dr.ReduceOp.Max, dr.abs(Xc.array), hb)   # [V * p * S]
        flags = [x > 0 for x in C.to_numpy(m, "float32").tolist()]
    else:                     # the bands ``(v * p + plane) * S + subband`` the views store
        flags = _flags(held, V * p * S)
    return _held_gram(Xc.array, None, V, p, bands, flags, wavelet)


def _flags(held, n: int) -> list:
    """``n`` flags, true at the indices ``held``."""
    out = [False] * n
    for b in held:
        out[b] = True
    return out


def _held_gram(x, row, V: int, p: int, bands, held, wavelet: str):
    """:func:`packet_gram` of ``V`` views of ``p`` planes whose band ``b`` is the run
    ``row[b]`` of ``x`` (``row`` ``None``: run ``b``), ``held[b]`` true for the bands
    that may be non-zero."""
    from . import wavelets
    S, h, w = bands
    hb = h * w
    depth = packet_depth(S)
    weights = wavelets.synthesis_weights(wavelet, depth)
    # a pwt view stores a few % of its (plane, subband) bands: sum only pairs of planes
    # that both hold a subband (zero bands add exactly nothing); per (view, subband),
    # the Gram of its held planes' bands: one batched matmul per group of (view,
    # subband)s whose held planes pad to the same count
    E = dr.zeros(C.Float64, V * p * p * S)
    wt = C.Float64(list(weights))
    for P, groups in _held_groups(held, V, p, S).items():
        per = max(1, GRAM_LANES // (P * hb))                # groups per matmul
        for g0 in range(0, len(groups), per):
            tab = _group_tables(groups[g0:g0 + per], P)
            B = _packed_bands(x, row, tab, P, p, S, hb)      # [n, P, hb]
            Gb = dr.matmul(B, B, Bt=True)                     # [n, P, P] float32
            # entry (a, b), a <= b, of group g: planes i, j of its subband
            view, sub, cnt, plane = tab
            lane = dr.arange(C.UInt32, dr.width(Gb.array))
            g = lane // (P * P)
            rem = lane - g * (P * P)
            a = rem // P
            b = rem - a * P
            ok = (a <= b) & (b < dr.gather(C.UInt32, cnt, g))
            v, sb = dr.gather(C.UInt32, view, g), dr.gather(C.UInt32, sub, g)
            i = dr.gather(C.UInt32, plane, g * P + a, ok)
            j = dr.gather(C.UInt32, plane, g * P + b, ok)
            e = C.Float64(Gb.array) * dr.gather(C.Float64, wt, sb)
            dr.scatter(E, e, ((v * p + i) * p + j) * S + sb, ok)
            dr.scatter(E, e, ((v * p + j) * p + i) * S + sb, ok)
            dr.eval(E)
    G = C.TensorXf64(C.block_sum(E, S), shape=(V, p, p))
    dr.eval(G)
    return G


def _held_groups(held, V: int, p: int, S: int) -> dict:
    """The (view, subband)s with a held band (``held[(v * p + plane) * S + subband]``),
    as ``{P: [(v, subband, planes held)]}``, ``P`` the count their held planes pad to
    (:data:`PAD_ROWS`, else ``p``)."""
    out = {}
    for v in range(V):
        for sb in range(S):
            ids = [i for i in range(p) if held[(v * p + i) * S + sb]]
            if ids:
                P = next((r for r in PAD_ROWS if r >= len(ids)), p)
                out.setdefault(min(P, p), []).append((v, sb, ids))
    return out


def _group_tables(groups, P: int):
    """Device tables of groups ``(v, subband, planes)`` (:func:`_held_groups`) of ``P``
    rows: ``(view, subband, count)`` per group and the ``P`` planes of each (0 past
    its count)."""
    view, sub, cnt, plane = [], [], [], []
    for v, sb, ids in groups:
        view.append(v)
        sub.append(sb)
        cnt.append(len(ids))
        plane += ids + [0] * (P - len(ids))
    return C.UInt32(view), C.UInt32(sub), C.UInt32(cnt), C.UInt32(plane)


def _packed_bands(x, row, tables, P: int, p: int, S: int, hb: int):
    """``[n, P, hb]``: per group of ``tables`` (:func:`_group_tables`), the bands of its
    planes in its subband, then zero rows; band ``b`` ``(v * p + plane) * S + subband``
    is the run ``row[b]`` of ``x`` (``row`` ``None``: run ``b``, dense packets)."""
    view, sub, cnt, plane = tables
    lane = dr.arange(C.UInt32, dr.width(view) * P * hb)
    r = lane // hb
    g = r // P
    ok = r - g * P < dr.gather(C.UInt32, cnt, g)
    band = (dr.gather(C.UInt32, view, g) * p + dr.gather(C.UInt32, plane, r)) * S + \
        dr.gather(C.UInt32, sub, g)
    if row is not None:
        band = dr.gather(C.UInt32, row, band, ok)
    B = dr.gather(C.Float, x, band * hb + (lane - r * hb), ok)
    return C.TensorXf(B, shape=(dr.width(view), P, hb))


def solve(X, A, iters: int = ITERATIONS, block: int = BLOCK) -> Principal:
    """Orthogonal iteration on the centred ``H = A X X^T A^T`` for every view of the batch.

    ``X`` ``[V, p, H*W]`` float32 planes, ``A`` ``[V, 3L, p]`` float64 (:func:`system`).
    """
    V, p, hw = X.shape
    if A.shape[2] != p or A.shape[0] != V:
        raise ValueError(f"principal planes: system {tuple(A.shape)} does not match planes "
                         f"{tuple(X.shape)}")
    return solve_gram(gram(X), A, iters=iters, block=block, means=plane_means(X), texels=hw)


def centre(G, means, texels: int):
    """``G - n m m^T``: the Gram of the planes less their means ``m`` ``[V, p]`` (flat,
    float64) over ``n = texels``."""
    V, p, _ = G.shape
    idx = dr.arange(C.UInt32, V * p * p)
    v = idx // (p * p)
    i = (idx // p) % p
    j = idx % p
    mm = dr.gather(C.Float64, means, v * p + i) * dr.gather(C.Float64, means, v * p + j)
    out = C.TensorXf64(G.array - float(texels) * mm, shape=G.shape)
    dr.eval(out)
    return out


def solve_gram(G, A, iters: int = ITERATIONS, block: int = BLOCK, G_eval=None,
               means=None, texels: int = 0, energies: bool = True) -> Principal:
    """:func:`solve` from the planes' Gram ``G`` ``[V, p, p]`` (float64; :func:`gram`,
    :func:`packet_gram`).  ``captured`` and ``total`` are measured with ``G_eval``
    (default ``G``): the exact Gram gives the exact energies of a subspace found from an
    approximate one; ``energies`` false leaves them ``None`` (the plugin's load, which
    needs only ``U``: no read back).  With the planes' ``means`` (:func:`plane_means`,
    :func:`packet_means`) over ``texels`` texels both Grams are centred first and the
    model is affine (:class:`Principal`): the mean costs nothing (the table's bias
    holds it) and frees a column."""
    V, p, p1 = G.shape
    _, rows, p2 = A.shape
    if p2 != p or p1 != p or A.shape[0] != V:
        raise ValueError(f"principal planes: system {tuple(A.shape)} does not match the "
                         f"Gram {tuple(G.shape)}")
    ybar = None
    if means is not None:
        G = centre(G, means, texels)
        if G_eval is not None:
            G_eval = centre(G_eval, means, texels)
        yb = dr.matmul(A, C.TensorXf64(means, shape=(V, p, 1)))    # [V, 3L, 1]
        ybar = yb.array
        dr.eval(ybar)
    m = max(1, min(block, rows))
    U = C.TensorXf64(dr.tile(C.Float64(_start(rows, m)), V), shape=(V, rows, m))
    for _ in range(iters):
        B = dr.matmul(A, U, At=True)                               # A^T U   [V, p, m]
        U = cholqr(dr.matmul(A, dr.matmul(G, B)), V, rows, m)
        dr.eval(U)
    cap = tot = None
    if energies:
        cap, tot = _energies(U, A, G if G_eval is None else G_eval)
    return Principal(U, A, cap, tot, ybar)


def _energies(U, A, G) -> tuple:
    """``(captured, total)`` host lists: ``u_j^T A G A^T u_j`` per view and column of
    ``U`` ``[V, 3L, m]``, and ``trace(A G A^T)`` per view (``G`` centred by the caller)."""
    V, _, m = U.shape
    p = A.shape[2]
    B = dr.matmul(A, U, At=True)
    GB = dr.matmul(G, B)
    # sums whose bits do not follow the thread count (the encoder's rank choice uses them)
    cap = C.block_sum(_columns_major(B.array * GB.array, V, p, m), p)
    AtA = dr.matmul(A, A, At=True)                                 # [V, p, p]
    tot = C.block_sum(AtA.array * G.array, p * p)
    dr.eval(cap, tot)
    cap_h = C.to_numpy(cap, "float64").reshape(V, m).tolist()
    tot_h = [max(0.0, x) for x in C.to_numpy(tot, "float64").tolist()]
    return [[max(0.0, x) for x in r] for r in cap_h], tot_h


def rotation_columns(pr: Principal, G, means, texels: int, k: int):
    """The columns a file stores for the solve ``pr`` at rank ``k`` (the ``render``
    field's ``rotation``): ``W = G_c A^T U_k`` ``[V, p, k]`` (float64, flat; ``G_c`` the
    planes' Gram ``G`` centred by their ``means`` over ``texels``), each column scaled
    to a largest magnitude of 1.  ``A W = H U_k`` is one more step of the orthogonal
    iteration, so ``U = cholqr(A W)`` (:func:`solve_rotation`) spans the top-``k``
    subspace with the view's ``A`` alone: no Gram, no solve, one read of the view.  The
    columns are nested (column ``j`` depends on ``u_j`` alone, and Cholesky QR's column
    ``j`` on columns ``<= j``), so the first ``k'`` serve rank ``k'``."""
    V, rows, m = pr.U.shape
    p = pr.A.shape[2]
    if k > m:
        raise ValueError(f"principal planes: rotation of rank {k} from a solve of {m} columns")
    Gc = centre(G, means, texels) if means is not None else G
    W = dr.matmul(Gc, dr.matmul(pr.A, first_columns(pr.U, k), At=True))    # [V, p, k]
    a = dr.abs(W.array)
    # each column's largest magnitude: [V, p, k] -> [V, k, p], a block max over p
    big = dr.block_reduce(dr.ReduceOp.Max, _columns_major(a, V, p, k), p)    # [V * k]
    idx = dr.arange(C.UInt32, V * p * k)
    col = (idx // (p * k)) * k + idx % k
    s = dr.gather(C.Float64, big, col)
    out = dr.select(s > 0, W.array / dr.select(s > 0, s, 1.0), 0.0)
    dr.eval(out)
    return out


def solve_rotation(A, W, means=None, texels: int = 0, G=None) -> Principal:
    """The solve a file's stored columns ``W`` ``[V, p, k]`` (:func:`rotation_columns`,
    as decoded from the file: :func:`decode_rotation`) give with the views' system ``A``
    ``[V, 3L, p]``: ``U = cholqr(A W)`` ``[V, 3L, k]``, and ``ybar`` from the planes'
    ``means``.  ``captured`` / ``total`` are measured with the planes' Gram ``G`` when
    given (the encoder's rank choice), else ``None``."""
    V, rows, p = A.shape
    k = W.shape[2]
    if W.shape[0] != V or W.shape[1] != p:
        raise ValueError(f"principal planes: rotation {tuple(W.shape)} does not match the "
                         f"system {tuple(A.shape)}")
    U = cholqr(dr.matmul(A, W), V, rows, k)
    dr.eval(U)
    ybar = None
    if means is not None:
        ybar = dr.matmul(A, C.TensorXf64(means, shape=(V, p, 1))).array
        dr.eval(ybar)
    cap = tot = None
    if G is not None:
        cap, tot = _energies(U, A, centre(G, means, texels) if means is not None else G)
    return Principal(U, A, cap, tot, ybar)


def _columns_major(vals, V, p, m):
    """``[V, p, m]`` values reordered to ``[V, m, p]`` (so a block reduce sums over p)."""
    idx = dr.arange(C.UInt32, V * p * m)
    v = idx // (p * m)
    rem = idx - v * (p * m)
    j = rem // p
    i = rem - j * p
    return dr.gather(C.Float64, vals, (v * p + i) * m + j)


def first_columns(U, k: int, v0: int = 0, v1: int | None = None):
    """``U[v0:v1, :, :k]`` of a ``[V, rows, m]`` float64 tensor (default: every view)."""
    V, rows, m = U.shape
    n = (V if v1 is None else v1) - v0
    idx = dr.arange(C.UInt32, n * rows * k)
    r = idx // k
    return C.TensorXf64(dr.gather(C.Float64, U.array, (v0 * rows + r) * m + (idx - r * k)),
                        shape=(n, rows, k))


def rotation(pr: Principal, k: int):
    """``R = U_k^T A`` ``[V, k, p]`` (float32): the planes' map to the principal planes."""
    Uk = first_columns(pr.U, k)
    R = dr.matmul(Uk, pr.A, At=True)                               # [V, k, p]
    return C.TensorXf(C.Float(R.array), shape=R.shape)


def planes(pr: Principal, X, k: int):
    """Principal planes ``P = U_k^T A X`` ``[V, k, H*W]`` (float32) of the solved batch."""
    P = dr.matmul(rotation(pr, k), X)
    dr.eval(P)
    return P


def packet_planes(pr: Principal, Xc, k: int, wavelet: str, bands, levels: int = 1,
                  held=None):
    """:func:`planes` from the packets ``Xc`` ``[V, p, S*h*w]`` (:func:`decode_packets`):
    the synthesis is linear, so ``R X = synthesis(R Xc)`` -- ``k`` planes synthesised
    instead of ``p``; with ``levels`` > 1 their mip levels too (:func:`synthesise`).
    ``held`` (the bands ``(v * p + plane) * S + subband`` that may be non-zero,
    :attr:`Chunk.held`): ``R Xc`` sums only those, per (view, subband) one product of
    its held planes' bands (:func:`packet_gram`'s groups)."""
    R = rotation(pr, k)                                            # [V, k, p]
    if held is None:
        Pc = dr.matmul(R, Xc)                                      # [V, k, S*h*w]
    else:
        V, p, _ = Xc.shape
        Pc = _held_rotation(R, Xc.array, None, V, p, bands, _flags(held, V * p * bands[0]))
    dr.eval(Pc)
    return synthesise(Pc, wavelet, bands, levels)


def _held_rotation(R, x, row, V: int, p: int, bands, held):
    """``R Xc`` ``[V, k, S*h*w]`` from the bands ``held[b]`` flags (the others are
    zero), band ``b`` the run ``row[b]`` of ``x`` (``row`` ``None``: run ``b``)."""
    S, h, w = bands
    k = R.shape[1]
    hb = h * w
    n = S * hb
    Pc = dr.zeros(C.Float, V * k * n)
    for P, groups in _held_groups(held, V, p, S).items():
        per = max(1, GRAM_LANES // (P * hb))                # groups per matmul
        for g0 in range(0, len(groups), per):
            tab = _group_tables(groups[g0:g0 + per], P)
            B = _packed_bands(x, row, tab, P, p, S, hb)      # [m, P, hb]
            view, sub, cnt, plane = tab
            m = dr.width(view)
            # R's columns of each group's planes, zero past its count
            lane = dr.arange(C.UInt32, m * k * P)
            g = lane // (k * P)
            rem = lane - g * (k * P)
            j = rem // P
            a = rem - j * P
            ok = a < dr.gather(C.UInt32, cnt, g)
            col = (dr.gather(C.UInt32, view, g) * k + j) * p + dr.gather(C.UInt32, plane, g * P + a)
            Rb = C.TensorXf(dr.gather(C.Float, R.array, col, ok), shape=(m, k, P))
            Pb = dr.matmul(Rb, B)                              # [m, k, hb]
            lane = dr.arange(C.UInt32, m * k * hb)
            gk = lane // hb
            g = gk // k
            j = gk - g * k
            out = (dr.gather(C.UInt32, view, g) * k + j) * S + dr.gather(C.UInt32, sub, g)
            dr.scatter(Pc, Pb.array, out * hb + (lane - gk * hb))
            dr.eval(Pc)
    return C.TensorXf(Pc, shape=(V, k, n))


def quantise_views(levels):
    """8-bit planes of the mip pyramids of ``V`` views, ``levels[l]`` ``[V, k, n_l]``
    (float32, level ``l``'s ``n_l`` texels of each view's ``k`` planes).

    Returns ``(q, lo, s)``: ``q[l]`` ``[V, k, n_l]`` the integer levels (as float32,
    0 .. 255) of level ``l``, and per view and plane ``lo`` and ``s`` (``C.Float``
    ``[V * k]``) with ``P ~ lo + s q / 255`` on every level (the range covers all
    levels: a wavelet low-pass may leave level 0's).  One kernel per level; nothing
    is read back.
    """
    lo = hi = None
    for t in levels:
        n = t.shape[2]
        a = dr.block_reduce(dr.ReduceOp.Min, t.array, n)
        b = dr.block_reduce(dr.ReduceOp.Max, t.array, n)
        lo = a if lo is None else dr.minimum(lo, a)
        hi = b if hi is None else dr.maximum(hi, b)
    s = hi - lo
    inv = dr.select(s > 0, UNORM / dr.select(s > 0, s, 1.0), 0.0)
    dr.eval(lo, s, inv)
    out = []
    for t in levels:
        n = t.shape[2]
        j = dr.arange(C.UInt32, dr.width(t.array)) // n
        q = dr.clip(dr.round((t.array - dr.gather(C.Float, lo, j)) * dr.gather(C.Float, inv, j)),
                    0.0, float(UNORM))
        out.append(C.TensorXf(q, shape=t.shape))
    return out, lo, s


def quantise(chain):
    """:func:`quantise_views` of one view's mip pyramid ``chain[l]`` ``[k, h_l, w_l]``:
    ``(q, lo, s)`` with ``q[l]`` shaped like ``chain[l]`` and ``lo``, ``s`` host floats
    per plane."""
    k = chain[0].shape[0]
    q, lo, s = quantise_views([C.TensorXf(t.array, shape=(1, k, t.shape[1] * t.shape[2]))
                               for t in chain])
    return ([C.TensorXf(x.array, shape=t.shape) for x, t in zip(q, chain)],
            [float(x) for x in lo], [float(x) for x in s])


def table_rows(pr: Principal, k: int, lo, s):
    """The tables of every view of ``pr``, ``[V][L][3 (k + 1)]`` (flat ``C.Float``): per
    view, light and RGB channel ``c``, ``U[l*3 + c, j] * s_j`` for ``j < k`` (plane ``j``'s
    weight at full level: a lookup divides its sum by 255 once), then
    the bias ``sum_j U lo_j`` plus the :func:`offset` (the affine model's mean outside
    the planes' span); ``lo``, ``s`` ``[V * k]`` per view and plane
    (:func:`quantise_views`)."""
    V, rows, m = pr.U.shape
    L = rows // 3
    n = 3 * (k + 1)
    idx = dr.arange(C.UInt32, V * L * n)
    vl = idx // n
    rem = idx - vl * n
    v = vl // L
    l = vl - v * L
    c = rem // (k + 1)
    j = rem - c * (k + 1)
    row = v * rows + l * 3 + c
    base = row * m
    jk = dr.minimum(j, k - 1)
    sc = dr.select(j == k, 0.0, C.Float64(dr.gather(C.Float, s, v * k + jk)))
    out = dr.gather(C.Float64, pr.U.array, base + jk) * sc
    bias = dr.gather(C.Float64, offset(pr, k), row)
    lo64 = C.Float64(lo)
    for jj in range(k):
        bias = bias + dr.gather(C.Float64, pr.U.array, base + jj) * \
            dr.gather(C.Float64, lo64, v * k + jj)
    return C.Float(dr.select(j == k, bias, out))


def store_bytes(k: int, n_views: int, n_lights: int, height: int, width: int,
                levels: int) -> int:
    """Bytes of a rank-``k`` store: 8-bit planes of every level (``k / 4`` words per
    texel) and the table rows (``3 (k + 1)`` 16-bit values, packets of words: the plugin's
    ``FixedRows``, as many bytes as half floats)."""
    texels = sum(max(height >> l, 1) * max(width >> l, 1) for l in range(levels))
    return n_views * (texels * packet_words((k + 3) // 4)
                      + n_lights * packet_words((3 * (k + 1) + 1) // 2)) * 4


def packet_words(words: int) -> int:
    """Words a record of ``words`` occupies when read with packet gathers: multiples of
    8, then the rest padded to a power of two (:class:`~pwt_mitsuba.plugins.packets.WordParts`)."""
    full = 8 * (words // 8)
    rest = words - full
    return full + (1 << (rest - 1).bit_length() if rest else 0)


def render_field(rank: int, rotation: dict | None = None, **extra) -> dict:
    """The header's ``render`` field: the store the encoder chose, and with ``rotation``
    (:func:`encode_rotation`'s object, ``rank`` columns over every plane) its principal
    subspace (version 2; without, version 1, as files before it)."""
    if rank not in RANKS:
        raise ValueError(f"render rank {rank} is not one of {RANKS}")
    out = {"store": "principal", "rank": int(rank), "version": 1, **extra}
    if rotation is not None:
        if rotation.get("columns") != rank:
            raise ValueError(f"a rotation of {rotation.get('columns')} columns for rank {rank}")
        out["version"] = 2
        out["rotation"] = dict(rotation)
    return out


def rotation_format(codec) -> str:
    """The ``rotation`` format of a file whose bands use ``codec`` (the header's): the
    bands' range coder where they are range coded, float16 otherwise."""
    from .kinds import rangecode
    return ROTATION_RANGE_FORMAT if codec in rangecode.CODECS else ROTATION_FORMAT


def _rotation_integers(a, fmt):
    """Columns ``a`` (numpy ``[V, p, k]``, each scaled to a largest magnitude of 1) as
    the values format ``fmt`` stores: float16, or integers of :data:`ROTATION_SCALE`."""
    import numpy as np
    if fmt == ROTATION_FORMAT:
        return a.astype("<f2")
    return np.rint(a * ROTATION_SCALE).astype(np.int64)


def encode_rotation(W, V: int, p: int, k: int, fmt: str = ROTATION_FORMAT) -> dict:
    """The ``render`` field's ``rotation`` object of columns ``W`` ``[V, p, k]``
    (:func:`rotation_columns`), base64 data (the header is JSON):

    * ``float16-le-base64``: float16, little-endian, view-major then plane then column;
    * ``range-laplace-v2-base64``: the integers ``round(w * ROTATION_SCALE)``; first a
      bit per view and plane, packed most significant bit first (``numpy.packbits``),
      over the ``V x p`` (view, plane) pairs in order, set where the plane's row holds a
      non-zero integer (a plane a view does not store has a zero row); then the ``R``
      set rows coded by :func:`pwt_mitsuba.kinds.rangecode.encode_bands` as ``k``
      bands of ``1 x R`` (band ``j``: column ``j`` of every set row, in order): the
      ``8 k`` bytes of band tables, then the range coder's words (none when ``R`` is 0)."""
    import base64

    import numpy as np
    a = C.to_numpy(W, "float64").reshape(V, p, k)
    if fmt == ROTATION_FORMAT:
        raw = _rotation_integers(a, fmt).tobytes()
    elif fmt == ROTATION_RANGE_FORMAT:
        from .kinds import rangecode
        q = _rotation_integers(a, fmt)
        rows = (q != 0).any(axis=2)
        raw = np.packbits(rows.reshape(-1)).tobytes()
        if rows.any():
            side, words = rangecode.encode_bands(np.ascontiguousarray(q[rows].T), 1,
                                                 int(rows.sum()))
            raw += side + words
    else:
        raise ValueError(f"unknown rotation format {fmt!r}")
    return {"format": fmt, "columns": int(k), "data": base64.b64encode(raw).decode("ascii")}


def rotation_rounded(W, shape, fmt: str = ROTATION_FORMAT):
    """Columns ``W`` (flat, ``shape`` ``[V, p, k]``) rounded as format ``fmt`` stores
    them (:func:`encode_rotation`): ``C.TensorXf64``, what :func:`decode_rotation` gives."""
    import numpy as np
    a = _rotation_integers(C.to_numpy(W, "float64").reshape(shape), fmt)
    a = a.astype(np.float64) / (1.0 if fmt == ROTATION_FORMAT else ROTATION_SCALE)
    return C.TensorXf64(C.Float64(a.reshape(-1)), shape=tuple(shape))


def rotation_bytes(V: int, p: int, k: int) -> int:
    """Bytes of a rotation's float16 values before the header's encoding (the most its
    share of a zlib-compressed header grows by, up to a few bytes: zero rows compress;
    the range-coded format has taken less: 48 kB against float16's 73 kB at 400^2)."""
    return 2 * V * p * k


def _row_bits_bytes(V: int, p: int) -> int:
    """Bytes of a range-coded rotation's bit per (view, plane) row, packed."""
    return -(-V * p // 8)


def _range_rotation_cap(V: int, p: int, k: int) -> int:
    """The most bytes a range-coded rotation may hold (refused before decoding above):
    its row bits, its band tables and 8 bytes a value (an escaped value, the worst,
    takes 6)."""
    from .kinds import rangecode
    return _row_bits_bytes(V, p) + rangecode.SIDE_BYTES_PER_BAND * k + 8 * V * p * k + 16


def decode_rotation(path, field, V: int, p: int, k: int):
    """The columns ``[V, p, k]`` (``C.TensorXf64``) of a ``render`` field's ``rotation``
    (:func:`encode_rotation`); a malformed one is refused in one line naming the file."""
    import base64
    import binascii

    import numpy as np
    where = "header field 'render': rotation"
    if not isinstance(field, dict):
        raise BTFError(path, f"{where} must be an object, not {type(field).__name__}")
    fmt = field.get("format")
    if fmt not in ROTATION_FORMATS:
        raise BTFError(path, f"{where}: unknown format {fmt!r} (this reader knows "
                             f"{', '.join(map(repr, ROTATION_FORMATS))})")
    cols = field.get("columns")
    if cols != k or isinstance(cols, bool):
        raise BTFError(path, f"{where} has {cols!r} columns; the render rank is {k}")
    data = field.get("data")
    if not isinstance(data, str):
        raise BTFError(path, f"{where}: data must be a base64 string")
    if fmt == ROTATION_FORMAT:
        want = rotation_bytes(V, p, k)
        if len(data) != 4 * ((want + 2) // 3):          # sized before decoding
            raise BTFError(path, f"{where}: {len(data)} base64 characters, "
                                 f"{4 * ((want + 2) // 3)} expected for {V} views x {p} "
                                 f"planes x {k} columns (float16)")
    else:
        cap = _range_rotation_cap(V, p, k)
        if len(data) > 4 * ((cap + 2) // 3):            # sized before decoding
            raise BTFError(path, f"{where}: {len(data)} base64 characters, more than the "
                                 f"{4 * ((cap + 2) // 3)} a range-coded rotation of {V} "
                                 f"views x {p} planes x {k} columns can take")
    try:
        raw = base64.b64decode(data, validate=True)
    except (binascii.Error, ValueError):
        raise BTFError(path, f"{where}: data is not valid base64") from None
    if fmt == ROTATION_FORMAT:
        if len(raw) != want:
            raise BTFError(path, f"{where}: {len(raw)} bytes, {want} expected")
        a = np.frombuffer(raw, dtype="<f2").astype(np.float64)
        if not np.all(np.isfinite(a)):
            raise BTFError(path, f"{where} has non-finite (NaN/Inf) values")
        return C.TensorXf64(C.Float64(a), shape=(V, p, k))
    from .kinds import rangecode
    n_mask = _row_bits_bytes(V, p)
    if len(raw) < n_mask:
        raise BTFError(path, f"{where}: {len(raw)} bytes, less than its {n_mask} bytes of "
                             f"row bits")
    rows = np.unpackbits(np.frombuffer(raw, dtype=np.uint8, count=n_mask),
                         count=V * p).astype(bool).reshape(V, p)
    n = int(rows.sum())
    side = rangecode.SIDE_BYTES_PER_BAND * k if n else 0
    if len(raw) < n_mask + side or (not n and len(raw) != n_mask):
        raise BTFError(path, f"{where}: {len(raw)} bytes for {n} rows of {k} columns "
                             f"({n_mask} bytes of row bits, then {side} of band tables)")
    a = np.zeros((V, p, k))
    if n:
        try:
            q = rangecode.decode_bands(raw[n_mask:n_mask + side], raw[n_mask + side:], k, 1,
                                       n, ROTATION_SCALE)
        except rangecode.StreamError as e:
            raise BTFError(path, f"{where}: {e}") from None
        q = q.reshape(k, n)
        if not q.any(axis=0).all():
            raise BTFError(path, f"{where}: a row marked non-zero holds only zeros")
        a[rows] = q.T.astype(np.float64) / ROTATION_SCALE
    return C.TensorXf64(C.Float64(a.reshape(-1)), shape=(V, p, k))


def read_render_field(path, header: dict, n_views: int = 0, n_planes: int = 0):
    """``(rank, field, rotation)`` from a header (``DEFAULT_RANK``, ``None``, ``None``
    without one); ``rotation`` the field's columns ``[n_views, n_planes, rank]``
    (:func:`decode_rotation`) or ``None``.  An inconsistent field is refused in one line
    naming the file."""
    f = header.get("render")
    if f is None:
        return DEFAULT_RANK, None, None
    if not isinstance(f, dict):
        raise BTFError(path, f"header field 'render' must be an object, not {type(f).__name__}")
    if f.get("store") != "principal":
        raise BTFError(path, f"header field 'render': unknown store {f.get('store')!r} "
                             f"(this reader knows 'principal')")
    ver = f.get("version")
    if not isinstance(ver, int) or isinstance(ver, bool) or ver < 1 or ver > RENDER_VERSION:
        raise BTFError(path, f"header field 'render': version {ver!r} is not supported "
                             f"(1 .. {RENDER_VERSION})")
    rank = f.get("rank")
    if not isinstance(rank, int) or isinstance(rank, bool) or rank not in RANKS:
        raise BTFError(path, f"header field 'render': rank {rank!r} is not one of "
                             f"{', '.join(map(str, RANKS))}")
    if "rotation" not in f:
        return rank, f, None
    if ver < 2:
        raise BTFError(path, f"header field 'render': a rotation needs version 2, not {ver}")
    return rank, f, decode_rotation(path, f["rotation"], n_views, n_planes, rank)


def choose_rank(file_sse: float, residual, quant, budget_bytes: float, bytes_of,
                tolerance: float):
    """The smallest rank whose store error is within ``tolerance`` x the file's RMSE and
    whose bytes fit the budget; else the largest that fits.

    ``residual(k)`` / ``quant(k)``: the truncation and 8-bit rounding energies of rank
    ``k`` against the file's values (``file_sse`` is the file's against its source:
    the two add, as the truncation is orthogonal to the file's own values);
    ``bytes_of(k)`` the store's bytes.  Returns ``(rank, estimated RMSE ratio, fits)``;
    ``None`` when no rank fits the budget.
    """
    fits = [k for k in RANKS if bytes_of(k) <= budget_bytes]
    if not fits:
        return None
    best = None
    for k in fits:
        ratio = math.sqrt((file_sse + residual(k) + quant(k)) / max(file_sse, 1e-300))
        best = (k, ratio, ratio <= tolerance)
        if ratio <= tolerance:
            return best
    return best
