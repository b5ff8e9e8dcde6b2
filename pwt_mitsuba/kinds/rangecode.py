"""The range-coded coefficient stream of ``pwt`` view blocks (codec ``range-laplace-v1``).

Each stored band (``hw`` quantised integers) is coded as ``q = mean + y``: ``mean``
is the band's integer median, ``y`` is range coded (``constriction``'s
``RangeEncoder``, a queue: decoded in coding order) with a discretised Laplace
model chosen per band from a fixed family of :data:`N_SCALES` - 1 scales
(``scale`` index ``z``, 1/4 octave apart; ``z = 0``: every ``y`` is 0, nothing
coded).  A model is a categorical distribution over ``y`` in ``[-A_z, A_z]``
plus an escape symbol; an escaped ``y`` follows the band's symbols as its
zig-zag value in two uniform 16-bit symbols.  The tables are computed with
IEEE-exact operations only (``+ - * /``, ``sqrt``), so encoder and decoder build
the same models on every machine.

The block stores, besides the words, ``z`` (``u8``) and ``mean`` (zig-zag ``u32``)
per band; :mod:`pwt_mitsuba.kinds.pwt` keeps them with the block's other tables.
Measured on the built-in materials, a per-band Laplace model with its median costs
about 4 % above the bands' empirical entropies, against 25 % for LZMA2 on
zig-zag byte planes (``docs/format.md``).
"""

from __future__ import annotations

import math

import numpy as np

__all__ = ["CODEC", "N_SCALES", "SIDE_BYTES_PER_BAND", "StreamError", "encode_bands",
           "decode_bands", "scale_indices", "alphabet"]

#: the header's ``codec`` of range-coded blocks
CODEC = "range-laplace-v1"
#: scale indices 0 (zero band) .. N_SCALES - 1
N_SCALES = 64
#: per band: u8 scale index, u32 zig-zag median
SIDE_BYTES_PER_BAND = 5
_MU0 = 1.0 / 32.0                 # E|y| of scale index 1
_RATIO = 1.189207115002721        # 2 ** 0.25, as a literal (no pow)
_TAIL = 2.0 ** -18                # the alphabet ends where the Laplace tail is below this
_MAX_A = 16384                    # the largest alphabet half-width
_ESC_MIN = 2.0 ** -20             # the escape symbol's least probability
_MODELS: dict = {}


def _pmf(z: int):
    """``(A, probabilities)`` of scale index ``z >= 1`` (IEEE-exact operations only)."""
    mu = _MU0
    for _ in range(z - 1):
        mu *= _RATIO
    s = (-1.0 + math.sqrt(1.0 + 4.0 * mu * mu)) / (2.0 * mu)     # E|y| = s / (1 - s^2)
    t = s * s
    half = [1.0 - s]                                             # P(0), P(1), ...
    p = 0.5 * (1.0 - t) * s
    while len(half) <= _MAX_A and p > _TAIL:
        half.append(p)
        p *= t
    a = len(half) - 1
    tail = 0.0
    for v in half[1:]:
        tail += 2.0 * v
    esc = max(1.0 - half[0] - tail, _ESC_MIN)
    probs = half[:0:-1] + half + [esc]
    return a, np.array(probs, dtype=np.float64)


def alphabet(z: int) -> int:
    """The half-width ``A_z`` of scale index ``z``'s alphabet."""
    return _model(z)[0]


def _model(z: int):
    """``(A, categorical model, cost in bits per symbol)`` of scale index ``z`` (cached)."""
    m = _MODELS.get(z)
    if m is None:
        import constriction
        a, probs = _pmf(z)
        cat = constriction.stream.model.Categorical(probs, perfect=False)
        cost = -np.log2(probs / probs.sum())
        cost[-1] += 32.0
        m = _MODELS[z] = (a, cat, cost)
    return m


def _uniform():
    m = _MODELS.get("u16")
    if m is None:
        import constriction
        m = _MODELS["u16"] = constriction.stream.model.Uniform(1 << 16)
    return m


def scale_indices(y):
    """The scale index of each band of ``y`` (``[bands, hw]``, medians removed): 0 for an
    all-zero band, else the index whose ``E|y|`` is nearest in log scale to the band's
    mean magnitude (the fit of the one-parameter family)."""
    ma = np.abs(y).mean(axis=1) if y.shape[1] else np.zeros(y.shape[0])
    with np.errstate(divide="ignore"):
        z = np.rint(4.0 * np.log2(np.maximum(ma, 1e-30) / _MU0)) + 1
    return np.where(ma > 0, np.clip(z, 1, N_SCALES - 1), 0).astype(np.uint8)


