"""The ``btf`` BSDF's factor store: UBO2014 DFMF / FMF rendered from their factors.

Every colour model the reader decodes (DFMF 0 RGB, 1 YUV, 11 log-YUV; FMF with and
without dynamic range reduction) is evaluated at many random (view, light, uv) lanes
from the factors and from the raw half-float store of the same file; they must agree
to half-float rounding, with the same zero lanes.  Log-YUV and FMF files are built byte
by byte with the builders of ``test_ubo2014.py``.
"""

from __future__ import annotations

import math
import random
import struct

import mitsuba as mi
import numpy as np
import pytest

from conftest import SMALL_RINGS, make_btf, make_si
from pwt_mitsuba import compute as C
from pwt_mitsuba.directions import Directions
from pwt_mitsuba.formats import write_btf
from pwt_mitsuba.formats.ubo2014 import write_dfmf
from test_ubo2014 import dfmf_channel, dirs_block, meta_block, scalars, size_rot

W, H = 5, 4
_D = Directions.from_rings(SMALL_RINGS)
DIRS = [(math.radians(t), math.radians(p)) for t, p in zip(_D.theta, _D.phi)]
ROWS, COLS = len(DIRS) ** 2, W * H


def _u_log(c, lv):
    if c == 0:
        return [1.0, 0.3 * math.sin(lv), 0.2 * math.cos(3 * lv)]
    return [1.0, 0.5 * math.sin(lv + c)]


def _sxv_log(c, xy):
    if c == 0:      # log(Y + eps) in about [-1.75, -0.95]
        return [-1.2 - 0.1 * (xy % 3), 0.5 * math.cos(xy), 0.4 * math.sin(2 * xy)]
    return [0.04 * math.cos(xy + c), 0.03 * math.sin(xy)]      # chroma / (Y + eps)


def log_yuv_dfmf() -> bytes:
    """A DFMF of colour model 11 (K = 3, 2, 2), positive RGB everywhere."""
    ks = (3, 2, 2)
    body = struct.pack("<Ii3f9f", max(ks), 11, 0, 0, 0, 1, 0, 0, 0, 1, 0, 0, 0, 1)
    chans = [dfmf_channel(c, 2, ks[c], ROWS, COLS, u=_u_log, sxv=_sxv_log) for c in range(3)]
    return (b"!DFMF08FCR" + meta_block(names=(b"Y", b"U", b"V")) + dirs_block(DIRS, DIRS)
            + size_rot(W, H) + body + b"".join(chans))


def fmf(drr: int, ss: int = 2) -> bytes:
    """An FMF (header version 1, K = 2): U row lv * 3 + c, one shared SxV."""
    k = 2
    if drr:     # value = exp(x) - 1e-5 with x in about [-1.7, -0.8]
        u = [[1.0, 0.3 * math.sin(r)] for r in range(3 * ROWS)]
        sxv = [[-1.0 - 0.2 * (xy % 4), 0.5 * math.cos(xy)] for xy in range(COLS)]
    else:       # value = x in about [0.2, 0.7]
        u = [[1.0, 0.3 * math.sin(r)] for r in range(3 * ROWS)]
        sxv = [[0.3 + 0.1 * (xy % 4), 0.2 * math.cos(xy)] for xy in range(COLS)]
    b = struct.pack("<BI", 1, drr) + struct.pack("<IBIII", k, ss, k, 3 * ROWS, COLS)
    b += scalars([3.0, 1.0], ss)
    b += scalars([x for r in u for x in r], ss)
    b += scalars([x for r in sxv for x in r], ss)
    return b"!FMF12FCER" + meta_block() + dirs_block(DIRS, DIRS) + size_rot(W, H) + b


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    d = tmp_path_factory.mktemp("factors")
    out = {}
    b = make_btf(width=W, height=H)
    for name, kw in (("dfmf-rgb", dict(components=6, color_model=0)),
                     ("dfmf-yuv", dict(components=6, color_model=1)),
                     ("dfmf-yuv-k532", dict(components=(5, 3, 2), color_model=1))):
        out[name] = str(d / f"{name}.btf")
        write_dfmf(b, out[name], progress=False, **kw)
    for name, data in (("dfmf-logyuv", log_yuv_dfmf()), ("fmf-drr", fmf(1)),
                       ("fmf", fmf(0))):
        out[name] = str(d / f"{name}.btf")
        with open(out[name], "wb") as f:
            f.write(data)
    out["rbtf"] = str(d / "small.rbtf")
    write_btf(b, out["rbtf"], dtype="float32")
    return out


