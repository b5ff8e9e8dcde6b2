"""The coder benchmarks behind the README's issue-29 figures: ``bench/coder_bounds.py``
(what contexts could save on a range file's integers) and ``bench/coders.py --real`` (goal 1
from the encoders' exact RMSE, with reusable encodes)."""

from __future__ import annotations

import os
import sys

import pytest

from conftest import glossy_btf
from encoder.pwt import Target, encode_pwt

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, os.path.join(os.path.dirname(HERE), "bench"))

import coder_bounds  # noqa: E402
import coders  # noqa: E402


@pytest.fixture(scope="module")
def range_file(tmp_path_factory):
    p = str(tmp_path_factory.mktemp("bounds") / "g.pwt")
    encode_pwt(glossy_btf(16), p, target=Target("ratio", 0.25), coder="range", progress=False)
    return p


def test_coder_bounds_measure_a_range_file(range_file, tmp_path):
    """The bounds are of the file's own integers: its range words near their entropy and
    below LZMA's byte planes, every context's saving a fraction, and a decode cost."""
    out = coder_bounds.measure(range_file, 3)
    assert out["views"] == [0, 3, 6] and out["values"] > 0
    assert 0 < out["range_over_entropy0"] < 1.3, out          # predictors may go below H0
    assert out["range_over_lzma"] < 1.0, out
    for name, saved in out["context_saving"].items():
        assert -0.05 < saved < 0.5, (name, saved)
    assert out["decode_s"] > 0 and out["context_decode_cost"] > 0
    md = coder_bounds.markdown({"machine": "m", "date": "d", "inputs": [out]})
    assert "same term" in md and md.count("\n|") == 3


def test_coder_bounds_refuse_an_lzma_file(tmp_path):
    p = str(tmp_path / "l.pwt")
    encode_pwt(glossy_btf(16), p, target=Target("ratio", 0.25), progress=False)
    with pytest.raises(SystemExit, match="not range coded"):
        coder_bounds.measure(p, 2)


def test_real_size_goal_reuses_kept_encodes(tmp_path, monkeypatch):
    """``--real`` encodes LZMA at 25 % and range at each ratio once, keeps file and report,
    and a second run measures from them without encoding."""
    from pwt_mitsuba.formats import write_btf
    src = str(tmp_path / "g.rbtf")
    write_btf(glossy_btf(16), src)
    keep = str(tmp_path / "keep")
    first = coders.real_size(src, [0.2, 0.25], keep)
    assert sorted(os.listdir(keep)) == sorted(
        f"{k}.{e}" for k in ("lzma-0.25", "range-0.2", "range-0.25") for e in ("json", "pwt"))
    pts = first["points"]
    assert pts["range-0.2"]["bytes"] < pts["range-0.25"]["bytes"]
    assert pts["range-0.2"]["rmse"] > pts["range-0.25"]["rmse"]
    import encoder.pwt as P
    monkeypatch.setattr(P, "encode_pwt", lambda *a, **k: pytest.fail("encoded again"))
    again = coders.real_size(src, [0.2, 0.25], keep)
    assert again == first
    md = coders.real_markdown({"machine": "m", "date": "d", "inputs": [again]})
    assert "range-0.2" in md and "saved at equal RMSE" in md
