"""The PWT encoder: exactness, quantisation bound, stopping criteria, CLI."""

import numpy as np
import pytest

from conftest import RINGS, glossy_btf, poly_btf
from pwt_mitsuba import compute as C
from pwt_mitsuba.directions import Directions
from pwt_mitsuba.errors import BTFError
from pwt_mitsuba.pwtfile import open_pwt
from encoder.evaluate import evaluate
from encoder.fit import polynomial_basis
from encoder.pwt import Target, encode_pwt, ptm_rgb_bytes


def test_polynomial_basis_is_orthonormal_and_nested():
    b = polynomial_basis(Directions.from_rings(RINGS), 4)
    Q = np.array(b.Q)
    np.testing.assert_allclose(Q.T @ Q, np.eye(b.n_basis), atol=1e-10)
    assert b.shells == [1, 2, 3, 4, 5] and b.cum[-1] == 15


@pytest.mark.parametrize("wavelet", ["haar", "cdf53", "cdf97"])
def test_exact_polynomial_is_reconstructed_when_nothing_is_pruned(tmp_path, wavelet):
    b = poly_btf(degree=3)
    out = tmp_path / "p.pwt"
    rep = encode_pwt(b, out, target=Target("rmse", 2e-6), wavelet=wavelet, depth=2,
                     max_degree=3, bits=24, progress=False)
    assert rep["fit_residual_mse"] < 1e-11
    r = evaluate(b, open_pwt(out))
    assert r["rmse"] < 4e-6, r["rmse"]
    assert abs(r["rmse"] - rep["rmse"]) < 1e-6        # the encoder's exact error is the file's


def test_quantisation_error_within_bound(tmp_path):
    b = glossy_btf(size=16, n_views=2)
    out = tmp_path / "q.pwt"
    rep = encode_pwt(b, out, target=Target("psnr", 28.0), wavelet="haar", depth=2,
                     max_degree=4, basis="poly", progress=False)
    f = open_pwt(out)
    # exact coefficients of view 0, from the encoder's own fit, in the wavelet domain
    from encoder.pwt import PWTEncoder
    enc = PWTEncoder(b, wavelet="haar", depth=2, max_degree=4, basis="poly", progress=False)
    enc.analyse()
    lay = enc.layout
    cw = C.to_numpy(enc.store.get(0))[:lay.view_elements].reshape(lay.n_base * 3,
                                                                   lay.n_subbands, -1)
    from pwt_mitsuba import wavelets as W
    dec = f.kind.coefficients(0)                              # [n_base, 3, H, W] opponent
    dw = C.to_numpy(W.wp_decompose(C.TensorXf(dec.array, shape=(lay.n_base * 3, 16, 16, 1)),
                                   "haar", 2)).reshape(lay.n_base * 3, lay.n_subbands, -1)
    degs = f.kind.degrees(0)
    steps = [f.kind.step * m for m in f.kind.subband_scale]
    checked = 0
    for s in range(lay.n_subbands):
        for ch in range(3):
            d = degs[s * 3 + ch]
            for k in range(lay.poly_cum[d + 1] if d >= 0 else 0):
                e = np.abs(cw[k * 3 + ch, s] - dw[k * 3 + ch, s]).max()
                assert e <= 0.5 * steps[s] * (1 + 1e-3) + 1e-6
                checked += 1
    assert checked > 0
    assert rep["psnr"] >= 28.0


@pytest.mark.parametrize("kind,value", [("ratio", 0.25), ("ratio", 0.1), ("size", 20000)])
def test_size_budget_is_never_exceeded(tmp_path, kind, value):
    b = glossy_btf()
    out = tmp_path / "s.pwt"
    rep = encode_pwt(b, out, target=Target(kind, value), progress=False)
    budget = value if kind == "size" else value * ptm_rgb_bytes(b)
    assert out.stat().st_size == rep["bytes"] <= budget
    assert rep["bytes"] >= 0.7 * budget                 # the budget is used, not wasted
    r = evaluate(b, open_pwt(out))
    assert abs(r["rmse"] - rep["rmse"]) < 1e-5


