"""End-to-end: pwt-render on every scene, and pwt-compare on a tiny BTF and a tiny image."""

from __future__ import annotations

import json
import os

import drjit as dr
import mitsuba as mi
import pytest

from conftest import make_btf
from pwt_mitsuba.directions import UBO81_RINGS
from pwt_mitsuba.formats import write_btf

SCENES = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "scenes")
HAS_LLVM = dr.has_backend(dr.JitBackend.LLVM)


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    d = tmp_path_factory.mktemp("cmp")
    p = d / "tiny.rbtf"
    # the 81 UBO directions: dense enough that the ground truth's light interpolation is close
    # to the smooth function (with ~25 lights it differs from any smooth fit by more than the
    # compression error, and the comparison would measure that instead)
    write_btf(make_btf(width=8, height=8, rings=UBO81_RINGS), str(p))
    return str(p)


@pytest.mark.parametrize("scene", ["preview", "cloth", "grazing"])
@pytest.mark.parametrize("variant", ["scalar_rgb"] + (["llvm_ad_rgb"] if HAS_LLVM else []))
def test_render_every_scene(tiny, tmp_path, scene, variant, capsys):
    from encoder.cli import render
    size = ("8", "6") if variant == "scalar_rgb" else ("48", "36")
    out = tmp_path / f"{scene}.exr"
    with pytest.raises(SystemExit) as e:
        render.main([os.path.join(SCENES, f"{scene}.xml"), "-D", f"btf={tiny}",
                     "-D", f"width={size[0]}", "-D", f"height={size[1]}", "--spp", "2",
                     "--variant", variant, "-o", str(out)])
    assert e.value.code == 0
    assert "rendered" in capsys.readouterr().out
    assert out.exists() and (tmp_path / f"{scene}.png").exists()
    mi.set_variant(variant)
    img = mi.TensorXf(mi.Bitmap(str(out)))
    assert img.shape[:2] == (int(size[1]), int(size[0]))
    a = img.array
    assert dr.all(dr.isfinite(a)) and float(dr.max(a)[0] if hasattr(dr.max(a), "__len__")
                                            else dr.max(a)) > 0


@pytest.mark.skipif(not HAS_LLVM, reason="needs the LLVM backend")
def test_compare_end_to_end(tiny, tmp_path):
    from encoder.compare import compare
    out = tmp_path / "report"
    rep = compare(tiny, os.path.join(SCENES, "preview.xml"), str(out), spp=8,
                  params={"width": "64", "height": "48"}, quiet=True, ratio=0.5)
    for f in ("gt.exr", "gt.png", "pwt.exr", "pwt.png", "ptm.exr", "ptm.png", "pwt-error.png",
              "ptm-error.png", "pwt-flip.png", "ptm-flip.png", "figure.png", "report.md",
              "report.json", "pwt.pwt", "ptm.pwt"):
        assert (out / f).is_file() and (out / f).stat().st_size > 0, f
    js = json.loads((out / "report.json").read_text())
    m = js["methods"]
    assert set(m) == {"gt", "pwt", "ptm"}
    # the scenes' default filter_type: stochastic, the ground truth making the files' choices
    assert js["filter_type"] == "stochastic"
    gt, pwt, ptm = m["gt"], m["pwt"], m["ptm"]
    # the ground truth against itself scores zero error
    assert gt["image_rmse"] == 0.0 and gt["flip"] == 0.0 and abs(gt["ssim"] - 1.0) < 1e-6
    # PWT at the budget beats PTM-RGB, in BTF space and in the image
    assert pwt["bytes"] <= 0.5 * js["ptm_rgb_bytes"]
    assert pwt["btf_rmse"] < ptm["btf_rmse"]
    assert pwt["image_rmse"] < ptm["image_rmse"]
    for e in (pwt, ptm):
        assert 0 < e["image_rmse"] < 0.2 and 0 < e["flip"] < 0.5 and 0.5 < e["ssim"] <= 1.0
        assert e["render_time_vs_gt"] > 0
    assert "| PWT |" in (out / "report.md").read_text()
    assert rep["methods"]["pwt"]["image_rmse"] == pwt["image_rmse"]
    # 81 x 81 directions and 8 x 8 texels: the DFMF's header and U alone outweigh the PWT,
    # so there is no DFMF row, and the report says why
    assert js["notes"] == [f"no DFMF row: even K = 1 takes 93628 bytes, more than the "
                           f"{pwt['bytes']} bytes of PWT"]
    assert js["notes"][0] in (out / "report.md").read_text()


def test_compare_passes_the_render_budget_to_the_encoder(tiny, tmp_path):
    from encoder.compare import _encode_missing
    from encoder.info import render_planes
    from pwt_mitsuba.formats import open_btf
    from pwt_mitsuba.pwtfile import open_pwt
    methods = dict(_encode_missing(open_btf(tiny), str(tmp_path), [], None, 0.5, True,
                                   max_planes=3))
    with open_pwt(methods["pwt"]) as f:
        assert render_planes(f)["planes"] <= 3
    with open_pwt(tmp_path / "ptm.pwt") as f:
        assert f.kind.name == "ptm-rgb"


