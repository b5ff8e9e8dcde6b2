"""The plugins' texel store: half widening, bilinear periodic lookups, mip levels, row tables."""

from __future__ import annotations

import math
import random

import drjit as dr
import mitsuba as mi
import pytest

from pwt_mitsuba import compute as C


def _plane_values(p, h, w, seed):
    rng = random.Random(seed)
    # a mix of magnitudes and signs, including exact zeros and tiny values (flushed)
    vals = []
    for _ in range(p * h * w):
        r = rng.random()
        if r < 0.05:
            vals.append(0.0)
        elif r < 0.08:
            vals.append(1e-6)
        else:
            vals.append(rng.choice((-1, 1)) * 10 ** rng.uniform(-3, 2))
    return vals


def _first(x):
    """The first lane of a JIT value, or a scalar variant's float."""
    return float(x) if isinstance(x, (int, float)) else float(dr.ravel(x)[0])


def _half(x, scale=1.0):
    """x as the store keeps it: half-rounded after dividing by the store's scale."""
    import numpy as np
    y = x / scale
    return float(np.float32(np.float16(y))) * scale if abs(y) >= 2.0 ** -14 else 0.0


def _bilinear(img, h, w, u, v):
    """Reference: periodic bilinear lookup of a row-major h x w list, texel centres at +0.5."""
    x, y = u * w - 0.5, v * h - 0.5
    x0, y0 = math.floor(x), math.floor(y)
    fx, fy = x - x0, y - y0

    def at(i, j):
        return img[(j % h) * w + (i % w)]
    return ((at(x0, y0) * (1 - fx) + at(x0 + 1, y0) * fx) * (1 - fy)
            + (at(x0, y0 + 1) * (1 - fx) + at(x0 + 1, y0 + 1) * fx) * fy)


def test_widen_half_is_exact(variant):
    if variant == "scalar_rgb":
        pytest.skip("the bit widening is the JIT path")
    import numpy as np
    from pwt_mitsuba.plugins.halffloat import HALF_SCALE, widen_half
    rng = np.random.default_rng(0)
    vals = np.concatenate([rng.standard_normal(2000) * 10.0 ** rng.uniform(-4, 4, 2000),
                           [0.0, -0.0, 2.0 ** -14, -(2.0 ** -14), 65504.0, -65504.0]])
    halves = vals.astype(np.float16)
    halves[np.abs(halves.astype(np.float32)) < 2.0 ** -14] = 0
    words = mi.UInt32(halves.view(np.uint32))
    lo = np.asarray(widen_half(words, False)) * HALF_SCALE
    hi = np.asarray(widen_half(words, True)) * HALF_SCALE
    got = np.stack([lo, hi], axis=1).ravel()
    assert np.array_equal(got, halves.astype(np.float32))


