"""The range-coded stream of ``pwt`` view blocks (codecs ``range-laplace-v2``, ``-v1``).

Each stored band (``hw`` quantised integers) is coded as ``q = mean + y``: ``mean``
is the band's integer median; ``y``, after the band's predictor (:func:`predictor`,
and in v2 a second period along the other axis, :func:`_split`), is range coded (``constriction``'s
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
zig-zag byte planes (``docs/format.md``); on three views of a non-periodic 400^2
capture, 1.6 % against LZMA2's 11.2 % on the same integers.
"""

from __future__ import annotations

import math

import numpy as np

__all__ = ["CODEC", "CODEC_V1", "CODECS", "N_SCALES", "SIDE_BYTES_PER_BAND", "side_bytes",
           "PERIODS", "StreamError",
           "encode_bands", "decode_bands", "scale_indices", "predictor", "alphabet"]

#: the header's ``codec`` of range-coded blocks: v2 (written) range codes the tabulated
#: light functions too (:func:`encode_bands` of ``K`` rows of ``1 x n_lights``); v1
#: (read) keeps them as ``int16`` in the LZMA2 tables
CODEC = "range-laplace-v2"
CODEC_V1 = "range-laplace-v1"
CODECS = (CODEC_V1, CODEC)
#: scale indices 0 (zero band) .. N_SCALES - 1
N_SCALES = 64
#: per band (v2): u8 predictor mode, u8 second period, u8 scale indices of its two parts,
#: u32 zig-zag median (v1: no second period, 7 bytes)
SIDE_BYTES_PER_BAND = 8
_MU0 = 1.0 / 32.0                 # E|y| of scale index 1
_RATIO = 1.189207115002721        # 2 ** 0.25, as a literal (no pow)
_TAIL = 2.0 ** -18                # the alphabet ends where the Laplace tail is below this
_MAX_A = 16384                    # the largest alphabet half-width
_ESC_MIN = 2.0 ** -20             # the escape symbol's least probability
_MODELS: dict = {}


def side_bytes(version: int = 2) -> int:
    """Side-table bytes per band of a ``range-laplace-v<version>`` stream."""
    return SIDE_BYTES_PER_BAND if version >= 2 else SIDE_BYTES_PER_BAND - 1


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


def _alphabets():
    """``A_z`` of every scale index (0 for index 0), an ``int64`` array (cached)."""
    m = _MODELS.get("A")
    if m is None:
        m = _MODELS["A"] = np.array([_model(z)[0] if z else 0 for z in range(N_SCALES)],
                                    dtype=np.int64)
    return m


def _uniform():
    m = _MODELS.get("u16")
    if m is None:
        import constriction
        m = _MODELS["u16"] = constriction.stream.model.Uniform(1 << 16)
    return m


def scale_indices(y):
    """The scale index of each row of ``y`` (``[parts, n]``): 0 for an all-zero row, else
    the index whose ``E|y|`` is nearest in log scale to the row's mean magnitude (the fit
    of the one-parameter family)."""
    ma = np.abs(y).mean(axis=1) if y.shape[1] else np.zeros(y.shape[0])
    with np.errstate(divide="ignore"):
        z = np.rint(4.0 * np.log2(np.maximum(ma, 1e-30) / _MU0)) + 1
    return np.where(ma > 0, np.clip(z, 1, N_SCALES - 1), 0).astype(np.uint8)


def _entropies():
    """Bits per symbol of each scale index's model (0 for index 0; cached)."""
    m = _MODELS.get("H")
    if m is None:
        h = [0.0]
        for z in range(1, N_SCALES):
            _, probs = _pmf(z)
            p = probs / probs.sum()
            h.append(float(-(p * np.log2(p)).sum()))
        m = _MODELS["H"] = np.array(h)
    return m


def _least_bits():
    """The fewest bits a value can take under each scale index's model (``-log2`` of its
    most probable value's probability, less 2 % for the coder's quantised probabilities;
    0 for index 0, whose parts take none; cached)."""
    m = _MODELS.get("least")
    if m is None:
        b = [0.0]
        for z in range(1, N_SCALES):
            _, probs = _pmf(z)
            b.append(0.98 * -math.log2(float(probs.max() / probs.sum())))
        m = _MODELS["least"] = np.array(b)
    return m