# -- the DFMF row ----------------------------------------------------------------------------

TINY_IMAGE = {"width": "32", "height": "24"}


@pytest.fixture(scope="module")
def glossy(tmp_path_factory):
    """A 32 x 32 glossy tile, 5 views x 9 lights: PWT at 0.25 x PTM-RGB leaves room for a
    DFMF of K = 3 (with many directions and few texels the DFMF header and U alone are
    larger than the PWT)."""
    from conftest import SMALL_RINGS
    from conftest import glossy_btf
    d = tmp_path_factory.mktemp("cmp-dfmf")
    p = d / "glossy.rbtf"
    write_btf(glossy_btf(size=32, rings=SMALL_RINGS, n_views=5), str(p))
    return str(p)


@pytest.fixture(scope="module")
def glossy_report(glossy, tmp_path_factory):
    from encoder.compare import compare
    out = tmp_path_factory.mktemp("cmp-dfmf-rep") / "report"
    rep = compare(glossy, os.path.join(SCENES, "preview.xml"), str(out), spp=4,
                  params=TINY_IMAGE, quiet=True, ratio=0.25)
    return out, rep


@pytest.mark.skipif(not HAS_LLVM, reason="needs the LLVM backend")
def test_dfmf_row_fits_the_pwt_bytes(glossy, glossy_report):
    from encoder.evaluate import evaluate
    from pwt_mitsuba.formats import open_btf
    from pwt_mitsuba.formats.ubo2014 import dfmf_bytes
    out, rep = glossy_report
    js = json.loads((out / "report.json").read_text())
    m = js["methods"]
    assert list(rep["methods"]) == ["gt", "pwt", "ptm", "dfmf"]
    d, pwt = m["dfmf"], m["pwt"]
    k = d["components"][0]
    assert d["components"] == [k, k, k] and d["source"] == "written" and k == 3
    assert d["label"] == f"DFMF K={k}" and d["kind"] == "dfmf" and d["bsdf"] == "btf"
    # store auto: this small DFMF fits the default store_budget, so it renders decoded
    assert d["store"] == "raw" and m["gt"]["store"] == "raw" and "store" not in pwt
    size = lambda n: dfmf_bytes(5, 9, 32, 32, n)  # noqa: E731
    # the written file's bytes: exactly the formula, not above the PWT, and K maximal
    assert d["file"] == str(out / "dfmf.btf")
    assert d["bytes"] == (out / "dfmf.btf").stat().st_size == size(k)
    assert d["bytes"] <= pwt["bytes"] == d["budget_bytes"] < size(k + 1)
    assert d["ratio_to_ptm_rgb"] == pytest.approx(d["bytes"] / js["ptm_rgb_bytes"])
    # BTF-space error: that of the file, re-measured
    ref, f = open_btf(glossy), open_btf(out / "dfmf.btf")
    assert d["btf_rmse"] == pytest.approx(evaluate(ref, f)["rmse"], rel=1e-9)
    f.close()
    # a rank-3 SVD of a glossy tile: worse than the PWT of about the same bytes, still close
    assert pwt["btf_rmse"] < d["btf_rmse"] < 0.1
    assert 0 < d["image_rmse"] < 0.1 and 0 < d["flip"] < 0.2 and 0.9 < d["ssim"] <= 1.0
    assert d["render_time_vs_gt"] > 0 and d["btf_psnr"] > 20
    for f in ("dfmf.exr", "dfmf.png", "dfmf-error.png", "dfmf-flip.png"):
        assert (out / f).stat().st_size > 0, f
    md = (out / "report.md").read_text()
    assert f"| DFMF K={k} | {d['bytes']} | {d['ratio_to_ptm_rgb']:.3f} |" in md
    assert f"(K={k + 1}: {size(k + 1)} bytes)" in md
    assert js["notes"] and "DFMF K=3" in js["notes"][0]
    # the figure has a fourth column for the DFMF (its width: 4 images and 5 gaps)
    import mitsuba as mi
    fig = mi.Bitmap(str(out / "figure.png"))
    assert fig.width() == 4 * 32 + 5 * 8