# 17, 23 and 38 planes: records of 9, 12 and 19 words, read as packets of 8 plus 1, 4 and 4
@pytest.mark.parametrize("planes", [1, 3, 5, 17, 23, 38])
def test_fetch_is_periodic_bilinear_at_every_level(variant, planes):
    from pwt_mitsuba.plugins.mipmaps import mip_chain
    from pwt_mitsuba.plugins.packets import WordParts
    from pwt_mitsuba.plugins.texelstore import TexelStore
    h, w, views, levels = 4, 8, 3, 3
    chains = []
    for v in range(views):
        t = C.TensorXf(C.Float(_plane_values(planes, h, w, seed=v)), shape=(planes, h, w))
        chains.append(mip_chain(t, levels, "haar"))
    store = TexelStore.from_chains(chains, h, w, levels)
    big = max(abs(x) for chain in chains for c in chain for x in c.array)
    assert 2.0 ** 13 <= big / store.scale <= 2.0 ** 14
    refs = [[[_half(x, store.scale) for x in c.array] for c in chain] for chain in chains]
    assert store.channels == planes + planes % 2
    words = store.channels // 2
    if variant != "scalar_rgb":                     # packet parts: padded to powers of two
        plan = WordParts.plan(words)
        assert [p.packet for p in plan] == [8] * (words >= 8) + [
            {0: 0, 1: 1, 2: 2, 3: 4, 4: 4}[words % 8]] * (words % 8 > 0)
        words = sum(p.width for p in plan)
        assert words - store.channels // 2 <= 3
    assert store.nbytes() == words * 4 * views * (32 + 8 + 2)
    rng = random.Random(1)
    samples = []
    for _ in range(40 if variant == "scalar_rgb" else 200):
        v, lvl = rng.randrange(views), rng.randrange(levels)
        u_, v_ = rng.random(), rng.random()
        if rng.random() < 0.2:                      # at and across the tile's edges
            u_ = rng.choice((0.0, 1.0 - 1e-6, 0.5 / (w >> lvl)))
        samples.append((v, lvl, u_, v_))
    if variant == "scalar_rgb":
        got = [store.fetch(v, float(lvl), u_, v_) for v, lvl, u_, v_ in samples]
    else:                                           # all samples as the lanes of one lookup
        cols = list(zip(*samples))
        lanes = store.fetch(mi.UInt32(cols[0]), mi.Float(cols[1]), mi.Float(cols[2]),
                            mi.Float(cols[3]))
        lanes = [dr.ravel(x).numpy() for x in lanes]
        got = [[float(lanes[k][i]) for k in range(planes)] for i in range(len(samples))]
    for (v, lvl, u_, v_), g in zip(samples, got):
        hl, wl = h >> lvl, w >> lvl
        for k in range(planes):
            img = refs[v][lvl][k * hl * wl:(k + 1) * hl * wl]
            want = _bilinear(img, hl, wl, u_, v_)
            # float32 blending of corners up to ~100: allow for cancellation
            mag = _bilinear([abs(x) for x in img], hl, wl, u_, v_)
            assert abs(_first(g[k]) - want) <= 1e-5 * max(1.0, abs(want)) + 1e-6 * mag, \
                (v, lvl, k)


def test_accumulate_forms_weighted_dot_products(variant):
    from pwt_mitsuba.plugins.texelstore import TexelStore
    h, w, planes = 2, 2, 4
    vals = [float(k + 1) for k in range(planes) for _ in range(h * w)]   # plane k == k + 1
    t = C.TensorXf(C.Float(vals), shape=(planes, h, w))
    store = TexelStore.from_chains([[t]], h, w, 1)
    acc = [mi.Float(0.0), mi.Float(0.0)]
    coef = [(0, 2.0), None, (1, 0.5), (0, -1.0)]      # acc0 = 2*1 - 4, acc1 = 0.5 * 3
    store.accumulate(acc, 0, 0.0, 0.3, 0.7, 3.0, coef)
    assert abs(_first(acc[0]) - 3.0 * (2.0 - 4.0)) < 1e-5
    assert abs(_first(acc[1]) - 3.0 * 1.5) < 1e-5


def test_texel_images_and_bad_shapes(variant):
    from pwt_mitsuba.plugins.texelstore import TexelStore
    h, w = 2, 3
    imgs = [C.TensorXf(C.Float([float(i + 10 * t) for i in range(2 * h * w * 3)]),
                       shape=(2, h, w, 3)) for t in range(2)]
    store = TexelStore.from_texel_images(imgs, 4, 3, h, w)
    # tile 3 = second block's second image; texel (x=1, y=1), channel 2
    got = store.fetch(3, 0.0, 1.5 / w, 1.5 / h)
    want = 10.0 + ((1 * h + 1) * w + 1) * 3 + 2
    assert abs(_first(got[2]) - want) <= 0.05
    with pytest.raises(ValueError, match="tiles given"):
        TexelStore.from_texel_images(imgs[:1], 4, 3, h, w)
    with pytest.raises(ValueError, match="does not fit"):
        TexelStore.from_texel_images([C.TensorXf(C.Float([0.0] * 8), shape=(1, 2, 2, 2))],
                                     1, 3, h, w)



