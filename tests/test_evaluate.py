"""pwt-eval: RMSE/PSNR over all values, per-view table, bytes and ratios, hold-out."""

import json
import math

import drjit as dr
import pytest

from pwt_mitsuba import compute as C
from pwt_mitsuba.btf import FunctionBTF
from pwt_mitsuba.errors import BTFError
from pwt_mitsuba.formats import open_btf, write_btf
from encoder.evaluate import evaluate, holdout_evaluate, holdout_split
from encoder.pwt import Target, encode_pwt
from encoder.cli import evaluate as cli_eval
from conftest import glossy_btf


def shifted(btf, offsets):
    """``btf`` plus a constant offsets[i] on view i (known error per view)."""
    return FunctionBTF(lambda i: C.TensorXf(btf.view(i).array + offsets[i],
                                            shape=btf.view_shape),
                       btf.view_dirs, btf.light_dirs, btf.width, btf.height, name="shifted")


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    d = tmp_path_factory.mktemp("eval")
    b = glossy_btf(size=16, n_views=3)
    ref = d / "g.rbtf"
    write_btf(b, ref, dtype="float32")
    pwt = d / "g.pwt"
    rep = encode_pwt(open_btf(ref), pwt, target=Target("ratio", 0.3), depth=1, max_degree=4,
                     progress=False)
    return ref, pwt, rep


def test_known_errors_and_per_view_rmse():
    b = glossy_btf(size=8, n_views=3)
    offs = [0.1, 0.0, 0.2]
    r = evaluate(b, shifted(b, offs))
    assert [pv["rmse"] for pv in r["per_view"]] == pytest.approx(offs, abs=2e-6)
    assert r["rmse"] == pytest.approx(math.sqrt((0.01 + 0.04) / 3), rel=1e-5)
    peak = max(float(dr.max(b.view(i).array)[0]) for i in range(3))
    assert r["peak"] == pytest.approx(peak, rel=1e-6)
    assert r["psnr"] == pytest.approx(20 * math.log10(peak / r["rmse"]), abs=1e-4)
    assert r["per_view"][1]["psnr"] == math.inf
    assert r["n_values"] == 3 * b.n_lights * 8 * 8 * 3


def test_json_keys_and_ratios(files, capsys):
    ref, pwt, rep = files
    assert cli_eval.main([str(ref), str(pwt), "--json"]) == 0
    ev = json.loads(capsys.readouterr().out)
    assert {"rmse", "psnr", "bytes", "ptm_rgb_bytes"} <= set(ev)
    b = open_btf(ref)
    assert ev["bytes"] == pwt.stat().st_size == rep["bytes"]
    assert ev["ptm_rgb_bytes"] == 18 * 16 * 16 * 3
    assert b.n_lights == 41
    assert ev["raw_float16_bytes"] == 2 * 3 * 16 * 16 * 41 * 3
    assert ev["ratio_vs_raw_float16"] == pytest.approx(ev["raw_float16_bytes"] / ev["bytes"])
    assert ev["ratio_vs_ptm_rgb"] == pytest.approx(ev["bytes"] / ev["ptm_rgb_bytes"])
    assert ev["ratio_vs_ptm_rgb"] <= 0.3
    assert ev["rmse"] == pytest.approx(rep["rmse"], abs=1e-5)       # encoder's exact error
    assert len(ev["per_view"]) == 3
    mse = sum(pv["rmse"] ** 2 for pv in ev["per_view"]) / 3
    assert math.sqrt(mse) == pytest.approx(ev["rmse"], rel=1e-4)


def test_text_table_has_one_row_per_view(files, capsys):
    ref, pwt, _ = files
    assert cli_eval.main([str(ref), str(pwt), "--json"]) == 0
    ev = json.loads(capsys.readouterr().out)
    assert cli_eval.main([str(ref), str(pwt)]) == 0
    out = capsys.readouterr().out.splitlines()
    i = next(k for k, line in enumerate(out) if line.startswith("view"))
    rows = [line.split() for line in out[i + 1:]]
    assert len(rows) == 3
    for row, pv in zip(rows, ev["per_view"]):
        assert int(row[0]) == pv["view"]
        assert float(row[1]) == pytest.approx(pv["theta"], abs=0.05)
        assert float(row[3]) == pytest.approx(pv["rmse"], rel=1e-4)
        assert float(row[4]) == pytest.approx(pv["psnr"], abs=1e-3)
    assert any(line.startswith("bytes") and "vs raw float16" in line for line in out)


