"""2-D wavelet packet transforms by lifting, over whole batches of images.

Decomposes a batch of images ``[N, H, W, C]`` (e.g. every light image of one
BTF view at once) into a **full wavelet packet tree**: every level splits every
subband into four children, so depth ``D`` gives ``4**D`` subbands of
``(H >> D) x (W >> D)`` coefficients.  Boundaries are **periodic** (BTF
textures tile), so ``H`` and ``W`` must be divisible by ``2**D``.

Wavelets (lifting schemes; both analysis filters scaled to unit L2 norm, so
the transforms are orthonormal (Haar) or nearly so (CDF)):

* ``haar``  -- orthonormal Haar;
* ``cdf53`` -- CDF 5/3 (LeGall, JPEG 2000 lossless filter);
* ``cdf97`` -- CDF 9/7 (JPEG 2000 lossy filter).

Layout and subband addressing (PyWavelets ``WaveletPacket2D`` naming): the
coefficients are a tensor ``[N, 4**D, H >> D, W >> D, C]``; subband ``s`` has
the path of ``D`` letters from ``'ahvd'`` (one per level, coarse to fine)
that spells ``s`` in base 4: ``a`` = low-pass along both axes, ``h`` =
high-pass along y (rows) and low-pass along x, ``v`` = low-pass along y and
high-pass along x, ``d`` = high-pass along both.

Everything runs as Dr.Jit gathers and fused arithmetic on the compute backend:
no loop over pixels, images or subbands.

Example
-------
>>> from pwt_mitsuba import compute as C
>>> import drjit as dr
>>> x = C.TensorXf(dr.arange(C.Float, 2 * 8 * 8 * 3) * 0.01, shape=(2, 8, 8, 3))
>>> c = wp_decompose(x, "cdf97", depth=2)
>>> c.shape, subband_paths(2)[:3]
((2, 16, 2, 2, 3), ['aa', 'ah', 'av'])
>>> y = wp_reconstruct(c, "cdf97")
>>> dr.max(dr.abs(y.array - x.array), axis=None)[0] < 1e-5
True
"""

from __future__ import annotations

import math
from functools import lru_cache

import drjit as dr

from . import compute as C
from .errors import BTFError

__all__ = ["WAVELETS", "wp_decompose", "wp_reconstruct", "subband_paths", "subband_index",
           "subband", "synthesis_weights", "lowpass_gain", "packet_depth", "max_depth",
           "check_shape"]

_ALPHA, _BETA, _GAMMA, _DELTA = -1.586134342059924, -0.052980118572961, \
    0.882911075530934, 0.443506852043971

#: lifting steps per wavelet: (target, ((shift, weight), ...)); target 'd'
#: (odd / detail samples) is updated from the even/smooth sequence, 's' from d.
_STEPS = {
    "haar": (("d", ((0, -1.0),)), ("s", ((0, 0.5),))),
    "cdf53": (("d", ((0, -0.5), (1, -0.5))), ("s", ((-1, 0.25), (0, 0.25)))),
    "cdf97": (("d", ((0, _ALPHA), (1, _ALPHA))), ("s", ((-1, _BETA), (0, _BETA))),
              ("d", ((0, _GAMMA), (1, _GAMMA))), ("s", ((-1, _DELTA), (0, _DELTA)))),
}

WAVELETS = tuple(_STEPS)
_CHILD = "ahvd"


def _lift_list(x, steps):
    """Reference lifting on a Python list (periodic), without scaling."""
    n = len(x) // 2
    s = [x[2 * k] for k in range(n)]
    d = [x[2 * k + 1] for k in range(n)]
    for target, taps in steps:
        if target == "d":
            d = [d[k] + sum(w * s[(k + sh) % n] for sh, w in taps) for k in range(n)]
        else:
            s = [s[k] + sum(w * d[(k + sh) % n] for sh, w in taps) for k in range(n)]
    return s, d