def test_chains_from_a_generator(variant):
    """The pwt plugin streams one view's pyramid at a time: a generator gives the same
    store as a list, and a wrong tile count or shape is refused."""
    from pwt_mitsuba.plugins.mipmaps import mip_chain
    from pwt_mitsuba.plugins.texelstore import TexelStore
    h, w, levels, planes = 4, 4, 3, 3
    chains = [mip_chain(C.TensorXf(C.Float(_plane_values(planes, h, w, seed=v)),
                                   shape=(planes, h, w)), levels, "haar") for v in range(3)]
    a = TexelStore.from_chains(chains, h, w, levels)
    b = TexelStore.from_chains(iter(chains), h, w, levels, n_tiles=3, planes=planes)
    assert a.scale == b.scale and a.nbytes() == b.nbytes()
    for v in range(3):
        for lvl in range(levels):
            fa, fb = a.fetch(v, float(lvl), 0.3, 0.7), b.fetch(v, float(lvl), 0.3, 0.7)
            assert [_first(x) for x in fa] == [_first(x) for x in fb]
    with pytest.raises(ValueError, match="2 tiles given, 3 expected"):
        TexelStore.from_chains(iter(chains[:2]), h, w, levels, n_tiles=3, planes=planes)
    with pytest.raises(ValueError, match="more than 2 tiles"):
        TexelStore.from_chains(iter(chains), h, w, levels, n_tiles=2, planes=planes)
    with pytest.raises(ValueError, match="level 0: planes of shape"):
        TexelStore.from_chains(iter(chains), h, w, levels, n_tiles=3, planes=2)

@pytest.mark.parametrize("unit", [1e-7, 1.0, 3e6])
def test_any_units_keep_half_precision(variant, unit):
    """Raw sensor counts (beyond half's 65504) and tiny radiances store alike."""
    from pwt_mitsuba.plugins.texelstore import HalfRows, TexelStore
    vals = [unit * (0.001 + k) for k in range(8)]
    t = C.TensorXf(C.Float(vals), shape=(2, 2, 2))
    store = TexelStore.from_chains([[t]], 2, 2, 1)
    got = store.fetch(0, 0.0, 0.25, 0.25)            # texel (0, 0) exactly
    for k in range(2):
        want = vals[k * 4]
        assert abs(_first(got[k]) - want) <= 1e-3 * abs(want) + 1e-9 * unit, (k, want)
    rows = HalfRows(C.Float(vals), rows=2, n=4)
    out = rows.blend([(1, 1.0)])
    for k in range(4):
        assert abs(_first(out[k]) - vals[4 + k]) <= 1e-3 * vals[4 + k]
    for bad in (float("inf"), float("nan")):
        with pytest.raises(ValueError, match="not all finite"):
            TexelStore.from_chains([[C.TensorXf(C.Float([1.0, bad, 0.0, 0.0]),
                                                shape=(1, 2, 2))]], 2, 2, 1)


def test_half_rows_blend(variant):
    from pwt_mitsuba.plugins.texelstore import HalfRows
    vals = [0.25 * (r + 1) * (k - 1) for r in range(4) for k in range(5)]   # odd row length
    t = HalfRows(C.Float(vals), rows=4, n=5)
    # 3 words a row; JIT variants read it as one packet of 4
    assert t.nbytes() == 4 * (3 if variant == "scalar_rgb" else 4) * 4
    out = t.blend([(1, 0.5), (3, 0.25)])
    for k in range(5):
        want = 0.5 * 0.5 * (k - 1) + 0.25 * 1.0 * (k - 1)
        assert abs(_first(out[k]) - want) < 1e-6
    with pytest.raises(ValueError, match="values"):
        HalfRows(C.Float([1.0, 2.0, 3.0]), rows=2, n=2)


