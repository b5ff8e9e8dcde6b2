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
    gt, pwt, ptm = m["gt"], m["pwt"], m["ptm"]
    # the ground truth against itself scores zero error
    assert gt["image_rmse"] == 0.0 and gt["flip"] == 0.0 and abs(gt["ssim"] - 1.0) < 1e-6
    # PWT at the budget beats PTM-RGB, in BTF space and in the image
    assert pwt["bytes"] <= 0.5 * js["ptm_rgb_bytes"]
    assert pwt["btf_rmse"] < ptm["btf_rmse"]
    assert pwt["image_rmse"] < ptm["image_rmse"]
    for e in (pwt, ptm):
        assert 0 < e["image_rmse"] < 0.2 and 0 < e["flip"] < 0.5 and 0.5 < e["ssim"] < 1.0
        assert e["render_time_vs_gt"] > 0
    assert "| PWT |" in (out / "report.md").read_text()
    assert rep["methods"]["pwt"]["image_rmse"] == pwt["image_rmse"]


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
        assert f.kind == "ptm-rgb"
