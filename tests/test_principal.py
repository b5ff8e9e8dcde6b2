"""The principal-plane render store (issue 27): the maths, the encoder's choice of rank, the
``pwt`` BSDF's store against the file's exact values, and bad render fields."""

from __future__ import annotations

import json
import math
import zlib

import drjit as dr
import pytest

from conftest import eval_points, join_container, make_btf, make_si, split_container
from encoder.pwt import Target, encode_pwt
from encoder.render_plan import RENDER_BUDGET, plan_render, render_bytes_per_texel_view
from pwt_mitsuba import compute as C
from pwt_mitsuba import principal as PR
from pwt_mitsuba.errors import BTFError
from pwt_mitsuba.pwtfile import open_pwt

RINGS = ((0.0, 1, 0.0), (25.0, 6, 0.0), (50.0, 8, 22.5), (70.0, 8, 0.0))


def _glossy(size=16):
    """A BTF of higher rank than the analytic one: a moving highlight per texel."""
    from pwt_mitsuba.btf import FunctionBTF
    from pwt_mitsuba.directions import Directions
    d = Directions.from_rings(RINGS)
    lx = [math.sin(math.radians(t)) * math.cos(math.radians(p)) for t, p in zip(d.theta, d.phi)]
    ly = [math.sin(math.radians(t)) * math.sin(math.radians(p)) for t, p in zip(d.theta, d.phi)]
    cz = [math.cos(math.radians(t)) for t in d.theta]

    def view(i):
        nl = len(d)
        idx = dr.arange(C.UInt32, nl * size * size * 3)
        c = idx % 3
        x = C.Float((idx // 3) % size) / size
        y = C.Float((idx // (3 * size)) % size) / size
        l_ = idx // (3 * size * size)
        gx = dr.gather(C.Float, C.Float(lx), l_)
        gy = dr.gather(C.Float, C.Float(ly), l_)
        cl = dr.gather(C.Float, C.Float(cz), l_)
        nx = 0.4 * dr.sin(6.2831853 * x * 2.0 + 0.3 * i)
        ny = 0.4 * dr.cos(6.2831853 * y * 3.0)
        spec = dr.exp(-6.0 * ((gx + nx) ** 2 + (gy + ny) ** 2))
        v = (0.15 + 0.1 * C.Float(c) + 0.2 * x) * cl + 0.6 * spec * cl
        return C.TensorXf(v, shape=(nl, size, size, 3))
    return FunctionBTF(view, d, d, size, size, name="glossy")


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    from encoder.pca import encode_pca
    from encoder.ptm import encode_ptm
    d = tmp_path_factory.mktemp("principal")
    out = {}
    b = make_btf(width=8, height=8)
    out["pwt"] = str(d / "a.pwt")
    out["report"] = encode_pwt(b, out["pwt"], target=Target("ratio", 0.5), progress=False)
    g = _glossy()
    out["glossy"] = str(d / "g.pwt")
    out["glossy_report"] = encode_pwt(g, out["glossy"], target=Target("ratio", 0.5),
                                      progress=False)
    out["deep"] = str(d / "deep.pwt")        # a packet tree of depth 2 (the default is 0 here)
    encode_pwt(g, out["deep"], target=Target("ratio", 0.5), depth=2, progress=False)
    for kind in ("ptm-rgb", "ptm-lrgb"):
        out[kind] = str(d / f"{kind}.pwt")
        encode_ptm(b, out[kind], kind=kind, progress=False)
    out["pca"] = str(d / "pca.pwt")
    encode_pca(b, out["pca"], components=3, progress=False)
    out["btf"], out["glossy_btf"] = b, g
    return out


def _all_planes(f):
    return list(range(f.kind.plane_layout()["n_planes"]))


@pytest.mark.parametrize("name", ["pwt", "glossy", "ptm-rgb", "pca"])
def test_system_times_planes_is_the_decoded_view(files, name):
    """``A X`` at the measured lights is what the decoder returns (every linear kind)."""
    f = open_pwt(files[name])
    views = [0, f.n_views // 2, f.n_views - 1]
    X = PR.decode(f.kind, views, _all_planes(f))
    A = PR.system(f.kind, views, _all_planes(f))
    Y = dr.matmul(C.TensorXf(C.Float(A.array), shape=A.shape), X)
    L, hw = f.n_lights, f.width * f.height
    idx = dr.arange(C.UInt32, 3 * L * hw)
    r, t = idx // hw, idx % hw
    for j, i in enumerate(views):
        ref = dr.gather(C.Float, f.view(i).array, ((r // 3) * hw + t) * 3 + r % 3)
        got = dr.gather(C.Float, Y.array, j * 3 * L * hw + idx)
        assert float(dr.max(dr.abs(got - ref), axis=None)[0]) < 1e-5


def test_residual_is_the_explicit_truncation_error(files):
    """``Principal.residual(k)`` equals the affine model's ``|Y - U_k P - offset|^2``
    formed explicitly, falls with k, and the analytic BTF (rank 2 per view) is captured
    by 2 columns."""
    for name, low_rank in (("glossy", False), ("pwt", True)):
        f = open_pwt(files[name])
        views = list(range(f.n_views))
        X = PR.decode(f.kind, views, _all_planes(f))
        A = PR.system(f.kind, views, _all_planes(f))
        pr = PR.solve(X, A)
        Y = dr.matmul(C.TensorXf(C.Float(A.array), shape=A.shape), X)
        res = [pr.residual(k) for k in PR.RANKS]
        assert all(a >= b - 1e-9 for a, b in zip(res, res[1:]))
        for k in (4, 8):
            P = PR.planes(pr, X, k)
            Uk = PR.first_columns(pr.U, k)
            V, rows, _ = Uk.shape
            hw = X.shape[2]
            off = PR.offset(pr, k)                               # [V * rows]
            lane = dr.arange(C.UInt32, V * rows * hw)
            d = dr.matmul(C.TensorXf(C.Float(Uk.array), shape=Uk.shape), P).array - Y.array \
                + C.Float(dr.gather(C.Float64, off, lane // hw))
            explicit = float(dr.sum(C.Float64(d * d), axis=None)[0])
            assert explicit == pytest.approx(pr.residual(k), rel=2e-3, abs=1e-6 * sum(pr.total))
        if low_rank:
            assert pr.residual(2) <= 1e-6 * sum(pr.total)
        else:
            assert pr.residual(4) > 1e-4 * sum(pr.total)      # the glossy data needs more


@pytest.mark.parametrize("name", ["pwt", "glossy", "deep"])
def test_packet_path_equals_the_image_path(files, name):
    """The plugin's load path (issue 27): the packets synthesise the decoded planes, the
    principal planes formed on the packets before the synthesis equal those formed on
    the planes, and the packets' Gram is within a few % of the exact one, its subspace
    leaving at most 2-10 % more truncation energy than the exact Gram's subspace."""
    f = open_pwt(files[name])
    views = list(range(f.n_views))
    ids = _all_planes(f)
    X = PR.decode(f.kind, views, ids)
    Xc, wavelet, bands = PR.decode_packets(f.kind, views, ids)
    d = PR.synthesise(Xc, wavelet, bands).array - X.array
    assert float(dr.max(dr.abs(d), axis=None)[0]) <= 1e-5 * float(dr.max(dr.abs(X.array),
                                                                          axis=None)[0])
    A = PR.system(f.kind, views, ids)
    G = PR.gram(X)
    Gp = PR.packet_gram(Xc, wavelet, bands)
    # the packets' means are the planes' (the low-pass keeps the mean)
    mx = PR.plane_means(X)
    mp = PR.packet_means(Xc, wavelet, bands)
    assert float(dr.max(dr.abs(mx - mp), axis=None)[0]) <= 1e-5 * float(
        dr.max(dr.abs(mx), axis=None)[0]) + 1e-9
    # the stored bands (from the payloads) give the Gram the values give
    chunk = PR.read_chunk(f.kind, views, ids)
    assert float(dr.max(dr.abs(chunk.gram().array - Gp.array), axis=None)[0]) == 0.0
    rel = math.sqrt(float(dr.sum((Gp.array - G.array) ** 2, axis=None)[0])
                    / float(dr.sum(G.array ** 2, axis=None)[0]))
    assert rel < 0.1          # 0 where the depth is 0 (8 x 8) or the wavelet Haar
    assert (rel > 1e-4) == (bands[0] > 1)
    exact = PR.solve_gram(G, A)
    approx = PR.solve_gram(Gp, A, G_eval=G)
    assert approx.total == pytest.approx(exact.total, rel=1e-9)
    for k in (4, 8):
        # 4 x 4 subbands (deep) are the worst case: the cross terms the packets' Gram
        # leaves out grow as the subbands shrink (0.05-1.4 % at 32^2 and 400^2)
        tol = 1.10 if bands[0] > 4 else 1.02
        assert approx.residual(k) <= exact.residual(k) * tol + 1e-9 * sum(exact.total)
        a = PR.packet_planes(approx, Xc, k, wavelet, bands).array
        b = PR.planes(approx, X, k).array
        scale = float(dr.max(dr.abs(b), axis=None)[0])
        assert float(dr.max(dr.abs(a - b), axis=None)[0]) <= 1e-5 * scale
    # the mip levels met on the way through the synthesis are the analysis pyramid's
    from pwt_mitsuba.plugins.mipmaps import mip_chain
    S, h, w = bands
    if S > 1:
        levels = 2 + (S >= 16)        # every level the tree holds
        pyr = PR.packet_planes(approx, Xc, 4, wavelet, bands, levels)
        assert len(pyr) == levels
        P0 = C.TensorXf(dr.gather(C.Float, pyr[0].array,
                                  dr.arange(C.UInt32, 4 * f.height * f.width)),
                        shape=(4, f.height, f.width))
        ref = mip_chain(P0, levels, wavelet)
        for lev in range(1, levels):
            n = 4 * (f.height >> lev) * (f.width >> lev)
            got = dr.gather(C.Float, pyr[lev].array, dr.arange(C.UInt32, n))
            assert float(dr.max(dr.abs(got - ref[lev].array), axis=None)[0]) <= \
                1e-5 * float(dr.max(dr.abs(ref[lev].array), axis=None)[0])
    # kinds that store images have no packets
    assert PR.decode_packets(open_pwt(files["ptm-rgb"]).kind, [0], [0]) is None


def test_packet_gram_is_exact_for_haar():
    """Haar packets are orthonormal: the packets' Gram is the planes' Gram."""
    from pwt_mitsuba import wavelets as W
    x = C.TensorXf(dr.sin(C.Float(dr.arange(C.UInt32, 3 * 16 * 16)) * 0.37),
                   shape=(3, 16, 16, 1))
    c = W.wp_decompose(x, "haar", 2)
    Xc = C.TensorXf(c.array, shape=(1, 3, 16 * 16))
    X = C.TensorXf(x.array, shape=(1, 3, 256))
    Gp = PR.packet_gram(Xc, "haar", (16, 4, 4))
    G = PR.gram(X)
    assert float(dr.max(dr.abs(Gp.array - G.array), axis=None)[0]) <= 1e-4 * float(
        dr.max(dr.abs(G.array), axis=None)[0])


def test_quantise_covers_every_level():
    """One range per plane over all mip levels; levels decode within a step."""
    a = C.TensorXf(C.Float([0.0, 1.0, 2.0, 3.0, -1.0, -1.0, 5.0, 5.0]), shape=(2, 2, 2))
    b = C.TensorXf(C.Float([4.0, -2.0]), shape=(2, 1, 1))            # leaves level 0's range
    q, lo, s = PR.quantise([a, b])
    assert lo == [0.0, -2.0] and s == [4.0, 7.0]
    for t, ref in zip(q, (a, b)):
        j = dr.arange(C.UInt32, dr.width(t.array)) // (t.shape[1] * t.shape[2])
        back = dr.gather(C.Float, C.Float(lo), j) + dr.gather(C.Float, C.Float(s), j) * \
            t.array / PR.UNORM
        assert float(dr.max(dr.abs(back - ref.array), axis=None)[0]) <= 7.0 / 255 / 2 + 1e-6


def _measured_points(f, n=160, seed=3):
    """(uv, wi, wo) at texel centres and measured directions."""
    import random
    rng = random.Random(seed)

    def vec(d, i):
        th, ph = math.radians(d.theta[i]), math.radians(d.phi[i])
        return (math.sin(th) * math.cos(ph), math.sin(th) * math.sin(ph), math.cos(th))
    pts = []
    for _ in range(n):
        x, y = rng.randrange(f.width), rng.randrange(f.height)
        pts.append((((x + 0.5) / f.width, (y + 0.5) / f.height),
                    vec(f.view_dirs, rng.randrange(f.n_views)),
                    vec(f.light_dirs, rng.randrange(f.n_lights))))
    return pts


def _rms(a, b):
    se = sum((x - y) ** 2 for p, q in zip(a, b) for x, y in zip(p, q))
    ref = sum(y * y for q in b for y in q)
    return math.sqrt(se / ref)


@pytest.mark.parametrize("name", ["pwt", "glossy", "ptm-rgb", "pca"])
def test_principal_store_matches_the_file_at_measured_directions(variant, files, name):
    """Bilinear lookups at texel centres and measured directions: the principal store
    returns the file's values up to its truncation and 8-bit rounding (rank 16 of the
    glossy data: < 2 %; the rank-2 analytic data at the file's rank: < 0.5 %)."""
    import mitsuba as mi
    path = files[name]
    f = open_pwt(path)
    pts = _measured_points(f, 40 if variant == "scalar_rgb" else 400)
    rank = {"rank": 16} if name == "glossy" else {}
    a = mi.load_dict({"type": "pwt", "filename": path, "filter_type": "bilinear", **rank})
    b = mi.load_dict({"type": "pwt", "filename": path, "filter_type": "bilinear",
                      "store": "coefficients"})
    assert a.store_kind == "principal" and b.store_kind == "coefficients"
    assert "principal (rank" in str(a) and "coefficients" in str(b)
    ea, eb = eval_points(a, pts), eval_points(b, pts)
    err = _rms(ea, eb)
    assert err < (0.02 if name == "glossy" else 0.005), err
    if name != "glossy":
        assert err > 1e-6                               # 8-bit planes: not the same store
    nbytes = PR.store_bytes(a.rank, f.n_views, f.n_lights, f.height, f.width, a.levels)
    if variant == "scalar_rgb":                     # host arrays: no packet padding
        assert 0 < a.texture_bytes() <= nbytes
    else:
        assert a.texture_bytes() == nbytes


@pytest.mark.parametrize("name", ["glossy", "deep"])
def test_principal_mip_levels_are_the_coefficient_levels_projected(variant, files, name):
    """A coarse level (``mip_bias``) of the principal store is the rank-k projection of the
    coefficient store's level: the pyramid commutes with the planes' rotation (``deep``:
    the levels the packet tree holds are taken from the synthesis, the rest by analysis)."""
    import mitsuba as mi
    path = files[name]
    f = open_pwt(path)
    pts = [((0.3 + 0.5 * (i % 7) / 7, 0.2 + 0.6 * (i % 5) / 5), p[1], p[2])
           for i, p in enumerate(_measured_points(f, 30 if variant == "scalar_rgb" else 200))]
    for bias in (1.0, 3.0):
        a = mi.load_dict({"type": "pwt", "filename": path, "filter_type": "bilinear",
                          "mip_bias": bias, "rank": 16})
        b = mi.load_dict({"type": "pwt", "filename": path, "filter_type": "bilinear",
                          "mip_bias": bias, "store": "coefficients"})
        assert _rms(eval_points(a, pts), eval_points(b, pts)) < 0.01


def test_stochastic_is_unbiased_for_the_principal_store(variant, files):
    """``filter_type`` stochastic: the mean over many lookups (different ``si.p``) is the
    bilinear value."""
    import mitsuba as mi
    if variant == "scalar_rgb":
        pytest.skip("a mean over many lanes: JIT variants")
    path = files["glossy"]
    bil = mi.load_dict({"type": "pwt", "filename": path, "filter_type": "bilinear"})
    sto = mi.load_dict({"type": "pwt", "filename": path, "filter_type": "stochastic"})
    n = 1 << 16
    ctx = mi.BSDFContext()
    for uv, wi, wo in [((0.31, 0.62), (0.3, 0.2, 0.93), (-0.2, 0.4, 0.89)),
                       ((0.77, 0.13), (-0.5, 0.1, 0.86), (0.1, -0.3, 0.95))]:
        si = make_si(mi.Point2f(*uv), mi.Vector3f(*dr.normalize(mi.Vector3f(*wi))), n)
        si.p = mi.Point3f(dr.arange(mi.Float, n) * 1e-3, 0.0, 0.0)
        wv = dr.normalize(mi.Vector3f(*wo))
        m = sto.eval(ctx, si, wv)
        r = bil.eval(ctx, make_si(mi.Point2f(*uv), dr.normalize(mi.Vector3f(*wi))), wv)
        for c in range(3):
            mean = dr.mean(m[c])[0]
            ref = r[c][0]
            assert abs(mean - ref) < 0.02 * ref + 1e-4, (c, mean, ref)


def test_encoder_chooses_the_rank_within_the_budget(files, tmp_path):
    """The report's render choice: the rank is the smallest within 5 % of the file's RMSE
    that fits; the header records it, the BSDF uses it; a smaller budget gives a smaller
    store; a budget below the smallest store is refused in one line."""
    import mitsuba as mi
    mi.set_variant("scalar_rgb")
    import pwt_mitsuba
    pwt_mitsuba.register()
    rep = files["glossy_report"]["render"]
    assert rep["store"] == "principal" and rep["rank"] in PR.RANKS
    assert rep["bytes_per_texel_view"] <= RENDER_BUDGET
    f = open_pwt(files["glossy"])
    assert f.render_rank == rep["rank"] and f.render["store"] == "principal"
    ranks = rep["ranks"]
    for r in PR.RANKS:
        assert ranks[str(r)]["bytes_per_texel_view"] == pytest.approx(
            render_bytes_per_texel_view(r, f.n_lights, f.height, f.width, rep["mip_levels"]))
    fits = [r for r in PR.RANKS if ranks[str(r)]["bytes_per_texel_view"] <= RENDER_BUDGET]
    within = [r for r in fits if ranks[str(r)]["estimated_rmse_ratio"] <= rep["tolerance"]]
    assert rep["rank"] == (within[0] if within else fits[-1])
    b = mi.load_dict({"type": "pwt", "filename": files["glossy"]})
    assert b.rank == rep["rank"] and "the file's" in str(b)
    # a tighter budget: no more bytes
    small = encode_pwt(files["glossy_btf"], str(tmp_path / "s.pwt"), target=Target("ratio", 0.5),
                       progress=False, render_budget=ranks["4"]["bytes_per_texel_view"] + 0.01)
    assert small["render"]["rank"] == 4
    with pytest.raises(BTFError, match="render budget of 1 B per texel and view is below"):
        encode_pwt(files["glossy_btf"], str(tmp_path / "t.pwt"), target=Target("ratio", 0.5),
                   progress=False, render_budget=1.0)
    assert not (tmp_path / "t.pwt").exists()


def test_plan_render_of_a_coarser_file_needs_no_larger_rank(files):
    """The rank follows the file's own error: at a fifth of the bytes it is not larger."""
    import tempfile
    import os
    g = files["glossy_btf"]
    hi = files["glossy_report"]["render"]
    with tempfile.TemporaryDirectory() as d:
        lo = encode_pwt(g, os.path.join(d, "lo.pwt"), target=Target("ratio", 0.1),
                        progress=False)["render"]
    assert lo["rank"] <= hi["rank"]
    assert lo["bytes"] <= hi["bytes"]


def _rewrite_header(path, out, change):
    data = open(path, "rb").read()
    n_views = len(open_pwt(path).view_dirs)
    magic, version, header, blocks = split_container(data, n_views)
    h = json.loads(zlib.decompress(header))
    change(h)
    out.write_bytes(join_container(magic, version, zlib.compress(json.dumps(h).encode()),
                                   blocks))
    return str(out)


@pytest.mark.parametrize("field, match", [
    ({"store": "principal", "rank": 6, "version": 1}, "rank 6 is not one of 4, 8, 12, 16"),
    ({"store": "principal", "rank": 8, "version": 9}, "version 9 is not supported"),
    ({"store": "planes", "rank": 8, "version": 1}, "unknown store 'planes'"),
    ([8], "must be an object"),
    ({"store": "principal", "rank": True, "version": 1}, "rank True is not one of"),
])
def test_bad_render_fields_are_refused_in_one_line(files, tmp_path, field, match):
    p = _rewrite_header(files["pwt"], tmp_path / "bad.pwt", lambda h: h.update(render=field))
    with pytest.raises(BTFError, match=match) as e:
        open_pwt(p)
    assert "bad.pwt" in str(e.value) and "\n" not in str(e.value)


def test_older_files_load_at_the_default_rank(variant, files, tmp_path):
    """A file without the ``render`` field (written before it existed) renders from
    principal planes of the default rank."""
    import mitsuba as mi
    p = _rewrite_header(files["glossy"], tmp_path / "old.pwt", lambda h: h.pop("render"))
    f = open_pwt(p)
    assert f.render is None and f.render_rank == PR.DEFAULT_RANK
    b = mi.load_dict({"type": "pwt", "filename": p})
    assert b.rank == PR.DEFAULT_RANK and "the file names none" in str(b)


def test_store_and_rank_parameters(variant, files):
    """``store``: ``auto`` renders linear kinds from principal planes and ``ptm-lrgb`` from
    its coefficients; ``principal`` on ``ptm-lrgb``, an unknown store or rank: one line."""
    import mitsuba as mi
    b = mi.load_dict({"type": "pwt", "filename": files["ptm-lrgb"]})
    assert b.store_kind == "coefficients"
    for props, match in ((dict(store="principal"), "needs a kind whose value is linear"),):
        with pytest.raises(Exception, match=match):
            mi.load_dict({"type": "pwt", "filename": files["ptm-lrgb"], **props})
    for props, match in ((dict(store="planes"), "store must be one of auto, principal, "
                                                "coefficients"),
                         (dict(rank=5), "rank must be 0 .the file's. or one of 4, 8, 12, 16")):
        with pytest.raises(Exception, match=match):
            mi.load_dict({"type": "pwt", "filename": files["pwt"], **props})
    b = mi.load_dict({"type": "pwt", "filename": files["glossy"], "rank": 16})
    assert b.rank == 16 and "asked for" in str(b)


def test_plan_render_refuses_a_bad_budget(files):
    f = open_pwt(files["pwt"])
    for bad in (0.0, -1.0, float("nan"), "16"):
        with pytest.raises(BTFError, match="render budget must be a positive number"):
            plan_render(f.header, [], 1.0, budget=bad, path="x.pwt")


def test_cli_reports_the_render_store(files, tmp_path, capsys):
    """``pwt-encode`` prints the render store's bytes and rank, takes ``--render-budget``
    (refused in one line below the smallest store); ``pwt-info`` shows the store."""
    from conftest import cli
    from pwt_mitsuba.formats import write_btf
    src = tmp_path / "g.rbtf"
    write_btf(files["glossy_btf"], str(src))
    out = tmp_path / "g.pwt"
    from encoder.cli import encode, info
    assert encode.main([str(src), "-o", str(out), "--ratio", "0.5", "--quiet"]) == 0
    line = capsys.readouterr().out
    assert "render store" in line and "B per texel and view, rank" in line
    rc, err = cli("encode", [str(src), "-o", str(tmp_path / "x.pwt"), "--quiet",
                             "--render-budget", "1"], capsys)
    assert rc == 2 and "render budget of 1 B per texel and view is below" in err
    assert not (tmp_path / "x.pwt").exists()
    with pytest.raises(SystemExit) as e:
        info.main([str(out), "--no-range"])
    assert e.value.code == 0 and "principal planes, rank" in capsys.readouterr().out
    from encoder.info import describe
    rs = describe(str(out), with_range=False)["render_store"]
    f = open_pwt(str(out))
    assert rs["store"] == "principal" and rs["rank"] == f.render_rank
    assert rs["rank_source"] == "file"
    assert rs["bytes"] == PR.store_bytes(f.render_rank, f.n_views, f.n_lights, f.height,
                                         f.width, rs["mip_levels"])
