"""The bitstream: view payloads, the LZMA pool, the header and the exact distortion.

:func:`encode_all` writes, at one step, the LZMA2 block of every view (its
kept bands' quantised integers, zig-zag coded and split into byte planes,
:func:`pwt_mitsuba.kinds.pwt_payload`) and measures the exact distortion by
inverse wavelet transform of every light function's error image.  LZMA runs
on a thread pool (it releases the GIL) while the distortion's kernels run.
"""

from __future__ import annotations

import lzma
import os
from dataclasses import dataclass

import drjit as dr

from pwt_mitsuba import compute as C
from pwt_mitsuba import container, wavelets
from pwt_mitsuba.progress import Progress
from pwt_mitsuba.kinds import (LZMA_CODEC, LZMA_FILTERS, RANGE_CODEC, band_order, pwt_header,
                               pwt_payload, range_block)
from pwt_mitsuba.principal import render_field
from pwt_mitsuba.pwtfile import header_bytes

from .allocation import choose
from .ratemodel import round_to_steps
from .store import host

__all__ = ["ENCODE_FILTERS", "ViewChoice", "Encoded", "encode_all", "encode_chunk", "Coder",
           "stored_counts", "kept_bands", "header", "header_size", "blocks_bytes", "lzma_block"]

#: LZMA2 encoder settings of the view blocks.  The match finder, its depth and
#: nice length only steer the encoder's search: the stream is plain LZMA2 that
#: :data:`pwt_mitsuba.kinds.LZMA_FILTERS` (same dictionary, same lc/lp/pb)
#: decodes.  On quantised coefficient planes, hash-chain-3 with nice length 8
#: and depth 1 is ~4x faster than preset 6, and 25 % faster than binary-tree-2
#: (nice length 16, depth 4) with 1.5-2.6 % fewer bytes (leather, corduroy).
ENCODE_FILTERS = [dict(LZMA_FILTERS[0], mode=lzma.MODE_NORMAL, mf=lzma.MF_HC3, nice_len=8,
                       depth=1)]
#: bytes the rate control counts beyond the container's fixed part (signature, version,
#: header length, header, two CRCs): a margin; it steers the size-target search, so the
#: files the encoder writes depend on it
HEADER_MARGIN_BYTES = 16
POOL_WORKERS = max(1, min(8, os.cpu_count() or 1))
_POOL = None


#: ``--coder`` -> the header's ``codec``
CODECS = {"lzma": LZMA_CODEC, "range": RANGE_CODEC}


def lzma_block(payload: bytes) -> bytes:
    """One PWT view block (see :func:`pwt_mitsuba.kinds.pwt_block`), fast search."""
    return lzma.compress(payload, format=lzma.FORMAT_RAW, filters=ENCODE_FILTERS)


def lzma_pool():
    """A shared thread pool for LZMA (which releases the GIL)."""
    global _POOL
    if _POOL is None:
        from concurrent.futures import ThreadPoolExecutor
        _POOL = ThreadPoolExecutor(max_workers=POOL_WORKERS, thread_name_prefix="pwt-lzma")
    return _POOL


def blocks_bytes(blocks) -> int:
    """Bytes the view blocks take in the file (each with its view-table entry)."""
    return sum(container.view_bytes(len(b)) for b in blocks)


@dataclass(frozen=True)
class ViewChoice:
    """One view's light basis per (subband, channel): per basis name (registry order)
    its choice table (a polynomial degree, -1: none; a principal-function count, 0: none)."""

    choices: dict


@dataclass(frozen=True)
class Encoded:
    """What :func:`encode_all` returns."""

    blocks: list | None           # LZMA blocks of the requested views (None: not coded)
    distortion: float | None      # exact total squared error (None: not measured)
    choices: list                 # ViewChoice of every view the model sees
    estimated_bytes: list         # the model's bytes per requested view (calibration)


def kept_bands(layout, degrees, principal_counts):
    """Stored bands of a view in file order (:func:`pwt_mitsuba.kinds.band_order`, with
    the principal functions numbered after the span: ``layout.band``)."""
    return band_order(layout.n_subbands, layout.poly_cum, layout.n_span, degrees,
                      principal_counts)


def stored_counts(allocation, v) -> dict:
    """Per tabulated basis name: the functions view ``v`` stores under ``allocation``."""
    return {name: counts[v] for name, counts in allocation.stored_per_view.items()}


def _payload_fields(enc, choice, stored, v) -> dict:
    """Every basis's :meth:`~encoder.pwt.bases.LightBasis.payload_fields` for view ``v``
    (``stored``: :func:`stored_counts`)."""
    fields = {}
    for name, basis in enc.bases.items():
        tables = enc.analysis.tables.get(name)
        kept = tables[v][:stored[name]] if tables else ()
        fields.update(basis.payload_fields(choice.choices[name], kept))
    return fields