@pytest.mark.parametrize("kind,value", [("psnr", 32.0), ("rmse", 0.02), ("energy", 0.995)])
def test_quality_targets_are_met(tmp_path, kind, value):
    b = glossy_btf(size=16, n_views=3)
    out = tmp_path / "t.pwt"
    rep = encode_pwt(b, out, target=Target(kind, value), progress=False)
    r = evaluate(b, open_pwt(out))
    if kind == "psnr":
        assert r["psnr"] >= value - 1e-6
    elif kind == "rmse":
        assert r["rmse"] <= value * (1 + 1e-6)
    else:
        assert rep["energy"] >= value


def test_unreachable_quality_says_so(tmp_path):
    b = glossy_btf(size=8, gloss=200.0)
    with pytest.raises(BTFError, match="raise --max-degree"):
        encode_pwt(b, tmp_path / "u.pwt", target=Target("psnr", 90.0), max_degree=2,
                   progress=False)
    assert not (tmp_path / "u.pwt").exists()
    with pytest.raises(BTFError, match="smallest possible"):
        encode_pwt(b, tmp_path / "u.pwt", target=Target("size", 100), progress=False)


def test_bad_options():
    b = glossy_btf(size=8)
    with pytest.raises(BTFError, match="out of range"):
        Target("energy", 1.5)
    with pytest.raises(BTFError, match="unknown stopping"):
        Target("speed", 1)
    with pytest.raises(BTFError, match="divisible"):
        encode_pwt(b, "/tmp/never.pwt", depth=4, progress=False)


def test_cli_encode_and_eval(tmp_path, capsys):
    import json
    from encoder.cli import encode as cli_encode
    from encoder.cli import evaluate as cli_eval
    from pwt_mitsuba.formats import write_btf
    src = tmp_path / "g.rbtf"
    write_btf(glossy_btf(), src, dtype="float32")
    out = tmp_path / "g.pwt"
    assert cli_encode.main([str(src), "-o", str(out), "--ratio", "0.3", "--json", "--quiet"]) == 0
    rep = json.loads(capsys.readouterr().out)
    assert cli_eval.main([str(src), str(out), "--json"]) == 0
    ev = json.loads(capsys.readouterr().out)
    assert {"rmse", "psnr", "bytes", "ptm_rgb_bytes"} <= set(ev)
    assert ev["bytes"] == rep["bytes"] and abs(ev["rmse"] - rep["rmse"]) < 1e-5
    with pytest.raises(SystemExit):
        cli_encode.main([str(src), "-o", str(tmp_path / "x.pwt"), "--psnr", "30", "--size", "100"])
    assert cli_eval.main([str(src), str(tmp_path / "missing.pwt")]) == 2


@pytest.mark.skipif(C.backend_name != "llvm", reason="the LLVM backend's thread pool")
def test_bytes_and_report_do_not_depend_on_the_thread_count(tmp_path):
    """A capture whose subbands (12 x 12 texels) straddle the LLVM backend's work blocks and
    whose chunks span many of them: the same file and the same exact distortion at 1, 2
    and 4 threads (before, per-band sums by float atomics and block sums split by thread
    count made them vary at scale)."""
    import drjit as dr
    b = glossy_btf(size=24, n_views=7)
    before = dr.thread_count()
    files, reports = set(), set()
    try:
        for t in (1, 2, 4):
            dr.set_thread_count(t)
            out = tmp_path / f"t{t}.pwt"
            rep = encode_pwt(b, out, target=Target("ratio", 0.25), depth=1, progress=False)
            files.add(out.read_bytes())
            reports.add((rep["rmse"], repr(rep["importance"])))
    finally:
        dr.set_thread_count(before)
    assert len(files) == 1 and len(reports) == 1