#: bits a range coder's stream may hold beyond its symbols' information (its flush)
_SLACK_BITS = 64
#: the most values a stream may decode to per byte of its tables and words: a part of
#: scale index 0 (a periodic band's zero residual) takes no bits at all, so without a cap
#: a few bytes could claim any size (LZMA2's own expansion ends near 7000 bytes a byte);
#: real files stay far below (measured: 3 at 400^2 x 151^2, up to 23 on the built-ins at 5 %
#: of PTM-RGB's bytes and a tiled capture)
MAX_VALUES_PER_BYTE = 1024


def _cost(y):
    """Estimated bits of each row of ``y`` (``[parts, n]``) under its scale index."""
    return _entropies()[scale_indices(y)] * y.shape[1]


def predictor(mode: int) -> tuple:
    """``(axis, P)`` of a band's predictor ``mode`` (0: none -> ``(None, 0)``): the band's
    rows (axis 0; modes 1..127) or columns (axis 1; modes 129..255) from ``P`` on are coded
    as their difference with the row / column ``P`` before."""
    if mode == 0:
        return None, 0
    return (0, mode) if mode < 128 else (1, mode - 128)


#: the predictor periods the encoder tries (each below the band's size)
PERIODS = (1, 2, 3, 4, 5, 6, 8, 10, 12, 16)


def _split(x, mode, q2=0):
    """``(first, residual)`` of bands ``x`` (``[n, h, w]``) under predictor ``mode`` and
    second period ``q2`` (0: none): ``[n, P * w]`` (or ``h * P``) and the differences
    ``[n, rest]``; with ``q2``, the first part's ``P`` rows (columns) are split again along
    the other axis: its first ``q2`` columns (rows) stay, the rest are differences with the
    column (row) ``q2`` before, and go first in the residual."""
    axis, p = predictor(mode)
    n = len(x)
    if axis is None:
        return x.reshape(n, -1), x[:, :0, 0]
    if axis == 1:
        x = x.transpose(0, 2, 1)
    first = x[:, :p]
    res = (x[:, p:] - x[:, :-p]).reshape(n, -1)
    if not q2:
        return first.reshape(n, -1), res
    r2 = (first[:, :, q2:] - first[:, :, :-q2]).reshape(n, -1)
    return first[:, :, :q2].reshape(n, -1), np.concatenate([r2, res], axis=1)