def quantise(enc, cw, delta):
    """``(integers, step, band)`` of a chunk's coefficients at step ``delta``."""
    lay = enc.layout
    band = dr.arange(C.UInt32, dr.width(cw)) // lay.subband_texels
    step = (dr.gather(C.Float, enc.step_multipliers_array, band % lay.n_subbands)
            * dr.opaque(C.Float, delta))
    q = round_to_steps(cw, step, enc.dead_zone)
    return q, step, band


def _view_planes(layout, zigzag, bands, view_in_chunk, nbytes) -> bytes:
    """A view's kept bands' zig-zag integers as ``nbytes`` byte planes."""
    import numpy as np
    if not bands:
        return b""
    texels = layout.subband_texels
    p = dr.arange(C.UInt32, len(bands) * texels)
    j = p // texels
    src = (dr.gather(C.UInt32, C.UInt32(bands), j) * texels + (p - j * texels)
           + view_in_chunk * layout.view_elements)
    u = C.to_numpy(dr.gather(C.UInt32, zigzag, src), "uint32")
    return b"".join(((u >> np.uint32(8 * i)) & np.uint32(255)).astype(np.uint8).tobytes()
                    for i in range(nbytes))


def _view_integers(layout, qi, bands, view_in_chunk):
    """A view's kept bands' integers, ``[bands, hw]`` (numpy ``int32``)."""
    import numpy as np
    texels = layout.subband_texels
    if not bands:
        return np.zeros((0, texels), dtype=np.int32)
    p = dr.arange(C.UInt32, len(bands) * texels)
    j = p // texels
    src = (dr.gather(C.UInt32, C.UInt32(bands), j) * texels + (p - j * texels)
           + view_in_chunk * layout.view_elements)
    return C.to_numpy(dr.gather(C.Int32, qi, src), "int32").reshape(len(bands), texels)


def _range_block(q, fields) -> bytes:
    return range_block(q=q, compress=lzma_block, **fields)