def _lanes(n, seed):
    """Random lanes: uv over several repeats, views and lights over the sphere (some
    below the horizon: zero), a share of them grazing (beyond the measured range)."""
    rng = np.random.default_rng(seed)
    uv = rng.uniform(-3.0, 3.0, (n, 2))
    out = []
    for _ in range(2):
        v = rng.standard_normal((n, 3))
        v[:, 2] = np.where(rng.random(n) < 0.85, np.abs(v[:, 2]), v[:, 2])
        v[rng.random(n) < 0.2, 2] *= 0.05
        out.append(v / np.linalg.norm(v, axis=1, keepdims=True))
    return uv, out[0], out[1]


def _eval_both(variant, path, n=4096, seed=0):
    """(factors, raw) values as float64 arrays [n, 3] (bilinear: exact values)."""
    fac = mi.load_dict({"type": "btf", "filename": path, "store": "factors",
                        "filter_type": "bilinear"})
    raw = mi.load_dict({"type": "btf", "filename": path, "store": "raw",
                        "filter_type": "bilinear"})
    assert "store = factors" in fac.to_string() and "store = raw" in raw.to_string()
    ctx = mi.BSDFContext()
    if variant == "scalar_rgb":
        n = 60
    uv, wi, wo = _lanes(n, seed)
    if variant == "scalar_rgb":
        res = []
        for i in range(n):
            si = make_si(tuple(uv[i]), tuple(wi[i]))
            w = mi.Vector3f(*wo[i])
            res.append([[float(b.eval(ctx, si, w)[c]) for c in range(3)] for b in (fac, raw)])
        res = np.array(res)
        return res[:, 0], res[:, 1]
    si = make_si(mi.Point2f(uv[:, 0], uv[:, 1]), mi.Vector3f(wi[:, 0], wi[:, 1], wi[:, 2]), n)
    w = mi.Vector3f(wo[:, 0], wo[:, 1], wo[:, 2])
    return tuple(np.stack([np.array(b.eval(ctx, si, w)[c], dtype=np.float64) for c in range(3)],
                          axis=1) for b in (fac, raw))


@pytest.mark.parametrize("name", ["dfmf-rgb", "dfmf-yuv", "dfmf-yuv-k532", "dfmf-logyuv",
                                  "fmf-drr", "fmf"])
def test_factors_agree_with_raw_store(variant, files, name):
    f, r = _eval_both(variant, files[name])
    assert np.all(np.isfinite(f)) and np.all(f >= 0)
    zero_f, zero_r = np.all(f == 0, axis=1), np.all(r == 0, axis=1)
    assert np.array_equal(zero_f, zero_r)
    assert 0.05 * len(f) < zero_f.sum() < 0.5 * len(f)        # both kinds of lanes tested
    nz = ~zero_r
    rel = np.abs(f[nz] - r[nz]) / np.abs(r[nz])
    # the raw store holds each decoded corner rounded to half (2^-11 relative)
    assert rel.max() < 1e-3, (name, rel.max())
    assert np.median(rel) < 2e-4
    if name == "dfmf-yuv-k532":
        fac = mi.load_dict({"type": "btf", "filename": files[name], "store": "factors"})
        assert "K = 5+3+2" in fac.to_string()