@pytest.mark.parametrize("tiny", [False, True])
def test_blocks_of_different_magnitude_store_like_one_conversion(variant, tiny):
    """The store converts block by block (one block as float32 at a time) and rescales
    blocks to the common power-of-two scale at the end: exactly what converting the
    whole array at once gives, flushing included."""
    from pwt_mitsuba.plugins.halffloat import to_words
    from pwt_mitsuba.plugins.texelstore import TexelStore
    h, w, planes = 2, 4, 3
    vals = [_plane_values(1, 2 * h * w * planes, 1, seed=s) for s in range(3)]
    vals[1] = [x * 1e4 for x in vals[1]]            # the largest block in the middle
    vals[2] = [x * 1e-5 for x in vals[2]]           # some fall below the flush limit
    if tiny:                                        # tiny units, and an all-zero block
        vals = [[x * 1e-9 for x in vals[0]], [0.0] * len(vals[1]), [x * 1e-9 for x in vals[2]]]
    images = [C.TensorXf(C.Float(v), shape=(2, h, w, planes)) for v in vals]
    store = TexelStore.from_texel_images(iter(images), 6, planes, h, w)
    flat = []
    for v in vals:                                  # the same layout, 3 planes padded to 4
        for t in range(0, len(v), planes):
            flat.extend(v[t:t + planes] + [0.0])
    once, scale = to_words(C.Float(flat))
    assert store.scale == scale
    if tiny:                                        # the zero block must not set the scale
        assert scale < 1e-8
    for i in range(0, len(flat), 7):
        lane = store.fetch(i // (4 * h * w), 0.0, ((i // 4) % w + 0.5) / w,
                           ((i // (4 * w)) % h + 0.5) / h)
        if i % 4 < planes:
            want = (once[i] if variant == "scalar_rgb" else None)
            got = _first(lane[i % 4])
            if want is None:                        # JIT: read the one-shot words back
                import numpy as np
                word = np.asarray(once)[i // 2].astype(np.uint32)
                half = np.array([word], dtype=np.uint32).view(np.float16)[i % 2]
                want = float(half) * scale
            else:
                want = want * scale
            assert got == pytest.approx(want, rel=1e-6, abs=0.0), i


def test_half_bits_match_numpy(variant):
    """The backend's float -> half conversion (the pwt store's build) is NumPy's, bit for
    bit, on what the stores keep (0 and magnitudes in [2^-14, 65504], ties included)."""
    import numpy as np
    from pwt_mitsuba.plugins.halffloat import half_bits
    rng = np.random.default_rng(3)
    x = (rng.standard_normal(20000) * 10.0 ** rng.uniform(-5, 4.5, 20000)).astype(np.float32)
    ties = (np.arange(1, 2000, dtype=np.float32) * 2.0 ** -11 + 1.0 + 2.0 ** -12)
    x = np.concatenate([x, ties, -ties, [0.0, 2.0 ** -14, 65504.0, -65504.0]]).astype(np.float32)
    x[(np.abs(x) < 2.0 ** -14) | (np.abs(x) > 65504.0)] = 0.0
    got = C.to_numpy(half_bits(C.Float(x)), "uint32").astype(np.uint16)
    assert np.array_equal(got, x.astype(np.float16).view(np.uint16))


@pytest.mark.parametrize("wavelet", ["haar", "cdf53", "cdf97"])
def test_mip_levels_keep_the_mean(wavelet):
    """Every mip level has the mean of level 0 (the low-pass is divided by its DC gain,
    not by 2: CDF 9/7's coarsest of 5 levels was 15 % too dark, CDF 5/3's 73 %)."""
    import drjit as dr
    from pwt_mitsuba import compute as C
    from pwt_mitsuba.plugins.mipmaps import mip_chain
    n = 2 * 32 * 32
    x = C.TensorXf(1.0 + 0.5 * dr.sin(C.Float(dr.arange(C.UInt32, n)) * 0.37),
                   shape=(2, 32, 32))
    chain = mip_chain(x, 6, wavelet)
    m0 = [float(v) for v in dr.block_sum(x.array, 32 * 32)]
    for lev, t in enumerate(chain):
        side = 32 >> lev
        m = [float(v) / (side * side) * 1024 for v in dr.block_sum(t.array, side * side)]
        assert m == pytest.approx(m0, rel=1e-5), (wavelet, lev)
