"""The ``pwt`` BSDF's principal-plane store: ``k`` 8-bit planes per view and a table per light.

Built from a ``.pwt`` file at load (:func:`build`, the maths in
:mod:`pwt_mitsuba.principal`): per chunk of views, the planes are decoded, the
views' rank-``k`` principal planes solved, each view's mip pyramid formed and
quantised to 8 bits into a :class:`~pwt_mitsuba.plugins.bytestore.ByteStore`, and
the per-light table ``[view * n_lights + light][3 (k + 1)]`` (the scaled principal
directions, then the bias, per RGB channel) kept as 16-bit integers with a scale per
row (:class:`~pwt_mitsuba.plugins.fixedrows.FixedRows`: one 64-byte line a row at
rank 8).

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

__all__ = ["PrincipalStore", "build", "working_bytes"]


def working_bytes(n_planes: int, height: int, width: int, n_lights: int,
                  n_views: int) -> int:
    """Peak bytes of a load beside the store: one chunk of decoded planes (float32) and
    its weighted copy (:func:`~pwt_mitsuba.principal.packet_gram`), its principal planes
    and pyramid, the systems and one view's decode temporaries."""
    hw = height * width
    view = n_planes * hw * 4
    chunk = min(n_views, max(1, PR.CHUNK_BYTES // max(1, view)))
    system = chunk * 3 * n_lights * (n_planes + 2 * PR.BLOCK) * 8
    return 2 * chunk * view + 3 * view + chunk * PR.BLOCK * hw * 4 * 2 + system


class PrincipalStore:
    """Planes and table of every view (see the module doc)."""

    def __init__(self, store: ByteStore, table: FixedRows, rank: int, n_lights: int,
                 residual: float, total: float):
        self.store, self.table, self.rank, self.n_lights = store, table, rank, n_lights
        #: the rank-k truncation energy of the file's values at the measured lights, and
        #: their energy (sum over views)
        self.residual, self.total = residual, total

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
                # the table holds each plane's weight at full level (x 255, see build), so
                # that a row's entries share one scale: bias + (sum_j w_j q_j) / 255
                val = row[base] * q[0]
                for j in range(1, k):
                    val = dr.fma(row[base + j], q[j], val) if jit else val + row[base + j] * q[j]
                val = (dr.fma(val, 1.0 / PR.UNORM, row[base + k]) if jit
                       else val * (1.0 / PR.UNORM) + row[base + k])
                val = val * wv
                acc[c] = val if acc[c] is None else acc[c] + val
        return acc


def build(f, plane_ids, rank: int, levels: int, wavelet: str, progress=None,
          path=None) -> PrincipalStore:
    """The store of file ``f`` (a :class:`~pwt_mitsuba.pwtfile.PWTBTF` of a linear kind):
    the planes ``plane_ids``, ``rank`` principal planes, ``levels`` mip levels of the
    ``wavelet``'s low-pass (the coefficient store's pyramid); ``progress()`` per view."""
    kind = f.kind
    V, L, h, w = f.n_views, f.n_lights, f.height, f.width
    p = len(plane_ids)
    store = ByteStore(V, rank, h, w, levels)
    rows = []
    residual = total = 0.0
    used = set(kind.always_stored)
    for v0, v1 in PR.chunks_of(V, p * h * w * 4):
        views = list(range(v0, v1))
        chunk = PR.read_chunk(kind, views, plane_ids, path)
        used.update(plane_ids[k] for k in chunk.nonzero_planes())
        pr = chunk.solve()
        if chunk.wavelet is not None:
            # the planes as the file stores them: solved from the packets' Gram, k planes
            # synthesised instead of p, their mip levels on the way when the pyramid is
            # the file's wavelet's (principal.packet_planes)
            same = chunk.wavelet == wavelet
            pyr = PR.packet_planes(pr, chunk.X, rank, chunk.wavelet, chunk.bands,
                                   levels if same else 1)
            pyr = pyr if isinstance(pyr, list) else [pyr]
        else:
            pyr = [PR.planes(pr, chunk.X, rank)]                   # [n, k, hw]
        del chunk
        residual += pr.residual(rank)
        total += sum(pr.total)
        for j in range(v1 - v0):
            chain = []
            for lev, P in enumerate(pyr):
                hl, wl = max(h >> lev, 1), max(w >> lev, 1)
                n = rank * hl * wl
                chain.append(C.TensorXf(dr.gather(C.Float, P.array, j * n + dr.arange(C.UInt32, n)),
                                        shape=(rank, hl, wl)))
            if len(chain) < levels:
                chain += mip_chain(chain[-1], levels - len(chain) + 1, wavelet)[1:]
            q, lo, s = PR.quantise(chain)
            store.write_tile(v0 + j, q)
            t = PR.table_rows(pr, j, rank, lo, s)
            # each plane's weight at full level (x 255): a row's entries then share the
            # fixed-point scale with the bias (FixedRows' one exponent per row)
            col = dr.arange(C.UInt32, dr.width(t)) % (rank + 1)
            t = dr.select(col < rank, t * PR.UNORM, t)
            dr.eval(t)
            rows.append(t)
            if progress is not None:
                progress()
        del pyr, pr
        dr.flush_malloc_cache()        # the chunk's buffers, before the next one's
    table = FixedRows(dr.concat(rows) if len(rows) > 1 else rows[0], V * L, 3 * (rank + 1))
    out = PrincipalStore(store, table, rank, L, residual, total)
    #: the planes non-zero in some view (what the solve used; the others add zero rows)
    out.planes_used = sorted(used) or [plane_ids[0]]
    return out