@pytest.mark.skipif(not HAS_LLVM, reason="needs the LLVM backend")
def test_given_dfmf_file_and_error_falls_with_k(glossy, glossy_report, tmp_path):
    from encoder.compare import compare
    from pwt_mitsuba.formats import open_btf
    from pwt_mitsuba.formats.ubo2014 import write_dfmf
    out, rep = glossy_report
    k1 = tmp_path / "k1.btf"
    write_dfmf(open_btf(glossy), k1, components=1, progress=False)
    r2 = compare(glossy, os.path.join(SCENES, "preview.xml"), str(tmp_path / "r"), spp=4,
                 params=TINY_IMAGE, quiet=True, pwt_files=[str(out / "pwt.pwt")],
                 ptm_file=str(out / "ptm.pwt"), dfmf_file=str(k1))
    d1, d3 = r2["methods"]["dfmf"], rep["methods"]["dfmf"]
    assert d1["file"] == str(k1) and d1["components"] == [1, 1, 1] and d1["source"] == "given"
    assert d1["label"] == "DFMF K=1" and d1["bytes"] == k1.stat().st_size
    assert not (tmp_path / "r" / "dfmf.btf").exists()
    # same BTF, same scene: K = 1 is worse than K = 3, in BTF space and in the image
    assert d1["btf_rmse"] > 1.5 * d3["btf_rmse"]
    assert d1["image_rmse"] > d3["image_rmse"]
    assert "given file `k1.btf`" in (tmp_path / "r" / "report.md").read_text()


@pytest.mark.skipif(not HAS_LLVM, reason="needs the LLVM backend")
def test_dfmf_input_within_the_budget_is_the_input_itself(glossy, glossy_report, tmp_path):
    """A DFMF input whose K is <= the K that fits: the row is the input file, said so."""
    from encoder.compare import compare
    from pwt_mitsuba.formats import open_btf
    from pwt_mitsuba.formats.ubo2014 import write_dfmf
    out, _ = glossy_report
    src = tmp_path / "in.btf"
    write_dfmf(open_btf(glossy), src, components=2, progress=False)
    rep = compare(str(src), os.path.join(SCENES, "preview.xml"), str(tmp_path / "r"), spp=4,
                  params=TINY_IMAGE, quiet=True, pwt_files=[str(out / "pwt.pwt")],
                  ptm_file=str(out / "ptm.pwt"))
    d = rep["methods"]["dfmf"]
    assert d["file"] == str(src) and d["lossless"] and d["source"] == "input"
    assert d["components"] == [2, 2, 2] and d["components_fit"] == 3
    # the same file through the same BSDF: no BTF error; the image differs only by the
    # order of the renderer's float accumulation
    assert d["btf_rmse"] == 0.0 and d["image_rmse"] < 1e-6
    md = (tmp_path / "r" / "report.md").read_text()
    assert "the input is itself a DFMF with K = 2" in md and "lossless" in md


@pytest.mark.skipif(not HAS_LLVM, reason="needs the LLVM backend")
def test_cli_no_dfmf_and_refusals(glossy, glossy_report, tmp_path, capsys):
    from encoder.cli import compare as cli
    out, _ = glossy_report
    # the image size and spp of glossy_report: its render kernels are reused, not recompiled
    common = ["--btf", glossy, "--scene", os.path.join(SCENES, "preview.xml"), "--spp", "4",
              "-D", f"width={TINY_IMAGE['width']}", "-D", f"height={TINY_IMAGE['height']}",
              "--pwt", str(out / "pwt.pwt"),
              "--ptm", str(out / "ptm.pwt"), "-q"]
    with pytest.raises(SystemExit) as e:
        cli.main(common + ["--no-dfmf", "-o", str(tmp_path / "a")])
    assert e.value.code == 0
    js = json.loads((tmp_path / "a" / "report.json").read_text())
    assert set(js["methods"]) == {"gt", "pwt", "ptm"} and js["notes"] == []
    assert "DFMF" not in (tmp_path / "a" / "report.md").read_text()
    assert not (tmp_path / "a" / "dfmf.btf").exists()
    # --dfmf takes a DFMF file only (refused before anything is encoded or rendered)
    with pytest.raises(SystemExit) as e:
        cli.main(common + ["--dfmf", glossy, "-o", str(tmp_path / "b")])
    assert e.value.code == 2 and not (tmp_path / "b").exists()
    assert "not a UBO2014 DFMF" in capsys.readouterr().err
    with pytest.raises(SystemExit) as e:                       # both flags: a usage error
        cli.main(common + ["--dfmf", glossy, "--no-dfmf", "-o", str(tmp_path / "c")])
    assert e.value.code == 2


@pytest.mark.skipif(not HAS_LLVM, reason="needs the LLVM backend")
def test_compare_in_a_mono_variant(tiny, tmp_path):
    """A mono variant renders grey images; the metrics read them as three equal channels."""
    from encoder.compare import compare
    out = tmp_path / "mono"
    rep = compare(tiny, os.path.join(SCENES, "preview.xml"), str(out), spp=4,
                  variant="llvm_ad_mono", params={"width": "32", "height": "24"},
                  quiet=True, ratio=0.5, dfmf=False)
    assert rep["variant"] == "llvm_ad_mono"
    m = rep["methods"]
    assert m["gt"]["image_rmse"] == 0.0
    for k in ("pwt", "ptm"):
        e = m[k]
        assert 0 < e["image_rmse"] < 0.2 and 0 <= e["flip"] < 0.5 and 0.5 < e["ssim"] <= 1.0
    assert m["pwt"]["image_rmse"] < m["ptm"]["image_rmse"]
    assert (out / "figure.png").stat().st_size > 0
