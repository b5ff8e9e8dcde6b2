"""The range-coded coefficient stream (pwt_mitsuba/kinds/rangecode.py, codec
range-laplace-v1): exact round trips, its rate against the bands' entropy, files
written with ``coder="range"`` against LZMA ones, and crafted hostile blocks."""

import lzma
import struct

import numpy as np
import pytest

from pwt_mitsuba.errors import BTFError
from pwt_mitsuba.kinds import LZMA_FILTERS, RANGE_CODEC, rangecode
from pwt_mitsuba.pwtfile import open_pwt, write_pwt
from encoder.evaluate import evaluate
from encoder.pwt import Target, encode_pwt
from pwt_mitsuba import compute as C
from pwt_mitsuba.btf import FunctionBTF
from conftest import glossy_btf


def _entropy_bytes(q):
    total = 0.0
    for row in q:
        _, c = np.unique(row, return_counts=True)
        total -= (c * np.log2(c / c.sum())).sum()
    return total / 8


def test_bands_round_trip_exactly_near_their_entropy():
    rng = np.random.default_rng(7)
    hw = 256
    scales = np.exp(rng.uniform(-2.5, 4.0, 60))
    q = np.round(rng.laplace(0.0, scales[:, None], (60, hw))).astype(np.int64)
    q[3] = 0                                   # an all-zero band: nothing coded
    q[4] = -17                                 # a constant band: its median only
    q[5, :] += 300                             # an offset band (median 300)
    q[6, 10] = 40000                           # escapes, both signs, beyond 16 bits
    q[6, 11] = -70000
    side, words = rangecode.encode_bands(q, 16, 16)
    assert len(side) == rangecode.SIDE_BYTES_PER_BAND * 60 and len(words) % 4 == 0
    out = rangecode.decode_bands(side, words, 60, 16, 16, 1 << 20)
    assert out.dtype == np.int32 and (out.reshape(60, hw) == q).all()
    zs = np.frombuffer(side[120:180], np.uint8)            # z1, after the modes and q2
    assert zs[3] == 0 and zs[4] == 0 and zs[5] > 0
    # Laplace bands: within 6 % of the bands' empirical entropy (which no model without
    # side information reaches on 256 samples; LZMA on byte planes is ~25 % above it)
    lap = [j for j in range(60) if j not in (3, 4, 6) and scales[j] < 12]
    _, w_lap = rangecode.encode_bands(q[lap], 16, 16)
    assert len(w_lap) < 1.06 * _entropy_bytes(q[lap]) + 8, (len(w_lap), _entropy_bytes(q[lap]))
    # the same input always gives the same bytes
    assert rangecode.encode_bands(q, 16, 16) == (side, words)