def _chunk_distortion(enc, allocation, cw, q, step, band, v0, v1) -> list:
    """Exact squared error of every view of a chunk (host list).

    The error of every span function's coefficient image (the base's and
    the completion ``W``; a band coded with a tabulated basis contributes its
    ``M = U^T V`` times their dequantised coefficients), inverse transformed.
    """
    lay = enc.layout
    ns, texels, na = lay.n_subbands, lay.subband_texels, lay.n_span
    ns3 = ns * 3
    bl = dr.arange(C.UInt32, (v1 - v0) * lay.n_bands)
    vl = bl // lay.n_bands
    b = bl - vl * lay.n_bands
    k = b // (3 * ns)
    ch = (b // ns) % 3
    s = b % ns
    g = (vl + v0) * ns3 + s * 3 + ch
    kept = None
    for i, (name, basis) in enumerate(enc.bases.items()):
        first, _ = lay.stored(i)
        n_kept = basis.kept_count(dr.gather(C.Int32, allocation.choices[name], g))
        here = (k >= first) & (C.Int32(k) - first < n_kept)
        kept = here if kept is None else kept | here
    mask = dr.gather(C.Float, dr.select(kept, 1.0, 0.0), band)
    deq = q * step * mask
    # error of the span functions (first n_span) of every band of the chunk
    per_v = na * 3 * ns * texels
    e = dr.arange(C.UInt32, (v1 - v0) * per_v)
    ve = e // per_v
    off = e - ve * per_v                      # within the view's span part
    src = ve * lay.view_elements + off
    err = dr.gather(C.Float, cw, src) - dr.gather(C.Float, deq, src)
    if enc.analysis.projections:
        ka = off // (3 * ns * texels)
        rest = off - ka * (3 * ns * texels)   # (ch, s, texel) offset
    for i, name in enumerate(enc.bases):
        if name not in enc.analysis.projections:
            continue
        first, K = lay.stored(i)
        for t in range(K):
            m = dr.gather(C.Float, enc.analysis.projections[name], ((ve + v0) * na + ka) * K + t)
            dq = dr.gather(C.Float, deq, ve * lay.view_elements + (first + t) * 3 * ns * texels
                           + rest)
            err -= m * dq
    img = wavelets.wp_reconstruct(
        C.TensorXf(err, shape=((v1 - v0) * na * 3, ns, lay.subband_height,
                               lay.subband_width, 1)), enc.wavelet)
    dv = C.block_sum(img.array * img.array, per_v)        # (bits: data only)
    dr.eval(dv)
    return host(dv)


def encode_all(enc, delta, kappa, caps=None, label=None, *, views=None, exact=True,
               blocks=True) -> Encoded:
    """Encode at step ``delta`` with the rate model scaled by ``kappa`` under ``caps``.

    ``views`` restricts the work to some views (rate calibration on a
    sample); ``exact=False`` skips the distortion, ``blocks=False`` the
    entropy coding.  ``label`` names the progress line (``None``: none).
    """
    allocation = choose(enc, delta, enc.rate_model.stats(delta), kappa, caps)
    lay = enc.layout
    ns3 = lay.n_subbands * 3
    n_views = enc.n_model_views
    want = list(range(n_views)) if views is None else sorted(set(int(v) for v in views))
    wanted = set(want)
    flat = {name: host(c, "int32") for name, c in allocation.choices.items()}
    choices = [ViewChoice({name: t[v * ns3:(v + 1) * ns3] for name, t in flat.items()})
               for v in range(n_views)]
    prog = Progress(len(want), label or "pwt-encode: write",
                    enabled=enc.progress and label is not None)
    coder = Coder(enc.coder) if blocks else None
    dist = 0.0
    for ci, (v0, v1) in enumerate(enc.chunks):
        if not any(v0 <= v < v1 for v in want):
            continue
        coded = [(v, choices[v], stored_counts(allocation, v)) for v in range(v0, v1)
                 if v in wanted]
        dv = encode_chunk(enc, allocation, enc.store.get(ci), delta, v0, v1, coded, coder,
                          exact=exact, progress=prog)
        if exact:
            dist += sum(x for j, x in enumerate(dv) if v0 + j in wanted)
    return Encoded(blocks=coder.blocks() if blocks else None,
                   distortion=dist + enc.analysis.fit_residual_total if exact else None,
                   choices=choices,
                   estimated_bytes=[allocation.bytes_per_view[v] for v in want])


class Coder:
    """View blocks coded on the shared pool (:func:`lzma_pool`), in submission order;
    at most a few payloads wait for the coder (a 400^2 x 151^2 view's is tens of MB).
    ``coder``: ``lzma`` (:func:`submit` a payload) or ``range`` (:func:`submit` the
    integers and the tables' fields)."""

    def __init__(self, coder="lzma"):
        self.pool = lzma_pool()
        self.coder = coder
        self.futures = []
        self.coded = 0

    def submit(self, payload, fields=None) -> None:
        if self.coder == "range":
            self.futures.append(self.pool.submit(_range_block, payload, fields))
        else:
            self.futures.append(self.pool.submit(lzma_block, payload))
        while len(self.futures) - self.coded > 2 * POOL_WORKERS:
            self.futures[self.coded].result()
            self.coded += 1

    def blocks(self) -> list:
        return [f.result() for f in self.futures]


def encode_chunk(enc, allocation, cw, delta, v0, v1, coded, coder, *, exact=True,
                 progress=None):
    """One store chunk's part of :func:`encode_all`: the coefficients ``cw`` of views
    ``v0 .. v1 - 1`` quantised at step ``delta``; the payload of every ``(v, ViewChoice,
    stored counts)`` of ``coded`` to ``coder`` (a :class:`Coder`; ``None``: no entropy
    coding), then with ``exact`` the exact squared error of every view of the chunk (a
    host list; else ``None``).  ``allocation.choices`` and ``enc.analysis`` are indexed
    by the same view numbers as ``v0``; a view's block and error depend on its own
    coefficients and choices only."""
    lay = enc.layout
    nbytes = (enc.bits + 7) // 8
    q, step, band = quantise(enc, cw, delta)
    # entropy coding first: LZMA (on the pool) runs while the exact distortion's
    # kernels do
    if coder is not None and coder.coder == "range":
        qi = C.Int32(q)
        dr.eval(qi)
        for v, c, stored in coded:
            ints = _view_integers(lay, qi, kept_bands(lay, *c.choices.values()), v - v0)
            fields = _payload_fields(enc, c, stored, v)
            fields["shape"] = (lay.subband_height, lay.subband_width)
            coder.submit(ints, fields)
            del ints
            if progress is not None:
                progress.update()
    elif coder is not None:
        qi = C.Int32(q)
        zigzag = C.UInt32((qi << 1) ^ (qi >> 31))
        dr.eval(zigzag)
        for v, c, stored in coded:
            planes = _view_planes(lay, zigzag, kept_bands(lay, *c.choices.values()),
                                  v - v0, nbytes)
            payload = pwt_payload(planes=planes, **_payload_fields(enc, c, stored, v))
            del planes
            coder.submit(payload)
            del payload
            if progress is not None:
                progress.update()
    if exact:
        return _chunk_distortion(enc, allocation, cw, q, step, band, v0, v1)
    return None


def header(enc, delta) -> dict:
    """The ``.pwt`` header of ``enc``'s file at step ``delta``."""
    btf = enc.btf
    fields = {k: v for b in enc.bases.values() for k, v in b.header_fields().items()}
    return pwt_header(name=btf.name, width=btf.width, height=btf.height,
                      view_dirs=btf.view_dirs, light_dirs=btf.light_dirs,
                      wavelet=enc.wavelet, depth=enc.depth, step=delta,
                      subband_scale=enc.step_multipliers, bits=enc.bits,
                      basis_mode=enc.basis_mode, cosine_included=btf.cosine_included,
                      meta=dict(btf.meta, encoder="pwt-encode"), sampling=enc.sampling,
                      render=render_field(enc.render_rank, enc.render_rotation),
                      codec=CODECS[enc.coder], **fields)


def header_size(enc) -> int:
    """Bytes the rate control counts for the file besides the views' blocks and entries."""
    return container.fixed_bytes(len(header_bytes(header(enc, 1.0)))) + HEADER_MARGIN_BYTES