def test_factor_accessor(variant, files):
    from pwt_mitsuba.formats.ubo2014 import UBO2014BTF
    b = UBO2014BTF(files["dfmf-logyuv"])
    try:
        fac = b.factors()
        assert (fac["variant"], fac["color_model"], fac["drr"], fac["interleave"]) == \
            ("DFMF", 11, 0, 1)
        assert [tuple(u.shape) + tuple(s.shape) for u, s in fac["factors"]] == \
            [(ROWS, k, COLS, k) for k in (3, 2, 2)]
        u, s = (C.to_numpy(t) for t in fac["factors"][0])
        lv, xy = 17, 7
        want_u = np.float16(_u_log(0, lv)).astype(np.float32)
        want_s = np.float16(_sxv_log(0, xy)).astype(np.float32)
        assert np.array_equal(u[lv], want_u) and np.array_equal(s[xy], want_s)
    finally:
        b.close()
    b = UBO2014BTF(files["fmf-drr"])
    try:
        fac = b.factors()
        assert (fac["variant"], fac["color_model"], fac["drr"], fac["interleave"]) == \
            ("FMF", 0, 1, 3)
        (u, s), = fac["factors"]
        assert tuple(u.shape) == (3 * ROWS, 2) and tuple(s.shape) == (COLS, 2)
        # channel c of (view, light) lv, texel xy: exp(U[lv * 3 + c] . SxV[xy]) - 1e-5
        lv, xy, c = 40, 13, 2
        x = float(np.dot(C.to_numpy(u)[lv * 3 + c], C.to_numpy(s)[xy]))
        v, l = divmod(lv, len(DIRS))
        view = C.to_numpy(b.view(v))
        assert abs(view[l, xy // W, xy % W, c] - (math.exp(x) - 1e-5)) < 1e-5
    finally:
        b.close()


def test_bilinear_footprint_shared(variant):
    from pwt_mitsuba.plugins.footprint import bilinear_footprint, bilinear_footprint_scalar
    rng = random.Random(4)
    pts = [(0.0, 0.0), (0.999, 0.001), (0.05, 0.97)] + \
        [(rng.random(), rng.random()) for _ in range(20)]
    for u, v in pts:
        s = bilinear_footprint_scalar(u, v, W, H, 7)
        # reference: texel centres at +0.5, periodic
        x, y = u * W - 0.5, v * H - 0.5
        x0, y0 = math.floor(x), math.floor(y)
        fx, fy = x - x0, y - y0
        want = [((y0 % H) * W + x0 % W, (1 - fx) * (1 - fy)),
                ((y0 % H) * W + (x0 + 1) % W, fx * (1 - fy)),
                (((y0 + 1) % H) * W + x0 % W, (1 - fx) * fy),
                (((y0 + 1) % H) * W + (x0 + 1) % W, fx * fy)]
        for (i, wt), (wi, ww) in zip(s, want):
            assert i == wi + 7 and abs(wt - ww) < 1e-6
        if variant != "scalar_rgb":
            j = bilinear_footprint(mi.Float(u), mi.Float(v), W, H, 7)
            for (i, wt), (si_, sw) in zip(j, s):
                assert int(i[0]) == si_ and abs(float(wt[0]) - sw) < 1e-6


def test_store_parameter(variant, files):
    from pwt_mitsuba.plugins.factorstore import FactorStore
    f = mi.load_dict({"type": "btf", "filename": files["dfmf-yuv"], "store": "factors"})
    raw = mi.load_dict({"type": "btf", "filename": files["dfmf-yuv"], "store": "raw"})
    r = mi.load_dict({"type": "btf", "filename": files["rbtf"]})
    assert "store = factors (FactorStore[DFMF YUV, K = 6+6+6" in f.to_string()
    assert "store = raw" in r.to_string()
    # factors: 81 U records + 20 SxV records of 18 halves (9 words: packets 8 + 1)
    assert f.texture_bytes() == (ROWS + COLS) * 9 * 4
    assert f.texture_bytes() == FactorStore.estimate([6, 6, 6], 1, ROWS, COLS,
                                                     variant != "scalar_rgb")[0]
    assert raw.texture_bytes() == ROWS * COLS * 8
    with pytest.raises(Exception, match=r"small\.rbtf: btf: store \"factors\" needs a UBO2014"):
        mi.load_dict({"type": "btf", "filename": files["rbtf"], "store": "factors"})
    with pytest.raises(Exception, match=r"btf: store must be one of auto, raw, factors"):
        mi.load_dict({"type": "btf", "filename": files["rbtf"], "store": "texels"})


def test_factor_store_larger_than_memory_is_refused(variant, files, monkeypatch):
    from pwt_mitsuba import limits
    monkeypatch.setattr(limits, "available_bytes", lambda: 4096)
    path = files["dfmf-rgb"]
    # auto: the raw store fits store_budget but not the memory, so auto never takes it
    # and the refusal is the factor store's
    with pytest.raises(Exception, match=r"dfmf-rgb\.btf: the factor store \(K = 6\+6\+6, "
                                        r"9 views x 9 lights.* needs .*4096 bytes\) of memory "
                                        r"is available; write fewer components with "
                                        r"`pwt-convert .*dfmf-rgb\.btf -o .* --components K`"):
        mi.load_dict({"type": "btf", "filename": path})
    # a forced raw store of a factorised file: the remedy is the factor store
    with pytest.raises(Exception, match=r"raw texel store .* leave store at \"auto\""):
        mi.load_dict({"type": "btf", "filename": path, "store": "raw"})


# -- store "auto": raw within store_budget, the factors beyond it ---------------------------
def _raw_bytes(n_views, n_lights, w, h):
    """The raw store's bytes as the BSDF's memory check counts them: 4 halves per texel
    of every (view, light) image, and one view's images as float32."""
    return n_views * n_lights * w * h * 8 + n_lights * w * h * 3 * 4


def test_auto_store_takes_raw_within_the_budget_and_the_factors_beyond(variant, files):
    """A small DFMF: raw under auto with the default budget, the factors under a budget
    one byte short of the raw store (raw again at exactly its bytes), the same values
    (bilinear) to half-float rounding; formats without factors stay raw at any budget."""
    from pwt_mitsuba.plugins.btf_bsdf import DEFAULT_STORE_BUDGET
    path = files["dfmf-yuv"]
    need = _raw_bytes(len(DIRS), len(DIRS), W, H)
    spec = {"type": "btf", "filename": path, "filter_type": "bilinear"}
    auto = mi.load_dict(spec)
    assert DEFAULT_STORE_BUDGET == 2.0 and auto.store_budget == 2.0
    assert auto.store_kind == "raw" and auto.texture_bytes() == ROWS * COLS * 8
    s = auto.to_string()
    assert f"chosen by auto: the raw store needs 14.8 KiB ({need} bytes), within " \
           f"store_budget 2 GiB and the memory available" in s and "store_budget = 2 GiB" in s
    exact = mi.load_dict(dict(spec, store_budget=need / 2 ** 30))
    assert exact.store_kind == "raw"
    small = mi.load_dict(dict(spec, store_budget=(need - 1) / 2 ** 30))
    assert small.store_kind == "factors"
    assert f"more than store_budget {(need - 1) / 2 ** 30:g} GiB" in small.to_string()
    tiny = mi.load_dict(dict(spec, store_budget=0))
    assert tiny.store_kind == "factors" and tiny.texture_bytes() == (ROWS + COLS) * 9 * 4
    # the same values from both stores: half rounding of the raw store
    ctx = mi.BSDFContext()
    uv, wi, wo = _lanes(4096 if variant != "scalar_rgb" else 40, 5)
    if variant == "scalar_rgb":
        got = np.array([[[float(b.eval(ctx, make_si(tuple(uv[i]), tuple(wi[i])),
                                       mi.Vector3f(*wo[i]))[c]) for c in range(3)]
                         for b in (auto, tiny)] for i in range(len(uv))])
        r, f = got[:, 0], got[:, 1]
    else:
        si = make_si(mi.Point2f(uv[:, 0], uv[:, 1]),
                     mi.Vector3f(wi[:, 0], wi[:, 1], wi[:, 2]), len(uv))
        w = mi.Vector3f(wo[:, 0], wo[:, 1], wo[:, 2])
        r, f = (np.stack([np.array(b.eval(ctx, si, w)[c], dtype=np.float64) for c in range(3)],
                         axis=1) for b in (auto, tiny))
    assert np.array_equal(np.all(r == 0, axis=1), np.all(f == 0, axis=1))
    nz = np.any(r != 0, axis=1)
    assert nz.sum() > len(r) // 4
    assert (np.abs(f[nz] - r[nz]) / np.abs(r[nz])).max() < 1e-3
    # no factors to fall back on: raw whatever the budget
    rb = mi.load_dict({"type": "btf", "filename": files["rbtf"], "store_budget": 0.0})
    assert rb.store_kind == "raw" and "has no factors" in rb.to_string()


def test_auto_store_choice_is_logged_at_info(variant, files):
    class Lines(mi.Appender):
        def __init__(self):
            super().__init__()
            self.lines = []

        def append(self, level, text):
            self.lines.append((level, text))

        def log_progress(self, *args):
            pass

    log, cap = mi.logger(), Lines()
    level = log.log_level()
    log.add_appender(cap)
    log.set_log_level(mi.LogLevel.Info)
    try:
        mi.load_dict({"type": "btf", "filename": files["dfmf-rgb"], "store_budget": 1e-9})
    finally:
        log.set_log_level(level)
        log.remove_appender(cap)
    said = [t for lv, t in cap.lines if lv == mi.LogLevel.Info and "store \"auto\"" in t]
    assert len(said) == 1 and f"{files['dfmf-rgb']}: store \"auto\" chose factors: the raw " \
        f"store needs" in said[0] and "more than store_budget 1e-09 GiB" in said[0], cap.lines


@pytest.mark.parametrize("bad", [-1.0, float("nan"), "abc", True])
def test_bad_store_budget_is_refused_in_one_line(variant, files, bad):
    import re
    path = files["dfmf-yuv"]
    with pytest.raises(Exception) as e:
        mi.load_dict({"type": "btf", "filename": path, "store_budget": bad})
    last = str(e.value).strip().splitlines()[-1]
    assert re.fullmatch(rf"BTFError: {re.escape(path)}: btf: store_budget must be a number of "
                        rf"GiB >= 0, not {re.escape(repr(bad))}", last), last