@lru_cache(maxsize=None)
def _scales(wavelet):
    """(low, high) factors making both analysis filters unit-norm."""
    steps = _STEPS[wavelet]
    n = 32
    e_lo = e_hi = 0.0
    for pos in (n // 2, n // 2 + 1):
        imp = [0.0] * n
        imp[pos] = 1.0
        s, d = _lift_list(imp, steps)
        e_lo += sum(v * v for v in s)
        e_hi += sum(v * v for v in d)
    return 1.0 / math.sqrt(e_lo), 1.0 / math.sqrt(e_hi)


@lru_cache(maxsize=None)
def lowpass_gain(wavelet: str) -> float:
    """What one 2-D level's low-pass band (``a``) makes of a constant image of 1: the
    product of both axes' DC gains (2 for Haar, 1.922 for CDF 9/7, 1.391 for CDF 5/3 --
    the analysis filters have unit L2 norm, not unit DC gain).  Dividing by it keeps an
    image's mean (:func:`pwt_mitsuba.plugins.mipmaps.mip_chain`).

    >>> round(lowpass_gain("haar"), 6), round(lowpass_gain("cdf97"), 4)
    (2.0, 1.9223)
    """
    wavelet, steps = _steps(wavelet)
    s, _ = _lift_list([1.0] * 16, steps)
    klo, _ = _scales(wavelet)
    return (s[0] * klo) ** 2


def _steps(wavelet):
    w = str(wavelet).lower()
    if w not in _STEPS:
        raise BTFError(None, f"unknown wavelet {wavelet!r}; choose one of {', '.join(WAVELETS)}")
    return w, _STEPS[w]


def max_depth(height: int, width: int) -> int:
    """Deepest packet tree the image size allows (each level halves both sides)."""
    d = 0
    while height % (2 << d) == 0 and width % (2 << d) == 0:
        d += 1
    return d


def check_shape(height: int, width: int, depth: int):
    """Raise :class:`BTFError` unless ``depth`` levels fit ``height x width``."""
    if depth < 0:
        raise BTFError(None, f"wavelet depth {depth} is negative")
    if depth > max_depth(height, width):
        raise BTFError(None, f"a {width} x {height} image cannot take {depth} wavelet levels "
                             f"(sides must be divisible by {1 << depth}; at most "
                             f"{max_depth(height, width)} levels fit)")


# -- index helpers (flat arrays with a logical shape [A, L, B]) -----------------
def _split(x, A, L, B):
    """Even and odd samples along the middle axis: two [A, L/2, B] arrays."""
    n = L // 2
    p = dr.arange(C.UInt32, A * n * B)
    a = p // (n * B)
    r = p - a * (n * B)
    k = r // B
    b = r - k * B
    base = a * (L * B) + b
    return dr.gather(C.Float, x, base + (2 * k) * B), dr.gather(C.Float, x, base + (2 * k + 1) * B)


def _roll(y, A, n, B, shift):
    """y[a, (k + shift) mod n, b] -- periodic shift along the middle axis."""
    if shift % n == 0:
        return y
    p = dr.arange(C.UInt32, A * n * B)
    a = p // (n * B)
    r = p - a * (n * B)
    k = r // B
    b = r - k * B
    k2 = (k + (shift % n)) % n
    return dr.gather(C.Float, y, a * (n * B) + k2 * B + b)


def _merge(s, d, A, n, B):
    """Interleave [A, n, B] arrays s (even) and d (odd) into [A, 2n, B]."""
    L = 2 * n
    p = dr.arange(C.UInt32, A * L * B)
    a = p // (L * B)
    r = p - a * (L * B)
    l = r // B
    b = r - l * B
    k = l // 2
    odd = (l - 2 * k) == 1
    src = a * (n * B) + k * B + b
    return dr.select(odd, dr.gather(C.Float, d, src), dr.gather(C.Float, s, src))


def _apply(target_seq, other, taps, A, n, B, sign):
    acc = target_seq
    for sh, w in taps:
        acc = acc + (sign * w) * _roll(other, A, n, B, sh)
    return acc


def _forward_1d(x, A, L, B, wavelet):
    wavelet, steps = _steps(wavelet)
    if L % 2 or L < 2:
        raise BTFError(None, f"cannot split a periodic axis of length {L}")
    n = L // 2
    s, d = _split(x, A, L, B)
    for target, taps in steps:
        if target == "d":
            d = _apply(d, s, taps, A, n, B, 1.0)
        else:
            s = _apply(s, d, taps, A, n, B, 1.0)
        dr.eval(s, d)
    klo, khi = _scales(wavelet)
    return s * klo, d * khi


def _inverse_1d(s, d, A, n, B, wavelet):
    wavelet, steps = _steps(wavelet)
    klo, khi = _scales(wavelet)
    s = s * (1.0 / klo)
    d = d * (1.0 / khi)
    for target, taps in reversed(steps):
        if target == "d":
            d = _apply(d, s, taps, A, n, B, -1.0)
        else:
            s = _apply(s, d, taps, A, n, B, -1.0)
        dr.eval(s, d)
    return _merge(s, d, A, n, B)


def _quad(parts, M, blk):
    """Assemble four [M, blk] arrays into [M, 4, blk] (child-minor order)."""
    p = dr.arange(C.UInt32, M * 4 * blk)
    m = p // (4 * blk)
    r = p - m * (4 * blk)
    c = r // blk
    src = m * blk + (r - c * blk)
    out = dr.gather(C.Float, parts[3], src)
    for i in (2, 1, 0):
        out = dr.select(c == i, dr.gather(C.Float, parts[i], src), out)
    return out


def _unquad(x, M, blk):
    """Split [M, 4, blk] into four [M, blk] arrays."""
    p = dr.arange(C.UInt32, M * blk)
    m = p // blk
    r = p - m * blk
    return [dr.gather(C.Float, x, m * (4 * blk) + i * blk + r) for i in range(4)]


def _level_forward(x, M, h, w, c, wavelet):
    """[M, h, w, c] -> [M, 4, h/2, w/2, c] (children a, h, v, d)."""
    lo, hi = _forward_1d(x, M, h, w * c, wavelet)          # along y
    a, v = _forward_1d(lo, M * (h // 2), w, c, wavelet)     # along x
    hh, dd = _forward_1d(hi, M * (h // 2), w, c, wavelet)
    out = _quad((a, hh, v, dd), M, (h // 2) * (w // 2) * c)
    dr.eval(out)
    return out


def _synthesis_1d(src_s, src_d, A, n, B, wavelet):
    """Inverse lifting along the middle axis in **one kernel**: ``s`` and ``d``
    ``[A, n, B]`` -> ``[A, 2 n, B]``.

    ``src_s`` and ``src_d`` are ``(array, at)``: sample ``[a, k, b]`` of the sequence is
    ``array[at(a * n * B + k * B + b)]`` (so a caller can read the children of a packet
    level in place).  Every step of the scheme is expanded into the stencil of the
    samples it reads (memoised by step and offset), so the intermediate sequences are
    never stored: the same arithmetic as :func:`_inverse_1d`, one pass over memory
    instead of one per lifting step."""
    wavelet, steps = _steps(wavelet)
    klo, khi = _scales(wavelet)
    inv = tuple(reversed(steps))
    p = dr.arange(C.UInt32, A * n * B)
    a = p // (n * B)
    r = p - a * (n * B)
    k = r // B
    b = r - k * B
    base = a * (n * B) + b
    memo = {}

    def value(seq, j, off):
        key = (seq, j, off % n)
        if key in memo:
            return memo[key]
        if j == 0:
            arr, at = src_s if seq == "s" else src_d
            kk = k if off % n == 0 else (k + (off % n)) % n
            v = dr.gather(C.Float, arr, at(base + kk * B)) * (1.0 / (klo if seq == "s" else khi))
        else:
            target, taps = inv[j - 1]
            v = value(seq, j - 1, off)
            if target == seq:
                other = "d" if seq == "s" else "s"
                for sh, w in taps:
                    v = v + (-w) * value(other, j - 1, off + sh)
        memo[key] = v
        return v

    out = dr.zeros(C.Float, A * 2 * n * B)
    o = a * (2 * n * B) + (2 * k) * B + b
    dr.scatter(out, value("s", len(inv), 0), o)
    dr.scatter(out, value("d", len(inv), 0), o + B)
    dr.eval(out)
    return out


def _level_inverse(x, M, h2, w2, c, wavelet):
    """[M, 4, h2, w2, c] -> [M, 2 h2, 2 w2, c] (three fused passes, :func:`_synthesis_1d`)."""
    blk = h2 * w2 * c

    def child(i):
        # sample f of child i ([M, blk] flat) in x ([M, 4, blk])
        def at(f):
            m = f // blk
            return f + m * (3 * blk) + i * blk
        return x, at

    same = lambda f: f     # noqa: E731
    lo = _synthesis_1d(child(0), child(2), M * h2, w2, c, wavelet)
    hi = _synthesis_1d(child(1), child(3), M * h2, w2, c, wavelet)
    return _synthesis_1d((lo, same), (hi, same), M, h2, 2 * w2 * c, wavelet)


def wp_decompose(images, wavelet: str = "cdf97", depth: int = 2):
    """Full wavelet packet decomposition of a batch of images.

    Parameters
    ----------
    images : TensorXf
        ``[N, H, W, C]`` (any ``N`` and ``C``); ``H`` and ``W`` divisible by
        ``2**depth``.
    wavelet : {"haar", "cdf53", "cdf97"}
    depth : int
        Number of levels (0 returns the images as a single subband).

    Returns
    -------
    TensorXf ``[N, 4**depth, H >> depth, W >> depth, C]``; subband ``s`` is
    named by ``subband_paths(depth)[s]``.

    Example
    -------
    >>> from pwt_mitsuba import compute as C
    >>> wp_decompose(C.full((1, 4, 4, 1), 1.0), "haar", 1).shape
    (1, 4, 2, 2, 1)
    """
    _steps(wavelet)
    if len(images.shape) != 4:
        raise BTFError(None, f"wp_decompose expects [N, H, W, C] images, got shape "
                             f"{tuple(images.shape)}")
    n, h, w, c = images.shape
    check_shape(h, w, depth)
    x = images.array
    m = n
    for _ in range(depth):
        x = _level_forward(x, m, h, w, c, wavelet)
        m, h, w = 4 * m, h // 2, w // 2
    return C.TensorXf(x, shape=(n, m // n, h, w, c))


def packet_depth(n_subbands: int) -> int:
    """The depth ``D`` of a packet tree of ``4**D`` subbands (refused otherwise).

    >>> packet_depth(1), packet_depth(64)
    (0, 3)
    """
    depth = 0
    while 4 ** depth < n_subbands:
        depth += 1
    if 4 ** depth != n_subbands:
        raise BTFError(None, f"{n_subbands} subbands is not a power of 4")
    return depth


def wp_reconstruct(coeffs, wavelet: str = "cdf97", levels: int | None = None):
    """Inverse of :func:`wp_decompose` (depth read from the subband count).

    ``levels`` (default: all) undoes only that many finest levels and returns
    the partial packet tree ``[N, 4**(D - levels), ...]``; with all levels it
    returns images ``[N, H, W, C]``.

    Example
    -------
    >>> from pwt_mitsuba import compute as C
    >>> c = wp_decompose(C.full((1, 4, 4, 1), 1.0), "cdf53", 2)
    >>> round(float(wp_reconstruct(c, "cdf53").array[5]), 5)
    1.0
    """
    _steps(wavelet)
    if len(coeffs.shape) != 5:
        raise BTFError(None, f"wp_reconstruct expects [N, S, h, w, C] coefficients, got shape "
                             f"{tuple(coeffs.shape)}")
    n, s, h, w, c = coeffs.shape
    depth = packet_depth(s)
    levels = depth if levels is None else int(levels)
    if not 0 <= levels <= depth:
        raise BTFError(None, f"cannot undo {levels} of {depth} levels")
    x = coeffs.array
    m = n * s
    for _ in range(levels):
        m //= 4
        x = _level_inverse(x, m, h, w, c, wavelet)
        h, w = 2 * h, 2 * w
    if levels == depth:
        return C.TensorXf(x, shape=(n, h, w, c))
    return C.TensorXf(x, shape=(n, m // n, h, w, c))


def subband_paths(depth: int) -> list:
    """Names of the ``4**depth`` subbands in storage order (``'aa', 'ah', ...``)."""
    if depth == 0:
        return [""]
    out = []
    for s in range(4 ** depth):
        digits = []
        for _ in range(depth):
            digits.append(_CHILD[s % 4])
            s //= 4
        out.append("".join(reversed(digits)))
    return out


def subband_index(path: str) -> int:
    """Storage index of a subband path (inverse of :func:`subband_paths`)."""
    s = 0
    for ch in path:
        if ch not in _CHILD:
            raise BTFError(None, f"subband path {path!r} may only use the letters 'ahvd'")
        s = 4 * s + _CHILD.index(ch)
    return s


def subband(coeffs, path: str):
    """Coefficients ``[N, h, w, C]`` of one subband, addressed by path."""
    n, s, h, w, c = coeffs.shape
    if 4 ** len(path) != s:
        raise BTFError(None, f"subband path {path!r} has {len(path)} levels; the tree has "
                             f"{s} subbands")
    i = subband_index(path)
    p = dr.arange(C.UInt32, n * h * w * c)
    blk = h * w * c
    k = p // blk
    idx = k * (s * blk) + i * blk + (p - k * blk)
    return C.TensorXf(dr.gather(C.Float, coeffs.array, idx), shape=(n, h, w, c))


@lru_cache(maxsize=None)
def synthesis_weights(wavelet: str, depth: int) -> tuple:
    """Squared L2 norm of each subband's synthesis function (1.0 for Haar).

    An error ``e`` on one coefficient of subband ``s`` becomes an image error of
    energy about ``weights[s] * e**2``; the encoder uses this to turn
    coefficient-domain distortion into pixel-domain distortion.
    """
    wavelet, _ = _steps(wavelet)
    s = 4 ** depth
    side = max(8, 1 << depth) * 4 if depth else 1
    h = side >> depth
    # one impulse per subband, in the middle of it, for a batch of s trees
    n_per = s * h * h
    p = dr.arange(C.UInt32, s * n_per)
    tree = p // n_per
    r = p - tree * n_per
    band = r // (h * h)
    pos = r - band * (h * h)
    mid = (h // 2) * h + h // 2
    x = dr.select((band == tree) & (pos == mid), 1.0, 0.0)
    img = wp_reconstruct(C.TensorXf(C.Float(x), shape=(s, s, h, h, 1)), wavelet)
    e = dr.block_sum(img.array * img.array, side * side)
    return tuple(float(v) for v in e)