def _periodic_join(first, res, p, rows):
    """``[n, rows, cols]`` from its first ``p`` rows ``[n, p, cols]`` and the differences
    ``[n, rows - p, cols]`` of every later row with the row ``p`` before it."""
    n, _, cols = first.shape
    c = -(-rows // p)
    full = np.empty((n, c * p, cols), dtype=np.int64)
    full[:, :p] = first
    full[:, p:rows] = res
    full[:, rows:] = 0
    v = full.reshape(n, c, p, cols)
    if n * p * cols < 256:             # small slabs: one cumulative sum (fewer calls)
        return np.cumsum(v, axis=1).reshape(n, c * p, cols)[:, :rows]
    for k in range(1, c):              # large slabs: one add per period (numpy's strided
        v[:, k] += v[:, k - 1]         # cumsum over axis 1 is 3-9 x slower here)
    return full[:, :rows]


def _join(first, res, mode, h, w, q2=0):
    """Bands ``[n, h, w]`` from :func:`_split`'s parts (cumulative sums per period)."""
    axis, p = predictor(mode)
    n = len(first)
    if axis is None:
        return first.reshape(n, h, w)
    rows, cols = (h, w) if axis == 0 else (w, h)
    if q2:
        k = p * (cols - q2)
        blk = _periodic_join(first.reshape(n, p, q2).transpose(0, 2, 1),
                             res[:, :k].reshape(n, p, cols - q2).transpose(0, 2, 1), q2, cols)
        first, res = blk.transpose(0, 2, 1), res[:, k:]
    x = _periodic_join(first.reshape(n, p, cols), res.reshape(n, rows - p, cols), p, rows)
    return x if axis == 0 else x.transpose(0, 2, 1)


def _part_sizes(mode, h, w) -> tuple:
    """``(first, residual)`` symbol counts of a band under predictor ``mode``."""
    axis, p = predictor(mode)
    n1 = h * w if axis is None else p * (w, h)[axis]
    return n1, h * w - n1


def _first_sizes(h, w):
    """The first part's size of every mode (an ``int64`` array of 256; cached)."""
    m = _MODELS.get(("n1", h, w))
    if m is None:
        m = _MODELS[("n1", h, w)] = np.array(
            [_part_sizes(k, h, w)[0] if predictor(k)[1] < (h, w)[predictor(k)[0] or 0]
             or k == 0 else 0 for k in range(256)], dtype=np.int64)
    return m


def _second_sizes(modes, q2, h, w):
    """The first part's size of bands with predictor ``modes`` and second periods ``q2``
    (0 where a second period is not allowed: mode 0, or ``q2`` not below the other axis's
    size)."""
    m = modes.astype(np.int64)
    p = np.where(m < 128, m, m - 128)
    other = np.where(m < 128, w, h)
    q = q2.astype(np.int64)
    return np.where((m > 0) & (q < other), p * q, 0)


def _coded_parts(z1, z2, n1, hw):
    """``(z, start, size)``: the coded ``(band, part)`` runs in stream order (by scale
    index, then band, then part): each run's scale index, its first position in the flat
    ``[bands * hw]`` array and its length (``int64`` arrays, one entry per coded part)."""
    nb = len(z1)
    n1 = np.asarray(n1, dtype=np.int64)
    band = np.concatenate([np.arange(nb), np.arange(nb)])
    part = np.concatenate([np.zeros(nb, np.int64), np.ones(nb, np.int64)])
    z = np.concatenate([z1, z2]).astype(np.int64)
    size = np.concatenate([n1, hw - n1])
    start = band * hw + np.where(part == 1, np.concatenate([n1, n1]), 0)
    keep = (z > 0) & (size > 0)
    band, part, z, size, start = band[keep], part[keep], z[keep], size[keep], start[keep]
    order = np.lexsort((part, band, z))
    return z[order], start[order], size[order]


def _stream_order(z1, z2, n1, hw):
    """``(index, z, sizes)``: the flat ``(band, part)`` positions of the coded symbols in
    stream order (:func:`_coded_parts`), and the coded parts' scale indices and sizes in
    that order."""
    z, start, size = _coded_parts(z1, z2, n1, hw)
    ends = np.cumsum(size)
    idx = np.repeat(start - (ends - size), size) + np.arange(int(ends[-1]) if len(ends) else 0)
    return idx, z, size


def _modes(h, w):
    return ([0] + [p for p in PERIODS if p < h] + [128 + p for p in PERIODS if p < w])


def encode_bands(q, h, w, version: int = 2) -> tuple:
    """``(side, words)`` of a view's bands ``q`` (int array ``[bands, h * w]``): ``side``
    per band the ``u8`` predictor modes, then (``version`` 2) the ``u8`` second periods,
    then the ``u8`` scale indices of their first parts, then of their residuals, then the
    ``u32`` zig-zag medians (bytes); ``words`` the range coder's output (bytes,
    little-endian ``u32``).

    Each band's predictor (:func:`predictor`) is the mode of the fewest estimated bits,
    then (version 2) the second period (:func:`_split`; 0: none) of the fewest with it.
    The stream holds, for each scale index in increasing order, the symbols of the parts
    with that index (band order, first part before residual, then texel order), then
    every escaped value (the same order) as its zig-zag value's low 16 bits, then their
    high bits.
    """
    import constriction
    q = np.asarray(q, dtype=np.int64)
    nb, hw = q.shape
    means = (np.partition(q, (hw - 1) // 2, axis=1)[:, (hw - 1) // 2] if hw and nb
             else np.zeros(nb, dtype=np.int64))
    x = (q - means[:, None]).reshape(nb, h, w)
    modes = np.zeros(nb, dtype=np.uint8)
    q2 = np.zeros(nb, dtype=np.uint8)
    best = np.full(nb, np.inf)
    for m in _modes(h, w) if nb else ():
        f, r = _split(x, m)
        c = _cost(f) + (_cost(r) if r.shape[1] else 0.0) + (0.0 if m == 0 else 2.0)
        better = c < best
        modes[better], best[better] = m, c[better]
    if version >= 2:
        for m in np.unique(modes).tolist():
            if m == 0:
                continue
            rows = np.flatnonzero(modes == m)
            xr = x[rows]
            for p2 in PERIODS:
                if p2 >= (w if m < 128 else h):
                    break
                f, r = _split(xr, m, p2)
                c = _cost(f) + _cost(r) + 4.0
                better = c < best[rows]
                q2[rows[better]], best[rows[better]] = p2, c[better]
    # every band's parts, flat in (band, part) order, and their scale indices
    n1 = np.where(q2 > 0, _second_sizes(modes, q2, h, w), _first_sizes(h, w)[modes])
    off = np.arange(nb, dtype=np.int64) * hw
    flat = np.empty(nb * hw, dtype=np.int64)
    z1 = np.zeros(nb, dtype=np.uint8)
    z2 = np.zeros(nb, dtype=np.uint8)
    key = modes.astype(np.int64) * 256 + q2
    for k in np.unique(key).tolist():
        rows = np.flatnonzero(key == k)
        f, r = _split(x[rows], k // 256, k % 256)
        z1[rows] = scale_indices(f)
        flat[off[rows][:, None] + np.arange(f.shape[1])] = f
        if r.shape[1]:
            z2[rows] = scale_indices(r)
            flat[off[rows][:, None] + f.shape[1] + np.arange(r.shape[1])] = r
    enc = constriction.stream.queue.RangeEncoder()
    idx, zk, sk = _stream_order(z1, z2, n1, hw)
    vals = flat[idx]
    escaped = []
    at = 0
    for z in np.unique(zk).tolist():
        n = int(sk[zk == z].sum())
        a, cat, _ = _model(z)
        yz = vals[at:at + n]
        at += n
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
    return (modes.tobytes() + (q2.tobytes() if version >= 2 else b"") + z1.tobytes()
            + z2.tobytes() + zm.astype("<u4").tobytes(), words)


class StreamError(ValueError):
    """A range-coded stream that does not decode (the reader names the file)."""


def decode_bands(side: bytes, words: bytes, nb: int, h: int, w: int, limit: int,
                 version: int = 2):
    """The ``[nb * h * w]`` ``int32`` integers :func:`encode_bands` coded (its
    ``version``); ``limit``: the largest magnitude a value may have (the file's
    ``bits``).  Raises :class:`StreamError` on a stream that does not decode."""
    import constriction
    hw = h * w
    sb = side_bytes(version)
    if len(side) != sb * nb:
        raise StreamError(f"{len(side)} bytes of band tables, expected {sb * nb}")
    if len(words) % 4:
        raise StreamError(f"a range-coded stream of {len(words)} bytes (not whole words)")
    k2 = sb - 4                                 # u8 tables before the u32 medians
    tabs = [np.frombuffer(side, dtype=np.uint8, count=nb, offset=k * nb) for k in range(k2)]
    modes, z1, z2 = tabs[0], tabs[-2], tabs[-1]
    q2 = tabs[1] if version >= 2 else np.zeros(nb, dtype=np.uint8)
    zm = np.frombuffer(side, dtype="<u4", count=nb, offset=k2 * nb).astype(np.int64)
    means = (zm >> 1) ^ -(zm & 1)
    if nb and max(int(z1.max()), int(z2.max())) >= N_SCALES:
        raise StreamError(f"scale index {max(int(z1.max()), int(z2.max()))} (at most "
                          f"{N_SCALES - 1})")
    n1 = _first_sizes(h, w)[modes]
    if nb and not n1.all():
        m = int(modes[np.flatnonzero(n1 == 0)[0]])
        raise StreamError(f"predictor mode {m} (period {predictor(m)[1]}) for bands of "
                          f"{h} x {w}")
    if q2.any():
        n2 = _second_sizes(modes, q2, h, w)
        bad = (q2 > 0) & (n2 == 0)
        if bad.any():
            j = int(np.flatnonzero(bad)[0])
            raise StreamError(f"second period {int(q2[j])} with predictor mode "
                              f"{int(modes[j])} for bands of {h} x {w}")
        n1 = np.where(q2 > 0, n2, n1)
    if nb and int(np.abs(means).max()) > limit:       # a median is one of its band's values
        raise StreamError(f"a coefficient of magnitude {int(np.abs(means).max())} (the "
                          f"most allowed is {limit})")
    if nb * hw > MAX_VALUES_PER_BYTE * max(len(side) + len(words), 1):
        raise StreamError(f"{nb} bands of {h} x {w} values from {len(side) + len(words)} "
                          f"bytes: more than {MAX_VALUES_PER_BYTE} values a byte")
    zk, starts, sizes = _coded_parts(z1, z2, n1, hw)
    # sized before decoding: a range decoder decodes any count from any stream (past its
    # end as if padded), so the count must fit the words at the models' fewest bits
    total = int(sizes.sum())
    least = float(np.dot(sizes, _least_bits()[zk])) if len(zk) else 0.0
    if least > 8 * len(words) + _SLACK_BITS:
        raise StreamError(f"{total} coded values need at least "
                          f"{math.ceil(least / 8)} bytes; the stream has {len(words)}")
    # int32 while every sum below stays in range (|value - median| <= 2 limit is checked
    # before a median is added)
    small = limit < (1 << 29)
    flat = np.zeros(nb * hw, dtype=np.int32 if small else np.int64)
    w32 = np.frombuffer(words, dtype="<u4").astype(np.uint32)
    # zk is sorted: one decode call per scale index, each into its slice of one array in
    # stream order; escapes found by one max per call group; then every run to its place:
    # slice by slice for long runs, by one index array for short ones
    cuts = np.flatnonzero(np.diff(zk, prepend=-1))
    group_z = zk[cuts].tolist()
    group_n = np.add.reduceat(sizes, cuts).tolist() if len(cuts) else []
    offs = np.cumsum(sizes) - sizes                   # each run's place in stream order
    vals = np.empty(total, dtype=flat.dtype)
    try:
        dec = constriction.stream.queue.RangeDecoder(w32)
        at = 0
        for z, n in zip(group_z, group_n):
            a, cat, _ = _model(z)
            np.subtract(dec.decode(cat, n), a, out=vals[at:at + n], casting="unsafe")
            at += n
        if total:
            a_of = _alphabets()[zk[cuts]]
            g0 = offs[cuts]                        # each call group's first value
            hit = np.flatnonzero(np.maximum.reduceat(vals, g0) > a_of)
            if len(hit):
                esc = np.concatenate([np.flatnonzero(vals[g0[g]:g0[g] + group_n[g]] > a_of[g])
                                      + g0[g] for g in hit.tolist()])
                n_esc = len(esc)
                u = np.asarray(dec.decode(_uniform(), 2 * n_esc), dtype=np.int64)
                u = u[:n_esc] | (u[n_esc:] << 16)
                vals[esc] = (u >> 1) ^ -(u & 1)
        if total and total < 512 * len(sizes):         # short runs on average
            flat[np.repeat(starts - offs, sizes) + np.arange(total)] = vals
        else:
            for s0, o, n in zip(starts.tolist(), offs.tolist(), sizes.tolist()):
                flat[s0:s0 + n] = vals[o:o + n]
    except (ValueError, RuntimeError, OverflowError, AssertionError) as e:
        raise StreamError(f"range-coded stream does not decode ({e})") from None
    flat = flat.reshape(nb, hw)

    def too_big(x, bound):
        if x.size and max(-int(x.min()), int(x.max())) > bound:
            raise StreamError(f"a coefficient of magnitude {max(-int(x.min()), int(x.max()))} "
                              f"(the most allowed is {limit})")

    plain = modes == 0
    if not plain.all():                 # predicted bands: cumulative sums in int64
        key = modes.astype(np.int64) * 256 + q2
        by_key = np.argsort(key, kind="stable")
        sk = key[by_key]
        cuts = np.flatnonzero(np.diff(sk, prepend=-1)).tolist() + [nb]
        for c0, c1 in zip(cuts[:-1], cuts[1:]):
            k, rows = int(sk[c0]), by_key[c0:c1]
            if k == 0:
                continue
            k1 = int(n1[rows[0]])
            x = _join(flat[rows, :k1], flat[rows, k1:], k // 256, h, w, k % 256)
            x = x.reshape(len(rows), hw) + means[rows, None]
            too_big(x, limit)
            flat[rows] = x
    if plain.all():
        too_big(flat, 2 * limit)
        flat += means[:, None].astype(flat.dtype)
        too_big(flat, limit)
    elif plain.any():
        x = flat[plain]
        too_big(x, 2 * limit)
        x += means[plain, None].astype(flat.dtype)
        too_big(x, limit)
        flat[plain] = x
    # a fresh array, never a view of ``flat``: handed to ``C.Int32`` a view crashed later
    # in the process at 400^2 (memory freed under Dr.Jit), an owned copy does not
    return flat.reshape(-1).astype(np.int32)
