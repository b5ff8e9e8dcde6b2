"""PTM-RGB / PTM-LRGB and per-view PCA baselines, and the HP PTM export."""

import numpy as np
import pytest

from pwt_mitsuba.formats import open_btf
from encoder.evaluate import evaluate, holdout_evaluate
from encoder.pca import encode_pca
from encoder.ptm import encode_ptm, export_hp_ptm
from encoder.pwt import Target, encode_pwt
from conftest import glossy_btf


@pytest.fixture(scope="module")
def btf():
    return glossy_btf(size=16, n_views=2)


def test_ptm_sizes_and_error(tmp_path, btf):
    rgb = encode_ptm(btf, tmp_path / "r.pwt", kind="ptm-rgb", progress=False)
    lrgb = encode_ptm(btf, tmp_path / "l.pwt", kind="ptm-lrgb", progress=False)
    hw = 16 * 16
    assert rgb["bytes"] - rgb["header_bytes"] == 2 * (48 + 18 * hw + 20)
    assert lrgb["bytes"] - lrgb["header_bytes"] == 2 * (52 + 9 * hw + 20)
    e_rgb = evaluate(btf, open_btf(tmp_path / "r.pwt"))
    e_lrgb = evaluate(btf, open_btf(tmp_path / "l.pwt"))
    # a biquadratic cannot follow the glossy lobe, but it gets the diffuse part
    assert 0.005 < e_rgb["rmse"] < 0.06
    assert e_rgb["rmse"] <= e_lrgb["rmse"] * 1.05


def test_pca_improves_with_components(tmp_path, btf):
    errs = []
    for k in (1, 4, 12):
        encode_pca(btf, tmp_path / f"p{k}.pwt", components=k, progress=False)
        errs.append(evaluate(btf, open_btf(tmp_path / f"p{k}.pwt"))["rmse"])
    assert errs[0] > errs[1] > errs[2]


def test_pwt_beats_ptm_at_quarter_size(tmp_path, btf):
    big = glossy_btf(size=32, n_views=7)
    encode_ptm(big, tmp_path / "r.pwt", progress=False)
    encode_pwt(big, tmp_path / "w.pwt", target=Target("ratio", 0.25), progress=False)
    e_ptm = evaluate(big, open_btf(tmp_path / "r.pwt"))["rmse"]
    e_pwt = evaluate(big, open_btf(tmp_path / "w.pwt"))["rmse"]
    assert e_pwt < e_ptm


def test_hp_ptm_export(tmp_path, btf):
    p = tmp_path / "v.ptm"
    export_hp_ptm(btf, 0, p)
    data = p.read_bytes()
    lines = data.split(b"\n", 5)
    assert lines[0] == b"PTM_1.2" and lines[1] == b"PTM_FORMAT_RGB" and lines[2] == b"16 16"
    assert len(lines[3].split()) == 6 and all(0 <= int(b) <= 255 for b in lines[4].split())
    assert len(lines[5]) == 18 * 16 * 16


def test_holdout_scores_unseen_lights(tmp_path, btf):
    encode_pwt(btf, tmp_path / "w.pwt", target=Target("psnr", 28.0), depth=1, max_degree=4,
               progress=False)
    r = holdout_evaluate(btf, open_btf(tmp_path / "w.pwt"), 0.2)
    assert len(r["held_out_lights"]) == 8 and np.isfinite(r["rmse"]) and r["rmse"] < 0.1
