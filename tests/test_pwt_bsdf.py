"""The ``pwt`` BSDF: matches the decoder, mip levels, stays finite, samples correctly, loads from XML."""

from __future__ import annotations

import math
import os

import drjit as dr
import mitsuba as mi
import pytest

from conftest import (channel as _c, eval_points, join_container, make_btf, make_si as _si,
                      split_container)
from encoder.pwt import Target, encode_pwt
from pwt_mitsuba.formats import open_btf

@pytest.fixture(scope="module")
def pwt_file(tmp_path_factory):
    p = tmp_path_factory.mktemp("pwt") / "small.pwt"
    b = make_btf(width=8, height=8)
    encode_pwt(b, str(p), target=Target("ratio", 0.5), progress=False)
    return str(p), b


@pytest.fixture(scope="module")
def baseline_files(tmp_path_factory):
    from encoder.pca import encode_pca
    from encoder.ptm import encode_ptm
    d = tmp_path_factory.mktemp("baselines")
    b = make_btf(width=8, height=8)
    out = {}
    for kind in ("ptm-rgb", "ptm-lrgb"):
        out[kind] = str(d / f"{kind}.pwt")
        encode_ptm(b, out[kind], kind=kind, progress=False)
    out["pca"] = str(d / "pca.pwt")
    encode_pca(b, out["pca"], components=3, progress=False)
    return out, b


@pytest.mark.parametrize("kind", ["ptm-rgb", "ptm-lrgb", "pca"])
def test_baselines_match_decoder(variant, baseline_files, kind):
    files, b = baseline_files
    path = files[kind]
    dec = open_btf(path)
    # bilinear: the exact value the decoder's is compared with (the default, stochastic,
    # is an unbiased estimate of it); the coefficient store evaluates the file's light
    # basis (the default, principal planes, is tested in test_principal.py)
    bsdf = mi.load_dict({"type": "pwt", "filename": path, "store": "coefficients", "filter_type": "bilinear"})
    d = b.view_dirs.xyz()
    points, want = [], []
    for vi in (0, 5):
        rec = dec.view(vi).array
        for li in range(9):
            for x, y in ((1, 1), (6, 3)):
                points.append((((x + 0.5) / 8, (y + 0.5) / 8), d[vi], d[li]))
                want.append([float(rec[((li * 8 + y) * 8 + x) * 3 + c]) for c in range(3)])
    got = eval_points(bsdf, points)
    worst = max(abs(g - w) for gs, ws in zip(got, want) for g, w in zip(gs, ws))
    peak = max(abs(w) for ws in want for w in ws)
    assert peak > 0.1 and worst < 2e-3 * max(1.0, peak), (kind, worst)


def test_matches_decoder_at_measured_directions(variant, pwt_file):
    path, b = pwt_file
    dec = open_btf(path)
    bsdf = mi.load_dict({"type": "pwt", "filename": path, "store": "coefficients", "filter_type": "bilinear"})
    d = b.view_dirs.xyz()
    points, want = [], []
    for vi in (0, 4, 8):
        rec = dec.view(vi).array
        for li in range(9):
            for x, y in ((0, 0), (3, 5), (7, 2)):
                points.append((((x + 0.5) / 8, (y + 0.5) / 8), d[vi], d[li]))
                want.append([float(rec[((li * 8 + y) * 8 + x) * 3 + c]) for c in range(3)])
    got = eval_points(bsdf, points)
    worst = max(abs(g - w) for gs, ws in zip(got, want) for g, w in zip(gs, ws))
    # half-float storage of the coefficient planes: ~1e-3 relative on values ~0.5
    assert worst < 2e-3


