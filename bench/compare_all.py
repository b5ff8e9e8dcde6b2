"""The README's results table: every built-in material in every scene, GT vs PWT vs PTM-RGB.

    python bench/compare_all.py [--data bench-data] [--spp 32] [--width 240 --height 180]
                                [--ratio 0.25] [--materials ...] [--scenes ...]

For each built-in material (64 x 64 texels, 81 x 81 UBO directions; measured
once into ``--data`` by ``pwt-synth`` with the settings of
``bench/encoder_goals.py`` and reused) the script chooses the polynomial
degree by held-out lights (:mod:`encoder.degree`), encodes PWT at
``--ratio`` x PTM-RGB bytes twice -- ``--basis auto`` (the default: polynomials
or principal light functions per subband) and ``--basis poly`` (polynomials
only) -- and PTM-RGB, then runs :func:`encoder.compare.compare` on each scene
of ``scenes/`` (same seed and spp for all methods).  The full
reports go to ``<data>/compare/``; the figures and reports are copied to
``bench/results/compare/`` and the summary table to
``bench/results/compare_all-r<ratio>.md`` / ``.json``.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import sys
import time

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(HERE)
sys.path.insert(0, ROOT)

MATERIALS = ("corduroy", "leather", "brushed_metal", "pebbles", "glazed_tiles")
SCENES = ("preview", "cloth", "grazing")
SYNTH = {"size": 64, "directions": "ubo81", "spp": 4, "depth": 3, "seed": 0}


def material_btf(data, name, quiet):
    from encoder.synth import generate
    from pwt_mitsuba.formats import write_btf
    path = os.path.join(data, f"{name}-64.rbtf")
    if not os.path.exists(path):
        if not quiet:
            print(f"measuring {name} (64 x 64, ubo81, spp 4) -> {path}", flush=True)
        write_btf(generate(name, progress=not quiet, **SYNTH), path)
    return path


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--data", default=os.path.join(ROOT, "bench-data"))
    p.add_argument("--spp", type=int, default=32)
    p.add_argument("--width", type=int, default=240)
    p.add_argument("--height", type=int, default=180)
    p.add_argument("--ratio", type=float, default=0.25)
    p.add_argument("--materials", nargs="+", default=list(MATERIALS))
    p.add_argument("--scenes", nargs="+", default=list(SCENES))
    p.add_argument("--out", default=os.path.join(HERE, "results"))
    p.add_argument("-q", "--quiet", action="store_true")
    a = p.parse_args(argv)

    from encoder.compare import compare
    from encoder.degree import select_max_degree
    from encoder.ptm import encode_ptm
    from encoder.pwt import Target, encode_pwt
    from pwt_mitsuba.formats import open_btf

    os.makedirs(a.data, exist_ok=True)
    rows = []
    t0 = time.perf_counter()
    for m in a.materials:
        btf_path = material_btf(a.data, m, a.quiet)
        ref = open_btf(btf_path)
        degree, table = select_max_degree(ref)
        pwt = {b: os.path.join(a.data, f"{m}-64-pwt{a.ratio:g}-basis-{b}.pwt")
               for b in ("auto", "poly")}
        ptm = os.path.join(a.data, f"{m}-64-ptm-rgb.pwt")
        for b, f in pwt.items():
            if not os.path.exists(f):
                encode_pwt(ref, f, target=Target("ratio", a.ratio), max_degree=degree, basis=b,
                           progress=not a.quiet)
        if not os.path.exists(ptm):
            encode_ptm(ref, ptm, progress=not a.quiet)
        for s in a.scenes:
            name = f"{m}-{s}-r{a.ratio:g}"
            out = os.path.join(a.data, "compare", name)
            if not a.quiet:
                print(f"== {name}", flush=True)
            rep = compare(btf_path, os.path.join(ROOT, "scenes", f"{s}.xml"), out,
                          pwt_files=[("pwt-auto", pwt["auto"]), ("pwt-poly", pwt["poly"])],
                          ptm_file=ptm, spp=a.spp,
                          # sampling and filter_type pinned as the README's table was
                          # measured (the plugins' defaults: btf, stochastic)
                          params={"width": a.width, "height": a.height,
                                  "sampling": "cosine", "filter_type": "bilinear"},
                          quiet=True)
            keep = os.path.join(a.out, "compare", name)
            os.makedirs(keep, exist_ok=True)
            for f in ("figure.png", "report.md", "report.json"):
                shutil.copyfile(os.path.join(out, f), os.path.join(keep, f))
            M = rep["methods"]
            keys = ("bytes", "ratio_to_ptm_rgb", "btf_rmse", "image_rmse", "flip", "ssim",
                    "render_time_vs_gt")
            rows.append({"material": m, "scene": s, "degree": degree,
                         "holdout_rmse_by_degree": table,
                         "pwt": {k: M["pwt-auto"][k] for k in keys},
                         "pwt_poly": {k: M["pwt-poly"][k] for k in keys},
                         "ptm": {k: M["ptm"][k] for k in keys}})
    res = {"spp": a.spp, "film": [a.width, a.height], "ratio": a.ratio, "synth": SYNTH,
           "rows": rows, "seconds": time.perf_counter() - t0}
    tag = f"compare_all-r{a.ratio:g}"
    with open(os.path.join(a.out, f"{tag}.json"), "w") as f:
        json.dump(res, f, indent=2)
    md = [f"Measured by `bench/compare_all.py`: built-in materials (64 x 64 texels, 81 x 81 UBO "
          f"directions), each scene at {a.width} x {a.height}, {a.spp} spp, one seed for all "
          f"methods; errors against the ground-truth `btf` render.  PWT at <= {a.ratio:g} x "
          f"PTM-RGB bytes with the polynomial degree chosen by held-out lights: *auto* = "
          f"`--basis auto` (the default; polynomials or up to 8 principal light functions per "
          f"subband), *poly* = `--basis poly`.  Render time is a ratio to GT measured in the "
          f"same run.", "",
          "| material | scene | degree | auto x PTM bytes | image RMSE auto / poly / PTM | "
          "FLIP auto / poly / PTM | SSIM auto / poly / PTM | time / GT auto / poly / PTM "
          "| auto beats PTM (RMSE and FLIP) |",
          "|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        w, q, t = r["pwt"], r["pwt_poly"], r["ptm"]
        better = "yes" if (w["image_rmse"] < t["image_rmse"] and w["flip"] < t["flip"]) else "**no**"
        md.append(f"| {r['material']} | {r['scene']} | {r['degree']} | "
                  f"{w['ratio_to_ptm_rgb']:.3f} | {w['image_rmse']:.5f} / {q['image_rmse']:.5f} / "
                  f"{t['image_rmse']:.5f} | {w['flip']:.4f} / {q['flip']:.4f} / {t['flip']:.4f} | "
                  f"{w['ssim']:.4f} / {q['ssim']:.4f} / {t['ssim']:.4f} | "
                  f"{w['render_time_vs_gt']:.2f} / {q['render_time_vs_gt']:.2f} / "
                  f"{t['render_time_vs_gt']:.2f} | {better} |")
    with open(os.path.join(a.out, f"{tag}.md"), "w") as f:
        f.write("\n".join(md) + "\n")
    print("\n".join(md))


if __name__ == "__main__":
    main()