@pytest.mark.parametrize("shape", [(16, 16), (50, 50), (8, 24)])
def test_periodic_and_striped_bands_are_predicted(shape):
    """Stripes (each row like the last) and tiles (a period of 4 texels, not dividing 50)
    cost a fraction of an unpredicted band, and decode exactly."""
    h, w = shape
    rng = np.random.default_rng(3)
    row = np.round(rng.laplace(0, 20.0, w))
    stripes = np.tile(row, (h, 1)) + np.round(rng.laplace(0, 0.3, (h, w)))
    tile = np.round(rng.laplace(0, 20.0, (4, 4)))
    tiled = np.tile(tile, (-(-h // 4), -(-w // 4)))[:h, :w]
    noise = np.round(rng.laplace(0, 20.0, (h, w)))
    q = np.stack([stripes, tiled.T if h == w else tiled, noise]).reshape(3, h * w)
    side, words = rangecode.encode_bands(q, h, w)
    out = rangecode.decode_bands(side, words, 3, h, w, 1 << 20).reshape(3, h * w)
    assert (out == q).all()
    modes = np.frombuffer(side[:3], np.uint8).tolist()
    assert modes[0] == 1 and modes[2] == 0 and rangecode.predictor(modes[1])[1] == 4
    sizes = [len(rangecode.encode_bands(q[j:j + 1], h, w)[1]) for j in range(3)]
    assert sizes[0] < 0.4 * sizes[2] and sizes[1] < 0.4 * sizes[2], sizes


def measured_btf(size=32, n_views=4, noise=0.04):
    """:func:`conftest.glossy_btf` with a measurement's noise (multiplicative, Gaussian,
    fixed seeds): what a capture or the synthetic generator's Monte-Carlo gives."""
    g = glossy_btf(size=size, n_views=n_views)

    def view(i):
        v = g.view(i)
        r = np.random.default_rng(100 + i).standard_normal(dr_width(v)).astype(np.float32)
        return C.TensorXf(v.array * C.Float(1.0 + noise * r), shape=v.shape)

    return FunctionBTF(view, g.view_dirs, g.light_dirs, size, size, name="measured")


def dr_width(t) -> int:
    n = 1
    for x in t.shape:
        n *= x
    return n


@pytest.fixture(scope="module")
def coded(tmp_path_factory):
    d = tmp_path_factory.mktemp("range")
    b = measured_btf()
    out = {}
    for coder in ("lzma", "range"):
        p = d / f"{coder}.pwt"
        rep = encode_pwt(b, p, target=Target("psnr", 34.0), depth=1, max_degree=4,
                         coder=coder, progress=False)
        out[coder] = (p, rep)
    return b, out


def test_range_file_decodes_to_the_encoders_error_in_fewer_bytes(coded):
    b, out = coded
    (pl, rl), (pr, rr) = out["lzma"], out["range"]
    assert open_pwt(pl).header["codec"] == "lzma2-raw"
    f = open_pwt(pr)
    assert f.header["codec"] == RANGE_CODEC and rr["coder"] == "range"
    ev = evaluate(b, f)
    assert abs(ev["rmse"] - rr["rmse"]) <= 1e-6 * rr["rmse"] + 1e-9
    assert rr["psnr"] >= 34.0 and rl["psnr"] >= 34.0
    # the same target in fewer bytes (measured: 0.74 x on this analytic BTF; 0.87 x with
    # the principal functions at a fixed 12 bits, before function_scales)
    assert rr["bytes"] < 0.80 * rl["bytes"], (rr["bytes"], rl["bytes"])


def _blocks(path):
    f = open_pwt(path)
    return f.header, [f._c.block(i) for i in range(f.n_views)]


def _tables(header, block):
    """``(tables, functions part, band words)`` of a ``range-laplace-v2`` block."""
    (t,) = struct.unpack_from("<I", block)
    rest = block[4 + t:]
    (f,) = struct.unpack_from("<I", rest)
    return (lzma.decompress(block[4:4 + t], format=lzma.FORMAT_RAW, filters=LZMA_FILTERS),
            rest[:4 + f], rest[4 + f:])


def _pack(tables, *parts):
    t = lzma.compress(tables, format=lzma.FORMAT_RAW, filters=LZMA_FILTERS)
    return struct.pack("<I", len(t)) + t + b"".join(parts)


def test_crafted_range_blocks_are_one_clear_error(tmp_path, coded):
    _, out = coded
    header, blocks = _blocks(out["range"][0])
    assert header["codec"] == "range-laplace-v2"
    f = open_pwt(out["range"][0])
    n_bands = len(f.kind.stored_bands(0))
    tables, fpart, words = _tables(header, blocks[0])
    n3 = 3 * 4 ** f.kind.depth
    k = tables[2 * n3]
    assert k > 0                                   # the view stores functions
    fz_at = 2 * n3 + 1 + 2 * k                     # the functions' first scale index
    side0 = len(tables) - rangecode.SIDE_BYTES_PER_BAND * n_bands   # where z starts
    mode_at, q2_at, z_at, zm_at = side0, side0 + n_bands, side0 + 2 * n_bands, side0 + 4 * n_bands
    big = bytearray(tables)
    big[zm_at:zm_at + 4] = struct.pack("<I", 0xFFFFFFFE)             # median 2^31 - 1
    bad_z = bytearray(tables)
    bad_z[z_at] = 200
    bad_mode = bytearray(tables)
    bad_mode[mode_at] = 16                                        # period 16: the whole band
    bad_q2 = bytearray(tables)
    bad_q2[q2_at] = 250                                           # not below the band's size
    bad_fz = bytearray(tables)
    bad_fz[fz_at] = 200
    bad_k = bytearray(tables)
    bad_k[2 * n3] = 255
    bomb = lzma.compress(bytes(64 << 20), format=lzma.FORMAT_RAW, filters=LZMA_FILTERS)
    cases = {
        "overrun": (struct.pack("<I", 1 << 30) + blocks[0][4:], "overrun the block"),
        "short": (b"\x01", "too short for its table length"),
        "bomb": (struct.pack("<I", len(bomb)) + bomb + fpart + words, "expands to more than"),
        "scale": (_pack(bytes(bad_z), fpart, words), "scale index 200"),
        "mode": (_pack(bytes(bad_mode), fpart, words), "predictor mode 16"),
        "second": (_pack(bytes(bad_q2), fpart, words), "second period 250"),
        "median": (_pack(bytes(big), fpart, words), "magnitude"),
        "words": (_pack(tables, fpart, words[:-1]), "not whole words"),
        "side": (_pack(tables[:side0 + 3], fpart), "too short for the tables"),
        "fn-length": (_pack(tables, b"\x01"), "too short for its functions' length"),
        "fn-overrun": (_pack(tables, struct.pack("<I", 1 << 30), fpart[4:], words),
                       "functions .* overrun"),
        "fn-words": (_pack(tables, struct.pack("<I", len(fpart) - 5), fpart[4:-1], words),
                     "functions: .*not whole words"),
        "fn-scale": (_pack(bytes(bad_fz), fpart, words), "functions: scale index 200"),
        "fn-count": (_pack(bytes(bad_k), fpart, words), "header allows"),
        "fn-tables": (_pack(tables[:2 * n3 + 2], fpart), "tables of its"),
    }
    for name, (blk, match) in cases.items():
        p = tmp_path / f"{name}.pwt"
        write_pwt(p, header, [blk] + blocks[1:])
        with pytest.raises(BTFError, match=match) as e:
            open_pwt(p).view(0)
        msg = str(e.value)
        assert str(p) in msg and "\n" not in msg, (name, msg)
    # garbage words decode to some integers or fail cleanly, never crash or hang
    rng = np.random.default_rng(1)
    for k in range(4):
        junk = rng.integers(0, 1 << 32, len(words) // 4, dtype=np.uint64).astype("<u4")
        p = tmp_path / f"junk{k}.pwt"
        write_pwt(p, header, [_pack(tables, fpart, junk.tobytes())] + blocks[1:])
        try:
            v = open_pwt(p).view(0)
            assert v.shape[0] == f.n_lights
        except BTFError as e:
            assert str(p) in str(e)
    # the same for junk in the functions' words
    for k in range(4):
        junk = rng.integers(0, 1 << 32, len(fpart) // 4 - 1, dtype=np.uint64).astype("<u4")
        p = tmp_path / f"fjunk{k}.pwt"
        write_pwt(p, header, [_pack(tables, fpart[:4], junk.tobytes(), words)] + blocks[1:])
        try:
            v = open_pwt(p).view(0)
            assert v.shape[0] == f.n_lights
        except BTFError as e:
            assert str(p) in str(e)


def test_range_v1_files_still_load(tmp_path, coded):
    """A ``range-laplace-v1`` file (functions as ``int16`` in the LZMA2 tables, 7-byte band
    tables, no second periods) decodes to the same values as the v2 file whose integers
    it codes."""
    _, out = coded
    header, blocks = _blocks(out["range"][0])
    f = open_pwt(out["range"][0])
    k = f.kind
    h, w = k.height >> k.depth, k.width >> k.depth
    n3 = 3 * 4 ** k.depth
    v1 = []
    for i in range(f.n_views):
        payload = k.payload(i)
        nf = payload[2 * n3]
        head = payload[:2 * n3 + 1 + 2 * nf * k.n_lights]
        ids, q = k.quantised(i, payload)
        side, words = rangecode.encode_bands(
            np.asarray(C.to_numpy(q, "int32"), np.int64).reshape(len(ids), h * w), h, w,
            version=1)
        assert len(side) == 7 * len(ids)
        v1.append(_pack(head + side, words))
    p = tmp_path / "v1.pwt"
    write_pwt(p, dict(header, codec="range-laplace-v1"), v1)
    g = open_pwt(p)
    assert g.header["codec"] == "range-laplace-v1"
    for i in range(f.n_views):
        a, b = C.to_numpy(f.view(i).array), C.to_numpy(g.view(i).array)
        assert (a == b).all()
    assert sum(map(len, v1)) > sum(map(len, blocks))     # v2 codes the functions smaller


def test_tiled_bands_are_predicted_in_both_axes():
    """Version 2's second period: a band that repeats a P x Q tile in both directions
    codes about one tile (rows with period P, then the first P rows' columns with period
    Q), far below version 1's P full rows; the round trip is exact in both versions, and
    a version-1 side table still decodes as one."""
    rng = np.random.default_rng(3)
    h, w = 48, 40
    tile = np.round(rng.laplace(0, 30.0, (6, 5)))
    tiled = np.tile(tile, (h // 6, w // 5)) + np.round(rng.laplace(0, 0.2, (h, w)))
    noise = np.round(rng.laplace(0, 30.0, (h, w)))
    q = np.stack([tiled, noise]).reshape(2, h * w).astype(np.int64)
    got = {}
    for version in (1, 2):
        side, words = rangecode.encode_bands(q, h, w, version=version)
        out = rangecode.decode_bands(side, words, 2, h, w, 1 << 20, version).reshape(2, -1)
        assert (out == q).all()
        got[version] = (side, len(rangecode.encode_bands(q[:1], h, w, version=version)[1]))
    side2 = got[2][0]
    assert rangecode.predictor(side2[0])[1] in (6, 5) and side2[2] in (6, 5)   # both periods
    assert side2[1] == 0 and side2[3] == 0                # the noise band: no predictor
    assert got[2][1] < 0.65 * got[1][1], (got[1][1], got[2][1])   # measured 216 vs 388 B


def test_size_targets_hit_with_the_range_coder(tmp_path):
    """The size search calibrates on the range coder's real bytes: the file fits the
    budget and uses at least 97.5 % of it, as with LZMA."""
    b = measured_btf(n_views=3)
    rep = encode_pwt(b, tmp_path / "s.pwt", target=Target("ratio", 0.25), depth=1,
                     max_degree=4, coder="range", progress=False)
    assert 0.975 * rep["budget_bytes"] <= rep["bytes"] <= rep["budget_bytes"]
    assert rep["bytes"] == (tmp_path / "s.pwt").stat().st_size


def test_function_scales_give_each_function_the_same_share():
    """Rate-distortion precision of the principal functions (``--coder range``): the
    scale follows ``sqrt(K L lambda_k / (12 share R))``, so each function's rounding adds
    the same ``share R / K`` of error, strong functions are finer than the fixed 12 bits
    and weak ones coarser, clamped to [31, 32767]."""
    from encoder.pwt.bases.principal import MIN_FUNCTION_SCALE, function_scales
    L, K, share = 12, 3, 0.01
    lam = [4.0e4, 1.0e2, 1.0, 0.5, 0.25] + [0.05] * (L - 5)
    G = C.TensorXf(C.Float([lam[i] if i == j else 0.0 for i in range(L) for j in range(L)]),
                   shape=(1, L, L))
    vecs = [[[1.0 if i == k else 0.0 for k in range(K)] for i in range(L)]]
    (sc,) = function_scales(G, vecs, share)
    rest = sum(lam[K:])
    want = [min(32767.0, max(MIN_FUNCTION_SCALE, (K * L * x / (12 * share * rest)) ** 0.5))
            for x in lam[:K]]
    assert sc == pytest.approx(want, rel=1e-5)
    assert sc[0] > 2047.0 > sc[2] and sc[0] > sc[1] > sc[2]
    # each function's rounding error is the same share of the truncation energy
    for x, s in zip(lam[:K], sc):
        if MIN_FUNCTION_SCALE < s < 32767.0:
            assert x * L / (12 * s * s) == pytest.approx(share * rest / K, rel=1e-4)


def test_range_files_store_each_function_at_its_own_precision(coded):
    """The range file's principal functions are stored at per-function scales (the
    strongest finest; measured here: the first spans 263-270, the last 13-20)."""
    b, out = coded
    f = open_pwt(out["range"][0])
    k = f.kind
    spans = []
    for i in range(f.n_views):
        blob = k.payload(i)
        n3 = 3 * 4 ** k.depth
        (K,) = struct.unpack_from("<B", blob, 2 * n3)
        v = np.frombuffer(blob, dtype="<i2", count=K * k.n_lights, offset=2 * n3 + 1)
        spans.append(np.abs(v.reshape(K, k.n_lights)).max(axis=1))
    assert all(s[0] > 2 * s[-1] for s in spans if len(s) > 1), spans
    assert all(s[0] == s.max() for s in spans if len(s)), spans


def test_streams_are_sized_before_decoding():
    """A range decoder decodes any count from any stream (past its end as if padded), so
    the count is checked first: against the words at the models' fewest bits a value, and
    against a cap of values a byte (a zero residual takes no bits: a few bytes could claim
    any size).  Found by ``bench/fuzz_long.py --reader pwt-range``: a header whose height
    grew from 8 to 65536 decoded, periodic bands and all, to 467 MiB."""
    rng = np.random.default_rng(3)
    q = np.round(rng.laplace(0, 3, (6, 64))).astype(np.int64)
    side, words = rangecode.encode_bands(q, 8, 8)
    assert (rangecode.decode_bands(side, words, 6, 8, 8, 1 << 15) == q.ravel()).all()
    with pytest.raises(rangecode.StreamError, match=r"coded values need at least \d+ bytes"):
        rangecode.decode_bands(side, words, 6, 64, 8, 1 << 15)       # 8 x the values
    # a periodic band: its first row coded, the rest a zero residual (no bits)
    tile = np.tile(rng.integers(-9, 9, (1, 8)), (8, 1)).reshape(1, 64)
    side, words = rangecode.encode_bands(tile, 8, 8)
    assert side[0] == 1 and side[3] == 0                 # row period 1, residual index 0
    assert (rangecode.decode_bands(side, words, 1, 8, 8, 1 << 15) == tile.ravel()).all()
    tall = rangecode.MAX_VALUES_PER_BYTE * (len(side) + len(words)) // 8 + 8
    with pytest.raises(rangecode.StreamError, match="more than 1024 values a byte"):
        rangecode.decode_bands(side, words, 1, tall, 8, 1 << 15)