def test_mip_levels_are_partial_reconstructions(variant, pwt_file):
    """Level l = low-pass band of l analysis steps of the file's wavelet (over its DC gain to
    the l, which keeps the mean), which for a perfect-reconstruction wavelet is the partial
    reconstruction of the stored tree."""
    from pwt_mitsuba import compute as C
    from pwt_mitsuba.wavelets import lowpass_gain, wp_decompose
    path, b = pwt_file
    dec = open_btf(path)
    ctx = mi.BSDFContext()
    d = b.view_dirs.xyz()
    full = dec.view(0)                                   # [lights, 8, 8, 3], decoder output
    for level, footprint in ((1, 2.0), (3, None)):
        low = wp_decompose(full, dec.kind.wavelet, level)      # [lights, 4**l, 8>>l, 8>>l, 3]
        n = 8 >> level
        i, j = (1, 0) if n > 1 else (0, 0)               # a texel centre of that level
        want = float(low.array[(((2 * 4 ** level + 0) * n + j) * n + i) * 3]) / \
            lowpass_gain(dec.kind.wavelet) ** level
        uv = ((i + 0.5) / n, (j + 0.5) / n)
        if footprint is None:                             # mip_bias alone picks the level
            bsdf = mi.load_dict({"type": "pwt", "filename": path, "store": "coefficients", "mip_bias": float(level),
                                 "filter_type": "bilinear"})
            si = _si(uv, d[0])
        else:                                             # a ray footprint of 2 texels -> level 1
            bsdf = mi.load_dict({"type": "pwt", "filename": path, "store": "coefficients", "filter_type": "bilinear"})
            si = _si(uv, d[0])
            si.duv_dx = mi.Vector2f(footprint / 8, 0.0)
            si.duv_dy = mi.Vector2f(0.0, footprint / 8)
        got = _c(bsdf.eval(ctx, si, mi.Vector3f(*d[2])), 0)
        assert abs(got - want) < 2e-3, (level, got, want)
        # and it is a minification: the level-l value differs from the full-resolution texel
    fine = _c(mi.load_dict({"type": "pwt", "filename": path, "store": "coefficients", "filter_type": "bilinear"})
              .eval(ctx, _si((0.0625, 0.0625), d[0]), mi.Vector3f(*d[2])), 0)
    assert abs(fine - float(full.array[(2 * 64) * 3])) < 2e-3
    assert C.all_finite(low)


def test_finite_and_continuous(variant, pwt_file):
    path, _ = pwt_file
    # bilinear: continuity is a property of the blended value (stochastic estimates jump)
    bsdf = mi.load_dict({"type": "pwt", "filename": path, "two_sided": True,
                         "filter_type": "bilinear"})
    ctx = mi.BSDFContext()
    if variant == "llvm_ad_rgb":
        N = 20000
        s = mi.PCG32(N)
        si = _si(mi.Point2f(s.next_float32() * 100 - 50, s.next_float32() * 100 - 50),
                 mi.warp.square_to_uniform_sphere(mi.Point2f(s.next_float32(), s.next_float32())), N)
        wo = mi.warp.square_to_uniform_sphere(mi.Point2f(s.next_float32(), s.next_float32()))
        val = bsdf.eval(ctx, si, wo)
        for c in range(3):
            assert dr.all(dr.isfinite(val[c]) & (val[c] >= 0))
    prev = None
    for k in range(50, 91):
        t = math.radians(min(k, 89.999))
        val = _c(bsdf.eval(ctx, _si((0.3, 0.6), (0, 0, 1)),
                           mi.Vector3f(math.sin(t) * 0.6, math.sin(t) * 0.8, math.cos(t))), 0)
        assert math.isfinite(val) and val >= 0
        if prev is not None:
            assert abs(val - prev) < 0.05
        prev = val
    assert prev < 1e-3


@pytest.mark.parametrize("filter_type", ["bilinear", "stochastic"])
def test_chi2_and_gradient(variant, pwt_file, filter_type):
    if variant == "scalar_rgb":
        pytest.skip("vectorised variant only")
    from mitsuba.chi2 import BSDFAdapter, ChiSquareTest, SphericalDomain
    from conftest import sample_weight_is_eval_over_pdf
    path, b = pwt_file
    spec = {"type": "pwt", "filename": path, "filter_type": filter_type}
    sample_func, pdf_func = BSDFAdapter("pwt", spec, wi=[0.3, 0.2, 0.93])
    chi2 = ChiSquareTest(domain=SphericalDomain(), sample_func=sample_func, pdf_func=pdf_func,
                         sample_dim=3)
    assert chi2.run(), chi2.messages
    sample_weight_is_eval_over_pdf(spec)
    bsdf = mi.load_dict(spec)
    params = mi.traverse(bsdf)
    dr.enable_grad(params["scale"])
    params.update()
    d = b.view_dirs.xyz()
    val = bsdf.eval(mi.BSDFContext(), _si((0.4, 0.4), d[1]), mi.Vector3f(*d[3]))
    dr.backward(val[0])
    g = dr.grad(params["scale"])
    assert abs(float(g[0]) - float(val[0][0])) < 1e-5 and float(g[0]) > 0


def _first(x) -> float:
    return float(x[0] if hasattr(x, "__len__") else x)