def encode_bands(q) -> tuple:
    """``(side, words)`` of a view's bands ``q`` (int array ``[bands, hw]``): ``side`` the
    ``u8`` scale indices then the ``u32`` zig-zag medians (bytes), ``words`` the range
    coder's output (bytes, little-endian ``u32``).

    The stream holds, for each scale index in increasing order, the symbols of the bands
    with that index (band order, then texel order), then every escaped value (the same
    order) as its zig-zag value's low 16 bits, then their high bits.
    """
    import constriction
    q = np.asarray(q, dtype=np.int64)
    nb, hw = q.shape
    means = (np.partition(q, (hw - 1) // 2, axis=1)[:, (hw - 1) // 2] if hw and nb
             else np.zeros(nb, dtype=np.int64))
    y = q - means[:, None]
    zs = scale_indices(y)
    enc = constriction.stream.queue.RangeEncoder()
    escaped = []
    for z in np.unique(zs[zs > 0]).tolist():
        a, cat, _ = _model(z)
        yz = y[zs == z].reshape(-1)
        esc = np.abs(yz) > a
        enc.encode(np.where(esc, 2 * a + 1, yz + a).astype(np.int32), cat)
        if esc.any():
            escaped.append(yz[esc])
    if escaped:
        ye = np.concatenate(escaped)
        u = (ye << 1) ^ (ye >> 63)
        enc.encode(np.concatenate([u & 0xFFFF, u >> 16]).astype(np.int32), _uniform())
    zm = ((means << 1) ^ (means >> 63)).astype(np.uint32)
    words = enc.get_compressed().astype("<u4").tobytes()
    return zs.tobytes() + zm.astype("<u4").tobytes(), words


class StreamError(ValueError):
    """A range-coded stream that does not decode (the reader names the file)."""


def decode_bands(side: bytes, words: bytes, nb: int, hw: int, limit: int):
    """The ``[nb * hw]`` ``int32`` integers :func:`encode_bands` coded; ``limit``: the
    largest magnitude a value may have (the file's ``bits``).  Raises
    :class:`StreamError` on a stream that does not decode."""
    import constriction
    if len(side) != SIDE_BYTES_PER_BAND * nb:
        raise StreamError(f"{len(side)} bytes of band tables, expected "
                          f"{SIDE_BYTES_PER_BAND * nb}")
    if len(words) % 4:
        raise StreamError(f"a range-coded stream of {len(words)} bytes (not whole words)")
    zs = np.frombuffer(side, dtype=np.uint8, count=nb)
    if nb and int(zs.max()) >= N_SCALES:
        raise StreamError(f"scale index {int(zs.max())} (at most {N_SCALES - 1})")
    zm = np.frombuffer(side, dtype="<u4", count=nb, offset=nb).astype(np.int64)
    means = (zm >> 1) ^ -(zm & 1)
    out = np.repeat(means, hw).reshape(nb, hw)
    w = np.frombuffer(words, dtype="<u4").astype(np.uint32)
    try:
        dec = constriction.stream.queue.RangeDecoder(w)
        escs = []
        for z in np.unique(zs[zs > 0]).tolist():
            a, cat, _ = _model(z)
            rows = np.flatnonzero(zs == z)
            y = np.asarray(dec.decode(cat, len(rows) * hw), dtype=np.int64) - a
            esc = y == a + 1
            if esc.any():
                escs.append((rows, esc))
            out[rows] += y.reshape(len(rows), hw)
        n_esc = sum(int(e.sum()) for _, e in escs)
        if n_esc:
            u = np.asarray(dec.decode(_uniform(), 2 * n_esc), dtype=np.int64)
            u = u[:n_esc] | (u[n_esc:] << 16)
            vals = (u >> 1) ^ -(u & 1)
            at = 0
            for rows, esc in escs:
                a = _model(int(zs[rows[0]]))[0]
                e2 = esc.reshape(len(rows), hw)
                n = int(e2.sum())
                sub = out[rows]
                sub[e2] += vals[at:at + n] - (a + 1)
                out[rows] = sub
                at += n
    except (ValueError, RuntimeError, OverflowError) as e:
        raise StreamError(f"range-coded stream does not decode ({e})") from None
    if out.size and int(np.abs(out).max()) > limit:
        raise StreamError(f"a coefficient of magnitude {int(np.abs(out).max())} (the header's "
                          f"bits allow {limit})")
    return out.reshape(-1).astype(np.int32)
