"""Quality vs render cost of the principal light functions (``--pca-components``).

    python bench/basis_cost.py [--materials leather glazed_tiles] [--scenes preview grazing]
                               [--ratio 0.25] [--spp 32] [--rounds 3]

For each material (the cached 64 x 64, 81 x 81 BTFs of ``bench/encoder_goals.py``)
this encodes PWT at ``--ratio`` x PTM-RGB bytes with ``--basis poly`` and with
``--basis auto`` at K = 2, 4 and 8 principal light functions per view, and at
K = 8 with ``--max-planes 16`` (degree chosen by held-out lights), scores each file in BTF space (``pwt-eval``'s RMSE)
and renders each scene with the ground truth and every file, same seed and spp,
``--rounds`` times interleaved after a warm-up; it reports the median render
time as a ratio to the ground truth's (measured in the same run), the image
RMSE against the ground truth and the number of coefficient planes the plugin
fetches per view.  Writes ``bench/results/basis_cost.json`` and ``.md``.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(HERE)
sys.path.insert(0, ROOT)
sys.path.insert(0, HERE)

KS = (2, 4, 8)


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--materials", nargs="+", default=["leather", "glazed_tiles"])
    p.add_argument("--scenes", nargs="+", default=["preview", "grazing"])
    p.add_argument("--ratio", type=float, default=0.25)
    p.add_argument("--spp", type=int, default=32)
    p.add_argument("--rounds", type=int, default=3)
    p.add_argument("--data", default=os.path.join(ROOT, "bench-data"))
    p.add_argument("--out", default=os.path.join(HERE, "results"))
    a = p.parse_args(argv)

    from encoder_goals import dataset
    from encoder.evaluate import evaluate
    from encoder import metrics
    from encoder.pwt import Target, encode_pwt
    from encoder.render import load_scene, render
    from pwt_mitsuba.atomic import atomic_output
    from pwt_mitsuba.formats import open_btf

    def log(s):
        print(s, file=sys.stderr, flush=True)

    rows = []
    for m in a.materials:
        ref = dataset(a.data, m, log)
        files = {"poly": dict(basis="poly")}
        files.update({f"auto K={k}": dict(basis="auto", pca_components=k) for k in KS})
        files["auto K=8, max 16 planes"] = dict(basis="auto", pca_components=8, max_planes=16)
        paths = {}
        for name, kw in files.items():
            safe = "".join(ch for ch in name if ch.isalnum())
            path = os.path.join(a.data, f"{m}-64-cost-r{a.ratio:g}-{safe}.pwt")
            if not os.path.exists(path):
                encode_pwt(open_btf(ref), path, target=Target("ratio", a.ratio), max_degree="auto",
                           progress=False, **kw)
            paths[name] = path
        btf_rmse = {n: evaluate(open_btf(ref), open_btf(pth))["rmse"] for n, pth in paths.items()}
        for s in a.scenes:
            runs = {"gt": ("btf", ref)}
            runs.update({n: ("pwt", pth) for n, pth in paths.items()})
            # cosine and bilinear: as the README's table was measured
            scenes = {n: load_scene(os.path.join(ROOT, "scenes", f"{s}.xml"),
                                    {"btf": pth, "bsdf_type": t, "sampling": "cosine",
                                     "filter_type": "bilinear"})
                      for n, (t, pth) in runs.items()}
            imgs = {n: render(sc, a.spp, 0)[0] for n, sc in scenes.items()}   # warm-up
            times = {n: [] for n in scenes}
            for _ in range(a.rounds):
                for n, sc in scenes.items():
                    times[n].append(render(sc, a.spp, 0)[1])
            med = {n: statistics.median(v) for n, v in times.items()}
            gt = metrics.as_compute(imgs["gt"])
            for n in paths:
                bsdf = next(sh.bsdf() for sh in scenes[n].shapes()
                            if hasattr(sh.bsdf(), "plane_ids"))
                rows.append({"material": m, "scene": s, "method": n, "btf_rmse": btf_rmse[n],
                             "image_rmse": metrics.rmse(gt, metrics.as_compute(imgs[n])),
                             "time_vs_gt": med[n] / med["gt"], "planes": len(bsdf.plane_ids),
                             "tabulated": bsdf.K, "bytes": os.path.getsize(paths[n])})
                r = rows[-1]
                log(f"{m} {s} {n}: BTF RMSE {r['btf_rmse']:.5f}, image RMSE "
                    f"{r['image_rmse']:.5f}, {r['planes']} planes, time / GT {r['time_vs_gt']:.2f}")
    res = {"ratio": a.ratio, "spp": a.spp, "rounds": a.rounds, "load_average_1min": os.getloadavg()[0],
           "rows": rows}
    md = [f"Measured by `bench/basis_cost.py` (PWT at <= {a.ratio:g} x PTM-RGB bytes, 64 x 64 "
          f"texels, 81 x 81 directions; scenes at their default size, {a.spp} spp; render time = "
          f"median of {a.rounds} interleaved renders as a ratio to the ground truth's in the same "
          f"run, llvm_ad_rgb, 1-minute load average {res['load_average_1min']:.1f}; planes = "
          f"coefficient planes the plugin fetches per view, of which `3 K` at most belong to "
          f"the tabulated functions):", "",
          "| material | scene | method | BTF RMSE | image RMSE | planes | time / GT |",
          "|---|---|---|---:|---:|---:|---:|"]
    for r in rows:
        md.append(f"| {r['material']} | {r['scene']} | {r['method']} | {r['btf_rmse']:.4f} | "
                  f"{r['image_rmse']:.5f} | {r['planes']} | {r['time_vs_gt']:.2f} |")
    os.makedirs(a.out, exist_ok=True)
    for name, text in (("basis_cost.json", json.dumps(res, indent=2) + "\n"),
                       ("basis_cost.md", "\n".join(md) + "\n")):
        with atomic_output(os.path.join(a.out, name)) as tmp:
            with open(tmp, "w") as f:
                f.write(text)
    print("\n".join(md))
    return 0


if __name__ == "__main__":
    sys.exit(main())
