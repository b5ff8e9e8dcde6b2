"""The principal subspace stored in a file's header (issue 27, goal 4): the encoder's
columns, the plugin's one-pass build from them, the room a size budget keeps for them,
and bad ``rotation`` fields."""

from __future__ import annotations

import base64
import json
import zlib

import numpy as np
import pytest

from conftest import eval_points, join_container, split_container
from encoder import render_plan as RP
from encoder.pwt import Target, encode_pwt
from pwt_mitsuba import compute as C
from pwt_mitsuba import principal as PR
from pwt_mitsuba.errors import BTFError
from pwt_mitsuba.pwtfile import open_pwt
from test_principal import _glossy, _measured_points, _rms


@pytest.fixture(scope="module")
def rotated(tmp_path_factory):
    """The glossy BTF (16^2, depth 2: 4 x 4 subbands, where the packets' Gram is
    furthest from the exact one) encoded with and without the stored subspace; the
    share is raised so that a small file keeps it, the render budget so that rank 8
    fits."""
    from pwt_mitsuba.plugins.mipmaps import max_levels
    d = tmp_path_factory.mktemp("rotation")
    g = _glossy()
    out = {"btf": g}
    # rank 8 fits, 12 does not (so that a rank above the file's can be asked for)
    budget = RP.render_bytes_per_texel_view(8, g.n_lights, g.height, g.width,
                                            max_levels(g.height, g.width)) + 0.01
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(RP, "ROTATION_SHARE", 4.0)
        for name, opts in (("ratio", dict(target=Target("ratio", 0.5))),
                           ("psnr", dict(target=Target("psnr", 34.0)))):
            out[name] = str(d / f"{name}.pwt")
            out[name + "_report"] = encode_pwt(g, out[name], depth=2, render_budget=budget,
                                               progress=False, **opts)
    out["plain"] = str(d / "plain.pwt")          # the default share: too small to keep it
    out["plain_report"] = encode_pwt(g, out["plain"], target=Target("ratio", 0.5), depth=2,
                                     render_budget=budget, progress=False)
    return out


@pytest.fixture(scope="module")
def rotated_range(tmp_path_factory):
    """The same glossy BTF encoded by the range coder with its subspace stored (the
    share raised as in :func:`rotated`)."""
    from pwt_mitsuba.plugins.mipmaps import max_levels
    d = tmp_path_factory.mktemp("rotation-range")
    g = _glossy()
    budget = RP.render_bytes_per_texel_view(8, g.n_lights, g.height, g.width,
                                            max_levels(g.height, g.width)) + 0.01
    out = {"btf": g, "path": str(d / "range.pwt")}
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(RP, "ROTATION_SHARE", 4.0)
        out["report"] = encode_pwt(g, out["path"], target=Target("ratio", 0.5), depth=2,
                                   render_budget=budget, coder="range", progress=False)
    return out


def _without_rotation(path, out):
    """``path`` with its ``render`` field at version 1 (the same rank, no subspace)."""
    data = open(path, "rb").read()
    f = open_pwt(path)
    magic, version, header, blocks = split_container(data, f.n_views)
    h = json.loads(zlib.decompress(header))
    h["render"] = {"store": "principal", "rank": h["render"]["rank"], "version": 1}
    out.write_bytes(join_container(magic, version, zlib.compress(json.dumps(h).encode()),
                                   blocks))
    return str(out)


def test_the_encoder_stores_the_subspace_when_it_fits(rotated):
    """The report says where the subspace went; the header holds ``rank`` float16 columns
    over every plane (version 2); a size target stays within its budget with them; the
    default share keeps a small file's header free of them (its load is fast anyway)."""
    for name in ("ratio", "psnr"):
        rep = rotated[name + "_report"]
        assert rep["render"]["rotation_note"].startswith("stored: "), (name, rep["bytes"], rep["render"]["rotation_note"])
        f = open_pwt(rotated[name])
        k = f.render_rank
        assert f.render["version"] == 2 and f.render["rotation"]["columns"] == k
        n_planes = f.kind.plane_layout()["n_planes"]
        assert tuple(f.render_rotation.shape) == (f.n_views, n_planes, k)
        # each column scaled to a largest magnitude of 1, exactly representable
        W = C.to_numpy(f.render_rotation.array, "float64").reshape(f.n_views, n_planes, k)
        assert abs(W).max(axis=1).max() == 1.0
    rep = rotated["ratio_report"]
    assert rep["bytes"] <= rep["budget_bytes"]
    assert rep["render"]["rotation_reserve"] == PR.rotation_bytes(
        open_pwt(rotated["ratio"]).n_views, n_planes, PR.DEFAULT_RANK)
    plain = rotated["plain_report"]["render"]
    assert plain["rotation_reserve"] == 0 and plain["rotation_note"].startswith("not stored")
    f = open_pwt(rotated["plain"])
    assert f.render["version"] == 1 and f.render_rotation is None