def test_xml_and_errors(variant, pwt_file, tmp_path):
    path, _ = pwt_file
    xml = tmp_path / "s.xml"
    xml.write_text(f"""<scene version="3.0.0"><shape type="rectangle">
      <bsdf type="pwt"><string name="filename" value="{path}"/><string name="uv_scale" value="2, 3"/></bsdf>
    </shape></scene>""")
    bsdf = mi.load_file(str(xml)).shapes()[0].bsdf()
    assert (bsdf.uvmap.su, bsdf.uvmap.sv) == (2.0, 3.0)             # the XML's uv_scale
    uv = bsdf.uvmap(mi.Point2f(0.25, 0.5))
    assert abs(_first(uv.x) - 0.5) < 1e-6 and abs(_first(uv.y) - 1.5) < 1e-6
    assert "uv_scale=(2, 3)" in str(bsdf)
    with pytest.raises(Exception, match="nothere.pwt"):
        mi.load_dict({"type": "pwt", "filename": str(tmp_path / "nothere.pwt")})
    bad = tmp_path / "trunc.pwt"
    bad.write_bytes(open(path, "rb").read()[:100])
    with pytest.raises(Exception, match="trunc.pwt"):
        mi.load_dict({"type": "pwt", "filename": str(bad)})


def _rewrite_header(path, out, edit):
    """Copy the ``.pwt`` ``path`` to ``out`` with its JSON header changed by ``edit(h)``
    (CRCs recomputed, as tests/test_fuzz.py does)."""
    import json
    import zlib

    def decode(hb):
        try:
            return zlib.decompress(hb), True
        except zlib.error:
            return hb, False

    magic, version, hb, blocks = split_container(
        open(path, "rb").read(),
        lambda hb: len(json.loads(decode(hb)[0].decode("utf-8"))["view_dirs"]["theta"]))
    text, packed = decode(hb)
    h = json.loads(text.decode("utf-8"))
    edit(h)
    text = json.dumps(h).encode("utf-8")
    hb = zlib.compress(text, 9) if packed else text
    with open(out, "wb") as f:
        f.write(join_container(magic, version, hb, blocks))
    return str(out)


def test_non_finite_basis_is_refused(variant, pwt_file, tmp_path):
    path, _ = pwt_file

    def poison(h):
        h["basis"][0][0] = float("nan")
    bad = _rewrite_header(path, tmp_path / "nanbasis.pwt", poison)
    with pytest.raises(Exception, match=r"nanbasis\.pwt.*(non-finite|NaN|finite)"):
        mi.load_dict({"type": "pwt", "filename": bad})


def test_store_larger_than_memory_is_refused(variant, pwt_file, monkeypatch):
    from pwt_mitsuba import limits
    path, _ = pwt_file
    monkeypatch.setattr(limits, "available_bytes", lambda: 1000)
    with pytest.raises(Exception, match=r"small\.pwt: the render data .* needs .* bytes.*only "
                                        r".*1000 bytes of memory is available"):
        mi.load_dict({"type": "pwt", "filename": path})




def test_hostile_headers_are_refused_by_the_bsdf_under_a_memory_cap(pwt_file, tmp_path):
    """Issue 15, through the ``pwt`` BSDF in every plugin variant, in a child capped at
    2 GiB of address space beyond its imports (RLIMIT_AS; a segfault fails the test):
    32768 x 32768 texels with every subband pruned, and 30000 lights (once a hang in the
    triangulation), each refused within seconds by a BTFError naming the file."""
    from conftest import PLUGIN_VARIANTS
    from test_fuzz import ATTACKS, _crc_seed, run_capped
    from pwt_mitsuba.pwtfile import MAGIC
    seeds = {"pwt": _crc_seed("pwt", pwt_file[0], MAGIC, True)}
    cases = ["pwt-huge-texels", "pwt-30000-lights"]
    paths = [ATTACKS[c][0](seeds, str(tmp_path)) for c in cases]
    assert all(os.path.getsize(p) < 1 << 20 for p in paths)
    r = run_capped("for v in sys.argv[1].split(','):\n"
                   "    mi.set_variant(v)\n"
                   "    pwt_mitsuba.register()\n"
                   "    for p in sys.argv[2:]:\n"
                   "        t = time.perf_counter()\n"
                   "        try:\n"
                   "            mi.load_dict({'type': 'pwt', 'filename': p})\n"
                   "            print('LOADED', v, p)\n"
                   "        except Exception as e:\n"
                   "            print('REFUSED' if f'BTFError: {p}: ' in str(e) else 'OTHER', v,\n"
                   "                  round(time.perf_counter() - t, 2), str(e).splitlines()[-1])\n",
                   ",".join(PLUGIN_VARIANTS), *paths,
                   imports="import time\nimport mitsuba as mi\nimport pwt_mitsuba\n")
    assert r.returncode == 0, r.stderr[-2000:]
    lines = r.stdout.splitlines()
    assert len(lines) == len(PLUGIN_VARIANTS) * len(paths), r.stdout
    for line, (case, p) in zip(lines, [cp for _ in PLUGIN_VARIANTS for cp in zip(cases, paths)]):
        word, _, seconds, msg = line.split(" ", 3)
        assert word == "REFUSED" and float(seconds) < 10, line
        assert msg.startswith(f"BTFError: {p}: ") and ATTACKS[case][1] in msg, line


