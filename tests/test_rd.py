"""pwt-rd: rate-distortion points, plot, Markdown/JSON tables, CLI."""

import json

import pytest

from pwt_mitsuba.formats import open_btf, write_btf
from encoder.cli import rd as cli_rd
from encoder.evaluate import evaluate
from encoder.rd import COLOURS, plot_rd, rate_distortion, rd_markdown
from conftest import glossy_btf


@pytest.fixture(scope="module")
def rd(tmp_path_factory):
    b = glossy_btf(size=32, n_views=3)
    keep = tmp_path_factory.mktemp("rd")
    lines = []
    res = rate_distortion(b, ratios=(0.5, 0.1), wavelets=("haar", "cdf97"), components=(1, 4),
                          workdir=keep, log=lines.append)
    return b, res, keep, lines


def pts(res, method):
    return sorted((p for p in res["points"] if p["method"] == method), key=lambda p: p["bytes"])


def test_points_are_real_files(rd):
    b, res, keep, lines = rd
    ptm = 18 * 32 * 32 * 3
    assert res["ptm_rgb_bytes"] == ptm and res["n_views"] == 3 and res["n_lights"] == 41
    # PWT 2 wavelets x 2 bases x 2 ratios, 2 PTMs, 2 PCA, DFMF at 0.5 (at 0.1 not even K = 1
    # fits: 123 view x light rows and 1024 texels take 6888 bytes per component, plus the header)
    assert len(res["points"]) == 2 * 2 * 2 + 2 + 2 + 1
    assert res["skipped"] == [{"method": "dfmf", "setting": "ratio 0.1", "reason":
                               "budget 5529 bytes is below a K=1 DFMF (8320 bytes)"}]
    assert len(lines) == len(res["points"]) + 1
    for p in res["points"]:
        assert p["fraction"] == pytest.approx(p["bytes"] / ptm)
    # a kept file re-scores to the same numbers
    f = keep / "pwt-cdf97-r0.1.pwt"
    ev = evaluate(b, open_btf(f))
    p = next(q for q in res["points"] if q["method"] == "pwt-cdf97" and q["setting"] == "ratio 0.1")
    assert ev["bytes"] == p["bytes"] == f.stat().st_size and ev["rmse"] == pytest.approx(p["rmse"])


def test_curves_behave(rd):
    _, res, _, _ = rd
    for w in ("pwt-haar", "pwt-cdf97"):
        lo, hi = pts(res, w)
        assert lo["bytes"] <= lo["budget_bytes"] == int(0.1 * res["ptm_rgb_bytes"])
        assert hi["bytes"] <= hi["budget_bytes"] == int(0.5 * res["ptm_rgb_bytes"])
        assert hi["psnr"] > lo["psnr"] + 3.0              # 5x the bytes buys > 3 dB
    k1, k4 = pts(res, "pca")
    assert k4["psnr"] > k1["psnr"] + 1.0
    rgb, lrgb = pts(res, "ptm-rgb")[0], pts(res, "ptm-lrgb")[0]
    assert rgb["fraction"] == pytest.approx(1.0, abs=0.05)
    assert lrgb["fraction"] == pytest.approx(0.5, abs=0.05)
    # the mission: PWT at half the PTM-RGB bytes is better than PTM-RGB
    assert pts(res, "pwt-cdf97")[1]["psnr"] > rgb["psnr"]
    # tabulated light functions pay on this glossy tile: auto beats poly at both budgets
    for lo_p, lo_a in zip(pts(res, "pwt-cdf97"), pts(res, "pwt-cdf97-auto")):
        assert lo_a["psnr"] > lo_p["psnr"] + 1.0, (lo_p, lo_a)