def test_the_stored_subspace_is_what_the_encoder_measured(rotated):
    """The columns the file holds give, with the views' system, exactly the truncation
    energy the render plan chose the rank by (so its estimate is the store's), and it
    is no more than the load-time solve's (the exact Gram's subspace, not the packets')."""
    f = open_pwt(rotated["ratio"])
    rep = rotated["ratio_report"]["render"]
    k = f.render_rank
    views = list(range(f.n_views))
    ids = list(range(f.kind.plane_layout()["n_planes"]))
    chunk = PR.read_chunk(f.kind, views, ids)
    X = PR.synthesise(*chunk.packets)
    G = PR.gram(X)
    means, texels = chunk.means()
    pr = PR.solve_rotation(chunk.A, f.render_rotation, means, texels, G=G)
    assert pr.residual(k) == pytest.approx(rep["ranks"][str(k)]["residual"], rel=1e-6)
    solved = chunk.solve(G_eval=G)
    assert pr.residual(k) <= solved.residual(k) * 1.0001
    # U = cholqr(A W): orthonormal columns
    U = C.to_numpy(pr.U.array, "float64").reshape(pr.U.shape)
    for v in (0, f.n_views - 1):
        gram = U[v].T @ U[v]
        assert abs(gram - np.eye(k)).max() < 1e-9


def _refuse_two_pass(*args, **kw):
    """In place of ``principalstore._build``: the load-time solve must not run."""
    raise AssertionError("the two-pass build ran")


def test_the_plugin_builds_the_store_in_one_pass(variant, rotated, tmp_path, monkeypatch):
    """A file with its subspace loads without the two-pass solve; its store returns the
    file's values as closely as the solved one does (closer: the exact Gram's
    subspace); a ``rank`` above the file's solves at load, one at or below it reads the
    stored columns (nested: the first ``k`` serve rank ``k``)."""
    import mitsuba as mi
    from pwt_mitsuba.plugins import principalstore as PS
    path = rotated["ratio"]
    f = open_pwt(path)
    k = f.render_rank
    assert k == 8
    pts = _measured_points(f, 40 if variant == "scalar_rgb" else 400)
    ref = eval_points(mi.load_dict({"type": "pwt", "filename": path, "filter_type": "bilinear",
                                    "store": "coefficients"}), pts)
    old = _without_rotation(path, tmp_path / "old.pwt")
    solved = mi.load_dict({"type": "pwt", "filename": old, "filter_type": "bilinear"})
    with monkeypatch.context() as mp:
        mp.setattr(PS, "_build", _refuse_two_pass)
        stored = mi.load_dict({"type": "pwt", "filename": path, "filter_type": "bilinear"})
        low = mi.load_dict({"type": "pwt", "filename": path, "filter_type": "bilinear",
                            "rank": 4})
        with pytest.raises(Exception, match="two-pass build ran"):
            mi.load_dict({"type": "pwt", "filename": path, "rank": 16})
    assert stored.rank == solved.rank == k
    e_stored, e_solved = _rms(eval_points(stored, pts), ref), _rms(eval_points(solved, pts), ref)
    assert e_stored <= e_solved * 1.05 + 1e-4, (e_stored, e_solved)
    assert e_stored < 0.05, (e_stored, e_solved)
    assert stored.texture_bytes() == solved.texture_bytes()
    # rank 4 from the first 4 stored columns: the rank-4 subspace of the exact Gram
    e_low = _rms(eval_points(low, pts), ref)
    low_solved = mi.load_dict({"type": "pwt", "filename": old, "filter_type": "bilinear",
                               "rank": 4})
    assert e_low <= _rms(eval_points(low_solved, pts), ref) * 1.05 + 1e-4
    assert e_low > e_stored, (e_low, e_stored)


