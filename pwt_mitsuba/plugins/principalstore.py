"""The ``pwt`` BSDF's principal-plane store: ``k`` 8-bit planes per view and a table per light.

Built from a ``.pwt`` file at load (:func:`build`, the maths in
:mod:`pwt_mitsuba.principal`).  A file whose header stores its principal subspace (the
``render`` field's ``rotation``, version 2) is read once: per chunk of views, the
subspace ``cholqr(A W)`` from its stored columns, then the views' rank-``k`` principal
planes and mip pyramids.  Other files (older ones, a ``rank`` other than the file's)
are read in two passes: the first reads each view's system and the Gram of its stored
bands, then every view is solved at once; the second decodes the bands again.  Either
way, per chunk, the planes are quantised to 8 bits into a
:class:`~pwt_mitsuba.plugins.bytestore.ByteStore` and the per-light table
``[view * n_lights + light][3 (k + 1)]`` (each plane's weight at full level, then the
bias, per RGB channel) is kept as 16-bit integers with a power-of-two scale per row
(:class:`~pwt_mitsuba.plugins.fixedrows.FixedRows`: one 64-byte line a row at rank 8).

:meth:`PrincipalStore.value` is a lookup: per view corner, the texel footprint's
levels ``q`` (:meth:`ByteStore.texel`) and the blend of the table rows of the light
corners ``T``; channel ``c`` is ``T[c][k] + sum_j T[c][j] q_j / 255`` (the table keeps
each plane's weight at full level, so that a row's entries share one fixed-point scale).
"""

from __future__ import annotations

import drjit as dr
import mitsuba as mi

from .. import compute as C
from .. import principal as PR
from .bytestore import ByteStore
from .mipmaps import mip_chain
from .fixedrows import FixedRows

__all__ = ["PrincipalStore", "build", "passes", "working_bytes"]


#: a one-pass build's bytes per view in a chunk, in float32 planes per principal plane
#: (its stored bands, the rotated packets, the synthesis' levels and the 8-bit planes)
STORED_PLANE_COPIES = 6