def test_dfmf_curve(rd, tmp_path):
    """At each ratio the largest K whose DFMF fits the PWT budget; error falls with K."""
    from pwt_mitsuba.formats.ubo2014 import dfmf_bytes
    b, res, keep, _ = rd
    (p,) = pts(res, "dfmf")
    k = p["components"]
    assert p["budget_bytes"] == int(0.5 * res["ptm_rgb_bytes"]) and p["setting"] == f"K={k}"
    assert p["bytes"] == (keep / f"dfmf-k{k}.btf").stat().st_size == dfmf_bytes(3, 41, 32, 32, k)
    assert p["bytes"] <= p["budget_bytes"] < dfmf_bytes(3, 41, 32, 32, k + 1)
    # its own sweep: three budgets, three K, the error falling with K
    r2 = rate_distortion(b, ratios=(0.5, 1.0, 2.0), wavelets=(), components=(),
                         workdir=tmp_path / "w")
    d = pts(r2, "dfmf")
    assert [q["components"] for q in d] == [k, 2 * k + 1, 4 * k + 3] == [3, 7, 15]
    for q in d:
        assert q["bytes"] <= q["budget_bytes"] < dfmf_bytes(3, 41, 32, 32, q["components"] + 1)
    assert d[0]["rmse"] == pytest.approx(p["rmse"], rel=1e-6)      # same file, same score
    assert d[0]["rmse"] > 1.5 * d[1]["rmse"] > 1.5 * 1.5 * d[2]["rmse"]
    assert rate_distortion(b, ratios=(0.5,), wavelets=(), components=(), dfmf=False,
                           workdir=tmp_path / "x")["points"][2:] == []   # only the 2 PTMs


def test_markdown(rd):
    _, res, _, _ = rd
    md = rd_markdown(res)
    rows = [line for line in md.splitlines() if line.startswith("| ") and "---" not in line]
    assert rows[0].startswith("| method | setting | bytes | x PTM-RGB | RMSE | PSNR")
    assert len(rows) == 1 + len(res["points"]) + len(res["skipped"])
    p = pts(res, "pca")[0]
    assert f"| pca | K=1 | {p['bytes']} | {p['fraction']:.4f} |" in md
    p = pts(res, "dfmf")[0]
    assert f"| dfmf | K={p['components']} | {p['bytes']} | {p['fraction']:.4f} |" in md
    assert "| dfmf | ratio 0.1 | -- | -- | -- | skipped: budget 5529 bytes" in md


def test_plot_draws_every_method(rd, tmp_path):
    import mitsuba as mi
    import numpy as np
    _, res, _, _ = rd
    out = tmp_path / "rd.png"
    plot_rd(res, out, width=800, height=500)
    img = np.asarray(mi.Bitmap(str(out)))                  # the stored 8-bit values
    assert img.shape == (500, 800, 3)
    for m in ("pwt-haar", "pwt-cdf97", "ptm-rgb", "ptm-lrgb", "pca", "dfmf"):
        col = np.round(np.array(COLOURS[m]) * 255)
        n = int(np.all(np.abs(img.astype(float) - col) <= 1, axis=2).sum())
        assert n > 40, (m, n)                              # markers + legend swatch
    dark = np.all(img < 40, axis=2).sum()                  # axes and text
    assert dark > 2000


def test_cli(tmp_path, capsys):
    src = tmp_path / "g.rbtf"
    write_btf(glossy_btf(size=16, n_views=2), src, dtype="float32")
    png, js, md = tmp_path / "p.png", tmp_path / "p.json", tmp_path / "p.md"
    assert cli_rd.main([str(src), "-o", str(png), "--json", str(js), "--md", str(md),
                        "--ratios", "0.3", "--wavelets", "cdf53", "--components", "1",
                        "--max-degree", "4", "--bases", "poly", "auto", "--pca-components", "3",
                        "-q"]) == 0
    res = json.loads(js.read_text())
    assert [p["method"] for p in res["points"]] == ["pwt-cdf53", "pwt-cdf53-auto", "ptm-rgb",
                                                    "ptm-lrgb", "pca"]
    assert res["pwt_options"]["pca_components"] == 3
    assert png.stat().st_size > 1000 and md.read_text() in capsys.readouterr().out
    assert [s["method"] for s in res["skipped"]] == ["dfmf"]          # 16 x 16: no K fits 0.3
    assert cli_rd.main([str(src), "-o", str(png), "--json", str(js), "--ratios", "0.3",
                        "--wavelets", "haar", "--bases", "poly", "--components", "--max-degree",
                        "2", "--no-dfmf", "-q"]) == 0
    r2 = json.loads(js.read_text())
    assert [p["method"] for p in r2["points"]] == ["pwt-haar", "ptm-rgb", "ptm-lrgb"]
    assert r2["skipped"] == []
    assert cli_rd.main([str(tmp_path / "missing.rbtf"), "-o", str(png)]) == 2
    assert cli_rd.main([str(src), "-o", str(png), "--ratios", "-1", "-q"]) == 2
    assert json.loads(js.read_text()) == r2                    # failed runs leave files alone