def _with_render(src, out, change):
    data = open(src, "rb").read()
    f = open_pwt(src)
    magic, version, header, blocks = split_container(data, f.n_views)
    h = json.loads(zlib.decompress(header))
    change(h["render"])
    out.write_bytes(join_container(magic, version, zlib.compress(json.dumps(h).encode()),
                                   blocks))
    return str(out)


def _nan_data(r):
    raw = bytearray(base64.b64decode(r["rotation"]["data"]))
    raw[0:2] = b"\x00\x7e"                       # float16 NaN
    r["rotation"]["data"] = base64.b64encode(bytes(raw)).decode()


@pytest.mark.parametrize("change, match", [
    (lambda r: r.update(version=1), "a rotation needs version 2, not 1"),
    (lambda r: r.update(rotation=[1]), "rotation must be an object"),
    (lambda r: r["rotation"].update(format="float32"), "unknown format 'float32'"),
    (lambda r: r["rotation"].update(columns=4), "has 4 columns; the render rank is"),
    (lambda r: r["rotation"].update(data=7), "data must be a base64 string"),
    (lambda r: r["rotation"].update(data=r["rotation"]["data"][:-8]), "base64 characters"),
    (lambda r: r["rotation"].update(data="!" * len(r["rotation"]["data"])),
     "not valid base64"),
    (_nan_data, "non-finite"),
])
def test_bad_rotation_fields_are_refused_in_one_line(rotated, tmp_path, change, match):
    p = _with_render(rotated["ratio"], tmp_path / "bad.pwt", change)
    with pytest.raises(BTFError, match=match) as e:
        open_pwt(p)
    assert "bad.pwt" in str(e.value) and "\n" not in str(e.value)


def test_rotation_reserve():
    """The room a size target keeps: the default rank's float16 columns over every plane,
    when within the share of the budget; none for small budgets or quality targets."""
    need = PR.rotation_bytes(151, 108, PR.DEFAULT_RANK)
    assert need == 151 * 108 * 8 * 2
    assert RP.rotation_reserve(151, 108, need / RP.ROTATION_SHARE) == need
    assert RP.rotation_reserve(151, 108, need / RP.ROTATION_SHARE - 1) == 0
    assert RP.rotation_reserve(151, 108, None) == 0


def test_a_step_that_overflows_float32_is_refused(rotated, tmp_path):
    """The bands' values are finite by construction (the plugin does not check each
    view's): a header whose step x subband scale x 2^bits leaves float32 is refused."""
    data = open(rotated["plain"], "rb").read()
    f = open_pwt(rotated["plain"])
    magic, version, header, blocks = split_container(data, f.n_views)
    h = json.loads(zlib.decompress(header))
    h["step"] = 1e34
    p = tmp_path / "step.pwt"
    p.write_bytes(join_container(magic, version, zlib.compress(json.dumps(h).encode()), blocks))
    with pytest.raises(BTFError, match="exceeds float32") as e:
        open_pwt(str(p))
    assert "step.pwt" in str(e.value)


def test_the_tools_say_where_the_subspace_is(rotated, capsys):
    """``pwt-info`` says whether the store's subspace is in the file or solved at load."""
    from encoder.cli import info
    from encoder.info import describe
    assert describe(rotated["ratio"], with_range=False)["render_store"]["subspace"] == "stored"
    assert describe(rotated["plain"], with_range=False)["render_store"]["subspace"] == \
        "solved at load"
    with pytest.raises(SystemExit) as e:
        info.main([rotated["ratio"], "--no-range"])
    assert e.value.code == 0 and "subspace stored (float16-le-base64)" in capsys.readouterr().out


def test_the_tools_say_how_a_range_file_is_coded(rotated_range, capsys):
    """``pwt-info`` names the codec and the subspace's format of a range-coded file."""
    from encoder.cli import info
    from encoder.info import describe
    d = describe(rotated_range["path"], with_range=False)
    assert d["codec"] == "range-laplace-v2"
    assert d["render_store"]["subspace_format"] == PR.ROTATION_RANGE_FORMAT
    with pytest.raises(SystemExit) as e:
        info.main([rotated_range["path"], "--no-range"])
    out = capsys.readouterr().out
    assert e.value.code == 0
    assert "codec range-laplace-v2)" in out and "(range-laplace-v2-base64)" in out