def working_bytes(n_planes: int, height: int, width: int, n_lights: int,
                  n_views: int) -> int:
    """Peak bytes of a load beside the store: one chunk of decoded planes (float32) and
    its weighted copy (:func:`~pwt_mitsuba.principal.packet_gram`), its principal planes
    and pyramid, one view's decode temporaries, and the systems, Grams and solve of
    every view (:func:`build` solves them at once) with a chunk's copy of them."""
    hw = height * width
    view = n_planes * hw * 4
    chunk = min(n_views, max(1, PR.CHUNK_BYTES // max(1, view)))
    system = (n_views + chunk) * (3 * n_lights * (n_planes + 2 * PR.BLOCK)
                                  + 2 * n_planes * n_planes) * 8
    return 2 * chunk * view + 3 * view + chunk * PR.BLOCK * hw * 4 * 2 + system


class PrincipalStore:
    """Planes and table of every view (see the module doc)."""

    def __init__(self, store: ByteStore, table: FixedRows, rank: int, n_lights: int):
        self.store, self.table, self.rank, self.n_lights = store, table, rank, n_lights

    def nbytes(self) -> int:
        return self.store.nbytes() + self.table.nbytes()

    def value(self, views, lights, level, u, v, active=True, rnd=None) -> list:
        """RGB accumulators of the lookup: ``views`` ``[(view, weight)]`` (3 corners or
        1 chosen), ``lights`` ``[(light, weight)]`` likewise, the texel footprint at
        ``(u, v)`` of ``level`` (``rnd``: one texel chosen)."""
        k, L = self.rank, self.n_lights
        jit = dr.is_jit_v(mi.Float)
        acc = [None, None, None]
        for vi, wv in views:
            q = self.store.texel(vi, level, u, v, active, rnd)
            row = self.table.blend([(vi * L + li, wl) for li, wl in lights], active)
            for c in range(3):
                base = c * (k + 1)
                # the table holds each plane's weight at full level (principal.table_rows),
                # so that a row's entries share one scale: bias + (sum_j w_j q_j) / 255
                val = row[base] * q[0]
                for j in range(1, k):
                    val = dr.fma(row[base + j], q[j], val) if jit else val + row[base + j] * q[j]
                val = (dr.fma(val, 1.0 / PR.UNORM, row[base + k]) if jit
                       else val * (1.0 / PR.UNORM) + row[base + k])
                val = val * wv
                acc[c] = val if acc[c] is None else acc[c] + val
        return acc


def build(f, plane_ids, rank: int, levels: int, wavelet: str, progress=None,
          path=None, rotation=None) -> PrincipalStore:
    """The store of file ``f`` (a :class:`~pwt_mitsuba.pwtfile.PWTBTF` of a linear kind):
    the planes ``plane_ids``, ``rank`` principal planes, ``levels`` mip levels of the
    ``wavelet``'s low-pass (the coefficient store's pyramid); ``progress()`` per view
    and pass (:func:`passes` x ``n_views`` calls).

    With the file's ``rotation`` (its ``render`` field's columns ``[V, p, >= rank]``
    over the planes ``plane_ids``, :func:`~pwt_mitsuba.principal.decode_rotation`), one
    pass: each chunk of views is read once, its subspace is ``cholqr(A W)``
    (:func:`~pwt_mitsuba.principal.solve_rotation`), and its planes and tables are
    written.  Without, two passes over chunks of views: the first reads each view's
    system, Gram and means (views checked), then every view is solved at once (the
    solve's kernels are as many for 151 views as for 3); the second decodes the planes
    again (one chunk's planes are kept when there is only one) and writes each chunk's
    8-bit planes and tables with a kernel per mip level, whatever the chunk's size."""
    kind = f.kind
    V, h, w = f.n_views, f.height, f.width
    # a chunk of a two-pass build holds its views' p planes (the Gram's); of a one-pass
    # build, their stored bands and k principal planes with the synthesis' copies
    chunks = PR.chunks_of(V, (len(plane_ids) if rotation is None else
                              STORED_PLANE_COPIES * rank) * h * w * 4)
    ahead = getattr(kind, "read_ahead", None)
    if ahead is not None:                # the views' payloads, every pass
        ahead(list(range(V)) * (2 if rotation is None and len(chunks) > 1 else 1))
    try:
        if rotation is not None:
            return _build_stored(f, kind, plane_ids, rank, levels, wavelet, progress, path,
                                 chunks, rotation)
        return _build(f, kind, plane_ids, rank, levels, wavelet, progress, path, chunks)
    finally:
        if ahead is not None:
            ahead(None)


def passes(rotation) -> int:
    """Passes of :func:`build` over the views: 1 with the file's rotation, else 2."""
    return 1 if rotation is not None else 2


def _build_stored(f, kind, plane_ids, rank, levels, wavelet, progress, path, chunks,
                  rotation):
    """:func:`build` from the file's rotation: one read of each view."""
    V, L, h, w = f.n_views, f.n_lights, f.height, f.width
    p = len(plane_ids)
    if rotation.shape[0] != V or rotation.shape[1] != p or rotation.shape[2] < rank:
        raise ValueError(f"the rotation {tuple(rotation.shape)} does not serve {V} views of "
                         f"{p} planes at rank {rank}")
    store = ByteStore(V, rank, h, w, levels)
    used = set(kind.always_stored)
    rows = []
    for v0, v1 in chunks:
        chunk = PR.read_chunk(kind, list(range(v0, v1)), plane_ids, path)
        used.update(plane_ids[k] for k in chunk.nonzero_planes())
        means, texels = chunk.means()
        pr = PR.solve_rotation(chunk.A, PR.first_columns(rotation, rank, v0, v1), means,
                                texels)
        rows.append(_write_chunk(store, chunk, pr, rank, levels, wavelet, v0, v1, h, w))
        del chunk, pr
        _tick(progress, v1 - v0)
        # no flush of the malloc cache here: chunks of one size reuse its blocks, and a
        # flush waits for the kernels that the next chunk's decode would overlap
    return _finish(store, rows, rank, V, L, used, plane_ids)


def _tick(progress, n: int):
    """``n`` views done (``progress`` ``None``: nothing to tell)."""
    if progress is not None:
        for _ in range(n):
            progress()


def _write_chunk(store, chunk, pr, rank, levels, wavelet, v0, v1, h, w):
    """Views ``v0 .. v1 - 1`` of ``chunk`` solved by ``pr``: their 8-bit planes and mip
    levels written to ``store``; returns their table rows (evaluated)."""
    # packets: k planes synthesised instead of p, their mip levels on the way when
    # the pyramid is the file's wavelet's (principal.packet_planes)
    pyr = chunk.principal_planes(pr, rank, levels if chunk.wavelet == wavelet else 1)
    n = v1 - v0
    if len(pyr) < levels:
        last = pyr[-1]
        lev = len(pyr) - 1
        hl, wl = max(h >> lev, 1), max(w >> lev, 1)
        more = mip_chain(C.TensorXf(last.array, shape=(n * rank, hl, wl)),
                         levels - len(pyr) + 1, wavelet)[1:]
        pyr += [C.TensorXf(t.array, shape=(n, rank, t.shape[1] * t.shape[2])) for t in more]
    q, lo, s = PR.quantise_views(pyr)
    del pyr
    store.write_tiles(v0, q)
    del q
    # each plane's weight at full level: a row's entries share the fixed-point
    # scale with the bias (FixedRows' one exponent per row)
    t = PR.table_rows(pr, rank, lo, s)
    dr.eval(t)
    return t


def _finish(store, rows, rank, V, L, used, plane_ids) -> PrincipalStore:
    """The store from its written planes and the chunks' table ``rows``."""
    table = FixedRows(dr.concat(rows) if len(rows) > 1 else rows[0], V * L, 3 * (rank + 1))
    out = PrincipalStore(store, table, rank, L)
    #: the planes non-zero in some view (what the solve used; the others add zero rows)
    out.planes_used = sorted(used) or [plane_ids[0]]
    return out


def _build(f, kind, plane_ids, rank, levels, wavelet, progress, path, chunks):
    """:func:`build` over the chunks of views ``chunks``, solved at load."""
    V, L, h, w = f.n_views, f.n_lights, f.height, f.width
    p = len(plane_ids)
    store = ByteStore(V, rank, h, w, levels)
    used = set(kind.always_stored)
    systems, grams, means, kept = [], [], [], None
    texels = 0
    for v0, v1 in chunks:
        chunk = PR.read_chunk(kind, list(range(v0, v1)), plane_ids, path)
        used.update(plane_ids[k] for k in chunk.nonzero_planes())
        G, m, texels = chunk.moments()
        dr.eval(m)
        systems.append(chunk.A.array)
        grams.append(G.array)
        means.append(m)
        if len(chunks) == 1:
            kept = chunk
        del chunk
        dr.flush_malloc_cache()        # the chunk's planes, before the next one's
        _tick(progress, v1 - v0)       # the first pass's views
    pr_all = PR.solve_gram(_joined(grams, (V, p, p)), _joined(systems, (V, 3 * L, p)),
                           means=dr.concat(means) if len(means) > 1 else means[0],
                           texels=texels, energies=False)
    del systems, grams, means
    rows = []
    for v0, v1 in chunks:
        chunk = kept if kept is not None else PR.read_chunk(
            kind, list(range(v0, v1)), plane_ids, path, system_too=False, check=False)
        kept = None
        pr = pr_all.views(v0, v1) if len(chunks) > 1 else pr_all
        rows.append(_write_chunk(store, chunk, pr, rank, levels, wavelet, v0, v1, h, w))
        del chunk, pr
        _tick(progress, v1 - v0)
        # as in _build_stored, no flush here (a 400^2 load: 17-18 s instead of 21-22 s)
    return _finish(store, rows, rank, V, L, used, plane_ids)


def _joined(arrays, shape):
    """The chunks' flat ``C.Float64`` arrays as one tensor of ``shape``."""
    return C.TensorXf64(dr.concat(arrays) if len(arrays) > 1 else arrays[0], shape=shape)
