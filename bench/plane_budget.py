"""Image-space quality of the render budget: PWT with ``--max-planes`` vs the default and PTM.

    python bench/plane_budget.py [--planes 16] [--ratio 0.25] [--materials ...] [--scenes ...]
                                 [--spp 32] [--width 240 --height 180]

For each built-in material (the cached 64 x 64, 81 x 81 BTFs of ``bench/compare_all.py``)
this takes the default PWT file at ``--ratio`` x PTM-RGB bytes (``--basis auto``, degree
chosen by held-out lights), encodes the same with ``--max-planes`` (at most that many
coefficient planes per view, the lookup cost of the ``pwt`` BSDF), and runs
:func:`encoder.compare.compare` on each scene: ground truth, both PWT files and PTM-RGB,
same seed and spp.  It reports the planes each file makes the plugin store, BTF-space RMSE,
image RMSE and FLIP against the ground truth, and whether the capped file still beats
PTM-RGB in both.  Writes ``bench/results/plane_budget-r<ratio>.json`` / ``.md``.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(HERE)
sys.path.insert(0, ROOT)
sys.path.insert(0, HERE)

from compare_all import MATERIALS, SCENES, material_btf  # noqa: E402


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--planes", type=int, default=16)
    p.add_argument("--ratio", type=float, default=0.25)
    p.add_argument("--materials", nargs="+", default=list(MATERIALS))
    p.add_argument("--scenes", nargs="+", default=list(SCENES))
    p.add_argument("--spp", type=int, default=32)
    p.add_argument("--width", type=int, default=240)
    p.add_argument("--height", type=int, default=180)
    p.add_argument("--data", default=os.path.join(ROOT, "bench-data"))
    p.add_argument("--out", default=os.path.join(HERE, "results"))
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
        btf_path = material_btf(a.data, m, True)
        ref = open_btf(btf_path)
        degree, _ = select_max_degree(ref)
        full = os.path.join(a.data, f"{m}-64-pwt{a.ratio:g}-basis-auto.pwt")
        capped = os.path.join(a.data, f"{m}-64-pwt{a.ratio:g}-basis-auto-planes{a.planes}.pwt")
        ptm = os.path.join(a.data, f"{m}-64-ptm-rgb.pwt")
        planes = {}
        for path, cap in ((full, None), (capped, a.planes)):
            if not os.path.exists(path):
                encode_pwt(ref, path, target=Target("ratio", a.ratio), max_degree=degree,
                           basis="auto", max_planes=cap, progress=False)
        if not os.path.exists(ptm):
            encode_ptm(ref, ptm, progress=False)
        from encoder.info import render_planes
        from pwt_mitsuba.pwtfile import open_pwt
        for key, path in (("full", full), ("capped", capped)):
            with open_pwt(path) as f:
                planes[key] = render_planes(f)["planes"]
        for s in a.scenes:
            print(f"== {m} {s}", file=sys.stderr, flush=True)
            out = os.path.join(a.data, "compare", f"{m}-{s}-r{a.ratio:g}-planes{a.planes}")
            rep = compare(btf_path, os.path.join(ROOT, "scenes", f"{s}.xml"), out,
                          pwt_files=[("pwt-auto", full), ("pwt-capped", capped)],
                          ptm_file=ptm, spp=a.spp,
                          # sampling and filter_type pinned as the README's table was
                          # measured (the plugins' defaults: btf, stochastic)
                          params={"width": a.width, "height": a.height,
                                  "sampling": "cosine", "filter_type": "bilinear"},
                          quiet=True)
            M = rep["methods"]
            keys = ("bytes", "btf_rmse", "image_rmse", "flip", "render_time_vs_gt")
            rows.append({"material": m, "scene": s, "degree": degree, "planes": planes,
                         "pwt": {k: M["pwt-auto"][k] for k in keys},
                         "capped": {k: M["pwt-capped"][k] for k in keys},
                         "ptm": {k: M["ptm"][k] for k in keys}})
    res = {"planes": a.planes, "ratio": a.ratio, "spp": a.spp, "film": [a.width, a.height],
           "rows": rows, "seconds": time.perf_counter() - t0}
    tag = f"plane_budget-r{a.ratio:g}"
    os.makedirs(a.out, exist_ok=True)
    with open(os.path.join(a.out, f"{tag}.json"), "w") as f:
        json.dump(res, f, indent=2)
    md = [f"Measured by `bench/plane_budget.py`: built-in materials (64 x 64 texels, 81 x 81 "
          f"UBO directions), each scene at {a.width} x {a.height}, {a.spp} spp, one seed for "
          f"all methods; errors against the ground-truth `btf` render.  PWT at <= {a.ratio:g} x "
          f"PTM-RGB bytes, `--basis auto`, degree chosen by held-out lights: *default* (no plane "
          f"cap) and *capped* (`--max-planes {a.planes}`); planes = coefficient planes the "
          f"`pwt` BSDF stores per view (its lookup cost).  Render times are single renders "
          f"as a ratio to GT (noisy).", "",
          "| material | scene | planes default / capped | BTF RMSE default / capped / PTM "
          "| image RMSE default / capped / PTM | FLIP default / capped / PTM "
          "| time / GT default / capped | capped beats PTM (RMSE and FLIP) |",
          "|---|---|---|---|---|---|---|---|"]
    for r in rows:
        w, c, t = r["pwt"], r["capped"], r["ptm"]
        better = "yes" if (c["image_rmse"] < t["image_rmse"] and c["flip"] < t["flip"]) \
            else "**no**"
        md.append(f"| {r['material']} | {r['scene']} | {r['planes']['full']} / "
                  f"{r['planes']['capped']} | {w['btf_rmse']:.4f} / {c['btf_rmse']:.4f} / "
                  f"{t['btf_rmse']:.4f} | {w['image_rmse']:.5f} / {c['image_rmse']:.5f} / "
                  f"{t['image_rmse']:.5f} | {w['flip']:.4f} / {c['flip']:.4f} / {t['flip']:.4f} "
                  f"| {w['render_time_vs_gt']:.2f} / {c['render_time_vs_gt']:.2f} | {better} |")
    with open(os.path.join(a.out, f"{tag}.md"), "w") as f:
        f.write("\n".join(md) + "\n")
    print("\n".join(md))


if __name__ == "__main__":
    main()