def test_a_range_coded_file_range_codes_its_subspace(rotated_range, rotated):
    """Issue 29, goal 4: where the bands are range coded, so is the stored subspace
    (``range-laplace-v2-base64``: integers of ``ROTATION_SCALE``, zero rows left out);
    the columns decode to what the encoder measured its rank choice with, in fewer
    header bytes than float16 takes for the same columns."""
    f = open_pwt(rotated_range["path"])
    rep = rotated_range["report"]["render"]
    assert rep["rotation_note"].startswith("stored: "), rep["rotation_note"]
    assert f.kind.codec == "range-laplace-v2"
    assert f.render["rotation"]["format"] == PR.ROTATION_RANGE_FORMAT
    k = f.render_rank
    n_planes = f.kind.plane_layout()["n_planes"]
    W = C.to_numpy(f.render_rotation.array, "float64").reshape(f.n_views, n_planes, k)
    # integers of the scale, each column's largest magnitude exactly 1
    assert np.allclose(W * PR.ROTATION_SCALE, np.rint(W * PR.ROTATION_SCALE), atol=1e-9)
    assert abs(W).max(axis=1).min() == 1.0
    # the stored columns are what the render plan measured
    views = list(range(f.n_views))
    chunk = PR.read_chunk(f.kind, views, list(range(n_planes)))
    G = PR.gram(PR.synthesise(*chunk.packets))
    means, texels = chunk.means()
    pr = PR.solve_rotation(chunk.A, f.render_rotation, means, texels, G=G)
    assert pr.residual(k) == pytest.approx(rep["ranks"][str(k)]["residual"], rel=1e-6)
    # the same columns as float16 take more bytes (base64 in the zlib-compressed header)
    as_f16 = PR.encode_rotation(f.render_rotation.array, f.n_views, n_planes, k)
    as_range = PR.encode_rotation(f.render_rotation.array, f.n_views, n_planes, k,
                                  PR.ROTATION_RANGE_FORMAT)
    assert as_range == f.render["rotation"]                  # deterministic, lossless
    size = [len(zlib.compress(json.dumps(x).encode())) for x in (as_range, as_f16)]
    assert size[0] < size[1], size
    # an LZMA file keeps float16
    assert open_pwt(rotated["ratio"]).render["rotation"]["format"] == PR.ROTATION_FORMAT


def test_a_range_coded_subspace_builds_the_store_in_one_pass(rotated_range, monkeypatch):
    """The plugin reads the range-coded columns like float16 ones: no two-pass build,
    and lookups as close to the file's values as the load-time solve's."""
    import mitsuba as mi
    from pwt_mitsuba.plugins import principalstore as PS
    path = rotated_range["path"]
    f = open_pwt(path)
    pts = _measured_points(f, 200)
    ref = eval_points(mi.load_dict({"type": "pwt", "filename": path, "filter_type": "bilinear",
                                    "store": "coefficients"}), pts)
    with monkeypatch.context() as mp:
        mp.setattr(PS, "_build", _refuse_two_pass)
        stored = mi.load_dict({"type": "pwt", "filename": path, "filter_type": "bilinear"})
    solved = mi.load_dict({"type": "pwt", "filename": path, "filter_type": "bilinear",
                           "rank": 16})                      # above the file's: solved
    e_stored = _rms(eval_points(stored, pts), ref)
    e_16 = _rms(eval_points(solved, pts), ref)
    assert stored.rank == f.render_rank == 8
    assert e_stored < 0.05 and e_16 <= e_stored * 1.05 + 1e-4, (e_stored, e_16)


def _range_data(change):
    def edit(r):
        raw = bytearray(base64.b64decode(r["rotation"]["data"]))
        r["rotation"]["data"] = base64.b64encode(bytes(change(raw))).decode()
    return edit


def _garble_words(raw):
    raw[-8:] = b"\xff" * 8
    return raw


@pytest.mark.parametrize("change, match", [
    (_range_data(lambda raw: raw[:3]), "less than its"),
    (_range_data(lambda raw: raw[:-1]), "not whole words"),
    (_range_data(lambda raw: raw + bytes(64 * len(raw))), "more than the"),
    (_range_data(lambda raw: bytes(len(raw))), "bytes for 0 rows"),
    (_range_data(_garble_words), "does not decode|magnitude|only zeros"),
])
def test_bad_range_coded_rotations_are_refused_in_one_line(rotated_range, tmp_path, change,
                                                          match):
    p = _with_render(rotated_range["path"], tmp_path / "bad.pwt", change)
    with pytest.raises(BTFError, match=match) as e:
        open_pwt(p)
    assert "bad.pwt" in str(e.value) and "\n" not in str(e.value)