def test_streamed_store_matches_the_host_buffer_build(variant, pwt_file):
    """Issue 20: the store written in place (half bits on the backend, a scale per view)
    holds the values of the former build (one host buffer of halves, one common scale)
    at every texel, level and view: equal wherever the common scale kept them, and
    ``mip_levels`` only stores fewer levels of the same values."""
    import numpy as np
    from pwt_mitsuba import compute as C
    from pwt_mitsuba.planes import view_planes
    from pwt_mitsuba.plugins.mipmaps import mip_chain
    from pwt_mitsuba.plugins.halffloat import HalfBlocks
    from pwt_mitsuba.plugins.texelstore import TexelStore
    from pwt_mitsuba.pwtfile import open_pwt
    path, _ = pwt_file
    b = mi.load_dict({"type": "pwt", "filename": path, "store": "coefficients"})
    st = b.store
    f = open_pwt(path)
    P, L, h, w = len(b.plane_ids), b.levels, b.h, b.w
    chains = []
    for i in range(b.n_views):
        t = C.to_numpy(view_planes(f, i).array).reshape(-1, h * w)[b.plane_ids]
        chains.append(mip_chain(C.TensorXf(C.Float(t.ravel()), shape=(P, h, w)), L, b.wavelet))
    # the former build: every view's texel-major pyramid into one buffer, common scale
    cp, lh, lw, off, per_tile, n = TexelStore.layout(b.n_views, P, h, w, L)
    blocks = HalfBlocks(n * cp)
    for v, ch in enumerate(chains):
        flat = np.zeros((per_tile, cp), np.float32)
        for l in range(L):
            flat[off[l]:off[l] + lh[l] * lw[l], :P] = \
                C.to_numpy(ch[l].array).reshape(P, -1).T
        blocks.add(C.Float(flat.ravel()), v * per_tile * cp)
    bits, scale = blocks.finish()
    old = np.asarray(bits).view(np.float16).astype(np.float32).reshape(n, cp)[:, :P] \
        if variant != "scalar_rgb" else np.asarray(bits, np.float32).reshape(n, cp)[:, :P]
    old = old * np.float32(scale)
    assert st.scale == scale
    for v in range(b.n_views):
        for l in range(L):
            m = lh[l] * lw[l]
            x, y = np.meshgrid(np.arange(lw[l]), np.arange(lh[l]))
            us, vs = ((x + 0.5) / lw[l]).ravel(), ((y + 0.5) / lh[l]).ravel()
            if variant == "scalar_rgb":
                sel = range(0, m, max(1, m // 16))
                got = np.array([[float(c) for c in st.fetch(v, float(l), us[j], vs[j])]
                                for j in sel])
                ref = old[v * per_tile + off[l]:][list(sel)]
            else:
                lanes = st.fetch(mi.UInt32(v), mi.Float(float(l)), mi.Float(us), mi.Float(vs))
                got = np.stack([np.asarray(c) for c in lanes], axis=1)
                ref = old[v * per_tile + off[l]:v * per_tile + off[l] + m]
            kept = np.abs(ref) >= 2.0 ** -14 * scale        # not flushed by the common scale
            assert np.array_equal(got[kept], ref[kept]), (v, l)
            # values the common scale flushed, kept by the view's own: below its threshold
            assert np.all(np.abs(got[~kept]) < 2.0 ** -14 * scale), (v, l)
    one = mi.load_dict({"type": "pwt", "filename": path, "store": "coefficients",
                        "mip_levels": 1})
    assert one.levels == 1 and one.store.texels == b.n_views * h * w
    assert one.texture_bytes() < b.texture_bytes()
    if variant != "scalar_rgb":
        for v in range(b.n_views):
            ga = b.store.fetch(mi.UInt32(v), mi.Float(0.0), mi.Float(0.3), mi.Float(0.6))
            gb = one.store.fetch(mi.UInt32(v), mi.Float(0.0), mi.Float(0.3), mi.Float(0.6))
            assert [float(x[0]) for x in ga] == [float(x[0]) for x in gb]


@pytest.mark.parametrize("kind", ["pwt", "ptm-lrgb", "pca"])
def test_context_without_diffuse_gives_zero(variant, pwt_file, baseline_files, kind):
    from conftest import check_context
    spec = {"type": "pwt", "filename": pwt_file[0], "sampling": "cosine",
            "filter_type": "bilinear"}
    if kind != "pwt":                               # and the other options' other values
        spec = {"type": "pwt", "filename": baseline_files[0][kind], "sampling": "btf",
                "filter_type": "stochastic", "two_sided": kind == "pca"}
    check_context(spec)