def test_holdout_scores_only_held_out_lights(files, capsys):
    ref, pwt, _ = files
    nl = open_btf(ref).n_lights
    kept, held = holdout_split(nl, 0.2)
    assert held == list(range(1, nl, 5)) and sorted(kept + held) == list(range(nl))
    assert cli_eval.main([str(ref), str(pwt), "--holdout", "0.2", "--json"]) == 0
    ev = json.loads(capsys.readouterr().out)
    assert ev["held_out_lights"] == held and ev["holdout_fraction"] == 0.2
    assert ev["n_values"] == 3 * len(held) * 16 * 16 * 3
    again = holdout_evaluate(open_btf(ref), open_btf(pwt), 0.2)
    assert again["rmse"] == pytest.approx(ev["rmse"], rel=1e-6)
    full = evaluate(open_btf(ref), open_btf(pwt))
    # interpolating unseen lights is harder than reproducing measured ones, but not much
    assert full["rmse"] * 0.8 < ev["rmse"] < full["rmse"] * 3.0


def test_errors(files, tmp_path, capsys):
    ref, pwt, _ = files
    assert cli_eval.main([str(ref), str(ref), "--holdout", "0.2"]) == 2
    assert "needs a .pwt" in capsys.readouterr().err
    assert cli_eval.main([str(ref), str(pwt), "--holdout", "1.5"]) == 2
    other = tmp_path / "o.rbtf"
    write_btf(glossy_btf(size=8, n_views=3), other, dtype="float32")
    with pytest.raises(BTFError, match="image size"):
        evaluate(open_btf(ref), open_btf(other))


def test_a_dfmf_file_as_the_compressed_side(tmp_path):
    """evaluate() takes any BTF as the compressed side: UBO2014 DFMF files of rank K (their
    size is exactly dfmf_bytes), whose error falls as K grows."""
    import os
    from pwt_mitsuba.formats.ubo2014 import dfmf_bytes, write_dfmf
    from encoder.rd import dfmf_components
    b = glossy_btf(size=16, n_views=3)
    rmse = []
    for k in (1, 2, 4, 8):
        p = tmp_path / f"k{k}.btf"
        write_dfmf(b, p, components=k, progress=False)
        size = dfmf_bytes(b.n_views, b.n_lights, b.width, b.height, k)
        assert os.path.getsize(p) == size
        f = open_btf(p)
        ev = evaluate(b, f)
        f.close()
        assert ev["bytes"] == size and ev["kind"] == "ubo2014-dfmf"
        assert ev["ratio_vs_ptm_rgb"] == pytest.approx(size / (18 * 16 * 16 * 3))
        rmse.append(ev["rmse"])
        # the largest K under a budget of exactly this size is k; one byte less gives k - 1
        assert dfmf_components(size, b.n_views, b.n_lights, 16, 16) == k
        assert dfmf_components(size - 1, b.n_views, b.n_lights, 16, 16) == k - 1
    assert all(a > 1.2 * c for a, c in zip(rmse, rmse[1:])), rmse
    assert 0 < rmse[-1] < 0.02
    # float32 scalars and per-channel K: the same formula
    p = tmp_path / "mixed.btf"
    write_dfmf(b, p, components=(3, 2, 1), dtype="float32", progress=False)
    assert os.path.getsize(p) == dfmf_bytes(3, b.n_lights, 16, 16, [3, 2, 1], "float32")
    # K clipped to the rank bound, as the writer clips it
    assert dfmf_bytes(3, 41, 2, 2, 9) == dfmf_bytes(3, 41, 2, 2, 4)
    with pytest.raises(BTFError, match="dtype"):
        dfmf_bytes(3, 41, 16, 16, 1, dtype="int8")
