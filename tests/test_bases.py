"""Per-subband light bases: polynomials vs the view's tabulated principal light functions.

Covers the encoder's ``--basis poly|pca|auto``, the version-2 ``.pwt`` blocks
(and loading version-1 files), ``pwt-info``'s per-subband report, the host
barycentric interpolation the decoder uses, and the plugin's evaluation of
tabulated functions (agreement with the decoder, continuity across triangle
edges of the measured lights).
"""

from __future__ import annotations

import json
import math
import os

import drjit as dr
import pytest

from conftest import channel as _c, eval_points, make_si as _si
from pwt_mitsuba import compute as C
from pwt_mitsuba.btf import FunctionBTF
from pwt_mitsuba.dirmap import DirectionMap
from pwt_mitsuba.directions import Directions
from pwt_mitsuba.errors import BTFError
from pwt_mitsuba.pwtfile import open_pwt
from encoder.evaluate import evaluate
from encoder.pwt import Target, encode_pwt
from conftest import RINGS, glossy_btf, poly_btf

DATA = os.path.join(os.path.dirname(__file__), "data")


def low_rank_btf(size=16, rank=3, rings=RINGS, n_views=3):
    """value(l, x) = sum_j f_j(l) g_j(x): light functions f_j that no low-degree
    polynomial follows (narrow lobes around three light directions)."""
    lights = Directions.from_rings(rings)
    views = Directions((0.0, 30.0, 45.0)[:n_views], (0.0, 90.0, 200.0)[:n_views])
    xyz = lights.xyz()
    centres = [xyz[3], xyz[17], xyz[30]]
    F = []
    for j in range(rank):
        cx, cy, cz = centres[j % 3]
        F.append([math.exp(8.0 * ((x * cx + y * cy + z * cz) - 1.0)) for x, y, z in xyz])
    nl = len(lights)
    Ft = C.Float([F[j][l] for l in range(nl) for j in range(rank)])

    def view(i):
        p = dr.arange(C.UInt32, nl * size * size * 3)
        t = (p // 3) % (size * size)
        c = p % 3
        l_ = p // (3 * size * size)
        out = dr.zeros(C.Float, dr.width(p))
        for j in range(rank):
            g = 0.5 + 0.4 * dr.sin(C.Float(t) * (0.21 + 0.13 * j) + C.Float(c) * (0.7 + j) + i)
            out += g * dr.gather(C.Float, Ft, l_ * rank + j)
        return C.TensorXf(out, shape=(nl, size, size, 3))

    return FunctionBTF(view, views, lights, size, size, name="lowrank")


def _bases(f):
    return [b for i in range(f.n_views) for b in f.kind.bases(i)]


def test_pca_recovers_a_low_rank_light_basis(tmp_path):
    b = low_rank_btf()
    out = tmp_path / "lr.pwt"
    rep = encode_pwt(b, out, target=Target("rmse", 2e-4), basis="pca", pca_components=3,
                     depth=1, progress=False)
    f = open_pwt(out)
    ev = evaluate(b, f)
    assert ev["rmse"] <= 2e-4 and abs(ev["rmse"] - rep["rmse"]) < 1e-6
    used = _bases(f)
    assert all(x == "pruned" or x.startswith("pca") for x in used)
    assert max(int(x[3:]) for x in used if x != "pruned") <= 3
    # polynomials cannot follow the lobes: the best degree-6 fit stays far above
    with pytest.raises(BTFError, match="cannot reach"):
        encode_pwt(b, tmp_path / "p.pwt", target=Target("rmse", 2e-4), basis="poly",
                   max_degree=6, depth=1, progress=False)


def test_pca_quantisation_precision(tmp_path):
    """Rank-3 data, 3 functions, fine step: the error is the coefficient and int16
    function quantisation only (far below the data's scale)."""
    b = low_rank_btf(rank=3)
    out = tmp_path / "lr.pwt"
    encode_pwt(b, out, target=Target("psnr", 90.0), basis="pca", pca_components=3,
               bits=24, depth=1, progress=False)
    ev = evaluate(b, open_pwt(out))
    assert ev["psnr"] >= 90.0 and ev["rmse"] < 5e-5


def test_auto_picks_polynomials_for_polynomial_data(tmp_path):
    b = poly_btf(size=16, degree=3)
    out = tmp_path / "p.pwt"
    rep = encode_pwt(b, out, target=Target("psnr", 50.0), basis="auto", max_degree=3,
                     depth=1, progress=False)
    f = open_pwt(out)
    used = _bases(f)
    assert rep["basis_use"]["pca"] == 0 and not any(x.startswith("pca") for x in used)
    assert sum(x.startswith("poly") for x in used) > 0
    assert all(f.kind.pca_functions(i)[0] == 0 for i in range(f.n_views))  # no functions stored


def test_auto_beats_poly_on_glossy_data_and_poly_mode_has_no_tables(tmp_path):
    b = glossy_btf(size=32, n_views=3, gloss=60.0)
    res = {}
    for basis in ("poly", "auto"):
        out = tmp_path / f"{basis}.pwt"
        rep = encode_pwt(b, out, target=Target("ratio", 0.25), basis=basis, max_degree=4,
                         progress=False)
        assert rep["bytes"] <= rep["budget_bytes"]
        res[basis] = evaluate(b, open_pwt(out))["rmse"]
    assert res["auto"] < 0.5 * res["poly"], res          # measured: 0.0118 vs 0.0325
    f = open_pwt(tmp_path / "poly.pwt")
    assert f.kind.pca_max == 0 and f.header["basis_mode"] == "poly"


def test_stopping_criteria_hold_with_tabulated_bases(tmp_path):
    b = glossy_btf(size=16, n_views=3, gloss=60.0)
    rep = encode_pwt(b, tmp_path / "s.pwt", target=Target("size", 30000), basis="auto",
                     max_degree=3, progress=False)
    assert rep["bytes"] <= 30000
    rep = encode_pwt(b, tmp_path / "q.pwt", target=Target("psnr", 35.0), basis="auto",
                     max_degree=3, progress=False)
    ev = evaluate(b, open_pwt(tmp_path / "q.pwt"))
    assert ev["psnr"] >= 35.0 - 1e-6 and abs(ev["rmse"] - rep["rmse"]) < 1e-6
    rep = encode_pwt(b, tmp_path / "e.pwt", target=Target("energy", 0.99), basis="pca",
                     progress=False)
    assert rep["energy"] >= 0.99
    with pytest.raises(BTFError, match="principal light functions alone"):
        encode_pwt(b, tmp_path / "f.pwt", target=Target("energy", 0.99999), basis="pca",
                   pca_components=2, progress=False)


def test_version1_file_still_loads():
    ref = json.load(open(os.path.join(DATA, "v1-leather16-fast13.json")))
    f = open_pwt(os.path.join(DATA, ref["file"]))
    assert f.summary()["format_version"] == 1 and f.kind.pca_max == 0
    v = f.view(ref["view"]).array
    assert abs(float(dr.sum(v)[0]) - ref["measured_sum"]) < 1e-3
    assert abs(float(dr.sum(v * v)[0]) - ref["measured_sumsq"]) < 1e-4
    e = f.eval_view(ref["view"], Directions(tuple(ref["probe_theta"]), tuple(ref["probe_phi"])))
    assert abs(float(dr.sum(e.array)[0]) - ref["probe_sum"]) < 1e-3
    for a, b in zip(e.array[:6], ref["probe_first"]):
        assert abs(float(a) - b) < 1e-5
    assert all(x.startswith("poly") or x == "pruned" for x in f.kind.bases(0))


def test_corrupt_basis_table_is_reported(tmp_path):
    b = low_rank_btf(n_views=1)
    out = tmp_path / "c.pwt"
    encode_pwt(b, out, target=Target("ratio", 0.5), basis="pca", pca_components=3, depth=1,
               progress=False)
    f = open_pwt(out)
    blob = f.kind.payload(0)
    n3 = 4 * 3
    bad = bytearray(blob)
    bad[n3] = 9                      # subband 0 channel 0 claims 9 functions of at most 3
    with pytest.raises(BTFError, match="tabulated functions"):
        f.kind.tables(0, bytes(bad))
    bad = bytearray(blob)
    bad[2 * n3] = 200                # more functions than the header's pca_max
    with pytest.raises(BTFError, match="header allows"):
        f.kind.tables(0, bytes(bad))
    with pytest.raises(BTFError, match="too short"):
        f.kind.tables(0, bytes(blob[:2 * n3 + 5]))


def test_info_reports_bases_per_subband(tmp_path, capsys):
    from encoder.cli.info import main
    from encoder.info import describe
    b = low_rank_btf(n_views=2)
    out = tmp_path / "i.pwt"
    encode_pwt(b, out, target=Target("ratio", 0.5), basis="pca", pca_components=3, depth=1,
               progress=False)
    s = describe(out, with_range=False)
    sb = s["subband_bases"]
    assert len(sb) == 2 and set(sb[0]["bases"]) == {"a", "h", "v", "d"}
    assert sum(v["counts"]["pca"] for v in sb) > 0
    with pytest.raises(SystemExit):
        main([str(out), "--no-range", "--bases"])
    text = capsys.readouterr().out
    assert "principal light functions" in text and "pca" in text


def test_host_barycentric_weights_match_plugin_tables():
    """DirectionMap.weights (decoder) and DirectionTables.weights (plugin) agree."""
    import mitsuba as mi
    mi.set_variant("scalar_rgb")
    from pwt_mitsuba.plugins.dirtables import DirectionTables
    d = Directions.from_rings(RINGS)
    m = DirectionMap(d)
    t = DirectionTables(m)
    pts = [(0.9 * math.cos(a) * r, 0.9 * math.sin(a) * r)
           for a, r in ((0.3, 0.1), (1.7, 0.5), (2.9, 0.75), (4.4, 0.95), (5.5, 1.3))]
    for (u, v), (idx, w) in zip(pts, m.weights(pts)):
        (i0, i1, i2), (w0, w1, w2) = t.weights(mi.Float(u), mi.Float(v))
        host = {i: 0.0 for i in idx}
        for i, wi in zip(idx, w):
            host[i] += wi
        plug = {}
        for i, wi in ((i0, w0), (i1, w1), (i2, w2)):
            plug[int(i)] = plug.get(int(i), 0.0) + float(wi)
        for i in set(host) | set(plug):
            assert abs(host.get(i, 0.0) - plug.get(i, 0.0)) < 1e-4
        assert abs(sum(w) - 1.0) < 1e-12 and min(w) >= 0.0


@pytest.fixture(scope="module")
def mixed_file(tmp_path_factory):
    """A file whose views use both polynomial and tabulated subbands."""
    b = glossy_btf(size=8, n_views=7, gloss=40.0)
    p = str(tmp_path_factory.mktemp("basis") / "mixed.pwt")
    encode_pwt(b, p, target=Target("ratio", 0.5), basis="auto", max_degree=3, depth=1,
               pca_components=4, progress=False)
    f = open_pwt(p)
    used = _bases(f)
    assert any(x.startswith("pca") for x in used) and any(x.startswith("poly") for x in used)
    return p, b


def test_plugin_matches_decoder_with_tabulated_bases(variant, mixed_file):
    import mitsuba as mi
    path, b = mixed_file
    dec = open_pwt(path)
    # bilinear: the exact value the decoder's is compared with; the coefficient store
    # evaluates the file's light functions between the measured lights too
    bsdf = mi.load_dict({"type": "pwt", "filename": path, "filter_type": "bilinear",
                         "store": "coefficients"})
    vd = b.view_dirs.xyz()
    # measured lights, and unmeasured ones (barycentric interpolation of the tables)
    probe = Directions((12.0, 33.0, 51.0, 68.0), (40.0, 170.0, 250.0, 330.0))
    points, want = [], []              # (uv, wi, wo) and the decoder's value per channel
    for vi in (0, 3, 6):
        for lights, rec in ((b.light_dirs, dec.view(vi).array),
                            (probe, dec.eval_view(vi, probe).array)):
            ld = lights.xyz()
            for li in range(0, len(lights), max(1, len(lights) // 8)):
                for x, y in ((0, 0), (5, 3)):
                    points.append((((x + 0.5) / 8, (y + 0.5) / 8), vd[vi], ld[li]))
                    want.append([max(float(rec[((li * 8 + y) * 8 + x) * 3 + c]), 0.0)
                                 for c in range(3)])
    got = eval_points(bsdf, points)
    worst = max(abs(g - w) for gs, ws in zip(got, want) for g, w in zip(gs, ws))
    peak = max(w for ws in want for w in ws)
    assert peak > 0.1 and worst < 3e-3 * max(1.0, peak), worst
    assert "tabulated_functions = 4" in str(bsdf)


def test_plugin_tabulated_bases_are_continuous_across_edges(mixed_file):
    """Sweep the light along circles that cross many triangle edges of the measured
    lights: consecutive values differ by no more than the slope allows."""
    import mitsuba as mi
    mi.set_variant("llvm_ad_rgb" if dr.has_backend(dr.JitBackend.LLVM) else "scalar_rgb")
    import pwt_mitsuba
    pwt_mitsuba.register()
    path, b = mixed_file
    # bilinear: continuity is a property of the blended value (stochastic estimates jump)
    bsdf = mi.load_dict({"type": "pwt", "filename": path, "filter_type": "bilinear"})
    ctx = mi.BSDFContext()
    n = 4000
    for theta in (25.0, 47.0, 62.0):
        st = math.sin(math.radians(theta))
        phis = [2 * math.pi * k / n for k in range(n + 1)]
        wo = [(st * math.cos(p), st * math.sin(p), math.cos(math.radians(theta))) for p in phis]
        if dr.is_jit_v(mi.Float):
            si = _si(mi.Point2f(dr.full(mi.Float, 0.3, n + 1), dr.full(mi.Float, 0.6, n + 1)),
                     mi.Vector3f(*b.view_dirs.xyz()[2]), n + 1)
            val = bsdf.eval(ctx, si, mi.Vector3f([w[0] for w in wo], [w[1] for w in wo],
                                                 [w[2] for w in wo]))
            v = [float(x) for x in val[0]]
        else:
            v = [_c(bsdf.eval(ctx, _si((0.3, 0.6), b.view_dirs.xyz()[2]), mi.Vector3f(*w)), 0)
                 for w in wo]
        d = [abs(v[k + 1] - v[k]) for k in range(n)]
        d_sorted = sorted(d)
        typical = d_sorted[int(0.9 * n)]
        rng = max(v) - min(v)
        assert rng > 1e-3
        # a jump would stand far above the 90th percentile step of a piecewise-smooth curve
        assert max(d) <= 8.0 * typical + 2e-3 * rng, (theta, max(d), typical, rng)


def test_holdout_interpolation_floor_matches_a_direct_computation():
    from encoder.evaluate import holdout_interpolation_floor, holdout_split
    b = low_rank_btf(size=4, n_views=1)
    res = holdout_interpolation_floor(b, 0.2)
    kept, held = holdout_split(b.n_lights, 0.2)
    d = b.light_dirs
    sub = Directions(tuple(d.theta[j] for j in kept), tuple(d.phi[j] for j in kept))
    hd = Directions(tuple(d.theta[j] for j in held), tuple(d.phi[j] for j in held))
    y = C.to_numpy(b.view(0).array).reshape(b.n_lights, -1)
    sse = 0.0
    for h, (idx, w) in zip(held, DirectionMap(sub).weights(hd.paraboloid())):
        pred = sum(wk * y[kept[i]] for i, wk in zip(idx, w))
        sse += float(((y[h] - pred) ** 2).sum())
    want = math.sqrt(sse / (len(held) * y.shape[1]))
    assert res["held_out_lights"] == held and abs(res["rmse"] - want) < 1e-5 * max(want, 1e-3)
    assert res["rmse"] > 1e-3                                 # the lobes are not interpolable


def test_max_planes_caps_what_the_plugin_stores(tmp_path):
    """--max-planes: the file's bands use at most N (function, channel) planes, the plugin
    stores no more, size and quality targets still hold, and fewer planes cost error."""
    import mitsuba as mi
    import pwt_mitsuba
    b = glossy_btf(size=16, n_views=3, gloss=60.0)
    free = encode_pwt(b, tmp_path / "free.pwt", target=Target("ratio", 0.5), max_degree=3,
                      progress=False)
    assert free["planes"] > 8 and "plane_limit" not in free
    rm = {}
    for n in (8, 3):
        out = tmp_path / f"p{n}.pwt"
        rep = encode_pwt(b, out, target=Target("ratio", 0.5), max_degree=3, max_planes=n,
                         progress=False)
        assert rep["planes"] <= n and rep["plane_limit"]["planes"] <= n
        from encoder.info import describe
        assert describe(out, with_range=False)["render_planes"]["planes"] == rep["planes"]
        assert rep["bytes"] <= rep["budget_bytes"]
        ev = evaluate(b, open_pwt(out))
        assert abs(ev["rmse"] - rep["rmse"]) < 1e-6
        rm[n] = ev["rmse"]
        mi.set_variant("scalar_rgb")
        pwt_mitsuba.register()
        bsdf = mi.load_dict({"type": "pwt", "filename": str(out)})
        assert len(bsdf.plane_ids) <= n
    assert free["rmse"] <= rm[8] * (1 + 1e-3) and rm[8] < rm[3], (free["rmse"], rm)
    rep = encode_pwt(b, tmp_path / "q.pwt", target=Target("psnr", 30.0), max_degree=3,
                     max_planes=6, progress=False)
    assert rep["psnr"] >= 30.0 - 1e-6 and rep["planes"] <= 6
    with pytest.raises(BTFError, match="--max-planes 0 must be 'auto' or at least 1"):
        encode_pwt(b, tmp_path / "z.pwt", target=Target("ratio", 0.5), max_planes=0,
                   progress=False)
    # auto: drops only what costs (almost) nothing
    rep = encode_pwt(b, tmp_path / "a.pwt", target=Target("ratio", 0.5), max_degree=3,
                     max_planes="auto", progress=False)
    assert rep["planes"] <= free["planes"] and rep["plane_limit"]["max_planes"] == "auto"
    assert rep["rmse"] <= free["rmse"] * 1.01 and rep["bytes"] <= rep["budget_bytes"]
