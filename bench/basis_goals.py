"""Measure the Goals of the per-subband light basis (issue 8) on the built-in materials.

For each built-in material at 64 x 64 texels and UBO 81 x 81 directions (the
cached BTFs of :mod:`bench.encoder_goals`, generated on first use), this script
encodes with :func:`encoder.pwt.encode_pwt` and scores with the functions
``pwt-eval`` uses (the file on disk, all views x lights x texels x channels):

* budgets of 25 % and 50 % of the PTM-RGB bytes, for
  ``--basis poly`` (polynomials only; ``--max-degree auto``, the CLI default,
  and ``--max-degree 6``, the best polynomial fit at the measured lights) and
  ``--basis auto`` (the CLI default: polynomials or up to 8 principal light
  functions per subband, ``--max-degree auto``);
* the held-out-light error (``pwt-eval --holdout 0.2``: re-encoded without every
  5th light at the same bytes, scored at those lights only) of each 25 % file;
* per-view PCA with K = 1 and 2 components, and ``--basis auto`` at the PCA
  file's exact size, both at the measured and at held-out lights;
* the *interpolation floor*: the held-out error of the uncompressed data
  interpolated barycentrically from the kept lights
  (:func:`encoder.evaluate.holdout_interpolation_floor`), which no tabulated
  light function (``auto``'s or PCA's) can beat by more than smoothing does.

Goals checked (glossy: brushed_metal, glazed_tiles; diffuse-looking: corduroy,
leather, pebbles):

* glossy: at <= 25 % of PTM-RGB, ``auto`` RMSE <= 1/3 of polynomial-only PWT's
  (the better of the two polynomial settings) at the same budget, and lower
  held-out RMSE than per-view PCA at equal bytes (K = 1, 2);
* diffuse-looking: ``auto`` is never worse than polynomial-only PWT (``--max-degree
  auto``, same budget), at 25 % and 50 %, at the measured and held-out lights.

Writes ``bench/results/basis_goals.json`` and ``.md``.

Example
-------
``PYTHONPATH=. python bench/basis_goals.py``  (about 4 minutes per material on 2 cores)
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import tempfile
import time

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(HERE)
sys.path.insert(0, ROOT)
sys.path.insert(0, HERE)

import drjit as dr  # noqa: E402

from encoder_goals import dataset, score, yn  # noqa: E402
from pwt_mitsuba.atomic import atomic_output  # noqa: E402
from pwt_mitsuba.errors import BTFError  # noqa: E402
from pwt_mitsuba.formats import open_btf  # noqa: E402

GLOSSY = ("brushed_metal", "glazed_tiles")
DIFFUSE = ("corduroy", "leather", "pebbles")
MATERIALS = DIFFUSE + GLOSSY
CONFIGS = {                      # name: encode_pwt keywords
    "poly": dict(basis="poly", max_degree="auto"),
    "poly6": dict(basis="poly", max_degree=6),
    "auto": dict(basis="auto", max_degree="auto", pca_components=8),
}
HOLDOUT = 0.2
PCA_K = (1, 2)


def holdout(ref_path, pwt_path):
    from encoder.evaluate import holdout_evaluate
    with open_btf(pwt_path) as t:
        r = holdout_evaluate(open_btf(ref_path), t, HOLDOUT)
    return {k: r[k] for k in ("rmse", "psnr")}


def measure(material, path, work, log):
    from encoder.pca import encode_pca
    from encoder.pwt import Target, encode_pwt
    from encoder.evaluate import holdout_interpolation_floor
    out = {"material": material, "glossy": material in GLOSSY, "input": os.path.relpath(path, ROOT)}
    out["holdout_floor"] = holdout_interpolation_floor(open_btf(path), HOLDOUT)["rmse"]
    for r in (0.25, 0.5):
        for name, kw in CONFIGS.items():
            if r == 0.5 and name == "poly6":
                continue
            f = os.path.join(work, f"{name}-{r}.pwt")
            t0 = time.perf_counter()
            rep = encode_pwt(open_btf(path), f, target=Target("ratio", r), progress=False, **kw)
            res = dict(score(path, f), encode_s=time.perf_counter() - t0,
                       max_degree=rep["max_degree"], basis_use=rep["basis_use"])
            if r == 0.25:
                res["holdout"] = holdout(path, f)
            out[f"{name}_{int(r * 100)}"] = res
            log(f"{material}: {name:5s} <= {r:.0%}: RMSE {res['rmse']:.5f} "
                f"(degree {rep['max_degree']}, {rep['basis_use']})"
                + (f", held-out RMSE {res['holdout']['rmse']:.5f}" if "holdout" in res else ""))
    out["pca"] = []
    for k in PCA_K:
        f = os.path.join(work, f"pca-{k}.pwt")
        encode_pca(open_btf(path), f, components=k, progress=False)
        pca = dict(score(path, f), holdout=holdout(path, f))
        g = os.path.join(work, f"auto-pca-{k}.pwt")
        encode_pwt(open_btf(path), g, target=Target("size", pca["bytes"]), progress=False,
                   **CONFIGS["auto"])
        auto = dict(score(path, g), holdout=holdout(path, g))
        out["pca"].append({"components": k, "pca": pca, "auto": auto})
        log(f"{material}: pca K={k}: RMSE {pca['rmse']:.5f} (held-out {pca['holdout']['rmse']:.5f})"
            f" vs auto {auto['rmse']:.5f} (held-out {auto['holdout']['rmse']:.5f}) at "
            f"{pca['bytes']} bytes")
    a, p, p6 = out["auto_25"], out["poly_25"], out["poly6_25"]
    best_poly = min(p["rmse"], p6["rmse"])
    g = {"auto_over_best_poly_25": a["rmse"] / best_poly}
    if out["glossy"]:
        g["third_of_poly_rmse_25"] = a["rmse"] <= best_poly / 3.0
        g["beats_pca_holdout"] = all(c["auto"]["holdout"]["rmse"] < c["pca"]["holdout"]["rmse"]
                                     and c["auto"]["bytes"] <= c["pca"]["bytes"]
                                     for c in out["pca"])
    else:
        g["never_worse_than_poly"] = (
            out["auto_25"]["rmse"] <= out["poly_25"]["rmse"]
            and out["auto_50"]["rmse"] <= out["poly_50"]["rmse"]
            and a["holdout"]["rmse"] <= p["holdout"]["rmse"])
    out["goals"] = g
    return out


def markdown(res):
    s = res["settings"]
    lines = [
        f"Measured by `bench/basis_goals.py` on {s['machine']} ({s['date']}): built-in "
        f"materials, {s['size']} x {s['size']} texels, ubo81 (81 views x 81 lights), spp 4, "
        "depth 3, seed 0.  RMSE from `pwt-eval` over all views x lights x texels x channels "
        "(linear values); *held-out*: `pwt-eval --holdout 0.2` (re-encoded without every 5th "
        "light at the same bytes, scored at those lights).  `poly`: `--basis poly "
        "--max-degree auto`; `poly6`: `--basis poly --max-degree 6`; `auto`: `--basis auto "
        "--pca-components 8 --max-degree auto` (the CLI default).  Budgets are fractions of "
        "the PTM-RGB bytes (18 B x texels x views); every file is at or under its budget.",
        "",
        "| material | poly 25 %: RMSE (held-out) | poly6 25 %: RMSE (held-out) | **auto 25 %**: "
        "RMSE (held-out) | auto / best poly | poly 50 % | auto 50 % | subbands of auto 25 %: "
        "poly / pca / pruned | interpolation floor (held-out) |",
        "|---|---|---|---|---:|---:|---:|---|---:|",
    ]
    for m in res["materials"]:
        p, p6, a = m["poly_25"], m["poly6_25"], m["auto_25"]
        u = a["basis_use"]
        lines.append(
            f"| {m['material']} | {p['rmse']:.4f} ({p['holdout']['rmse']:.4f}) "
            f"| {p6['rmse']:.4f} ({p6['holdout']['rmse']:.4f}) "
            f"| **{a['rmse']:.4f}** ({a['holdout']['rmse']:.4f}) "
            f"| {m['goals']['auto_over_best_poly_25']:.3f} | {m['poly_50']['rmse']:.4f} "
            f"| {m['auto_50']['rmse']:.4f} | {u['poly']} / {u['pca']} / {u['pruned']} "
            f"| {m['holdout_floor']:.4f} |")
    lines += ["", "Per-view PCA vs `auto` at the PCA file's size: RMSE at the measured lights "
              "(held-out lights).", "",
              "| material | K | bytes (x PTM-RGB) | PCA | auto |", "|---|---:|---|---|---|"]
    for m in res["materials"]:
        for c in m["pca"]:
            pc, au = c["pca"], c["auto"]
            lines.append(f"| {m['material']} | {c['components']} | {pc['bytes']} "
                         f"({pc['ratio_vs_ptm_rgb']:.3f} x) | {pc['rmse']:.4f} "
                         f"({pc['holdout']['rmse']:.4f}) | {au['rmse']:.4f} "
                         f"({au['holdout']['rmse']:.4f}) |")
    lines += ["", "| goal | material | met |", "|---|---|---|"]
    for m in res["materials"]:
        g = m["goals"]
        if m["glossy"]:
            lines.append(f"| auto RMSE <= 1/3 of polynomial-only at <= 25 % | {m['material']} "
                         f"| {yn(g['third_of_poly_rmse_25'])} "
                         f"({g['auto_over_best_poly_25']:.3f} x) |")
            lines.append(f"| auto beats per-view PCA at equal bytes on held-out lights | "
                         f"{m['material']} | {yn(g['beats_pca_holdout'])} |")
        else:
            lines.append(f"| auto never worse than polynomial-only (25 %, 50 %, held-out) | "
                         f"{m['material']} | {yn(g['never_worse_than_poly'])} |")
    lines.append("")
    return "\n".join(lines)


def _write(out, res) -> int:
    """Write basis_goals.json and .md (each complete or not at all) and print the tables."""
    os.makedirs(out, exist_ok=True)
    for name, text in (("basis_goals.json", json.dumps(res, indent=2, sort_keys=True) + "\n"),
                       ("basis_goals.md", markdown(res))):
        with atomic_output(os.path.join(out, name)) as tmp:
            with open(tmp, "w") as f:
                f.write(text)
    print(markdown(res))
    return 0


def main(argv=None):
    p = argparse.ArgumentParser(description="Measure the light-basis Goals (issue 8).")
    p.add_argument("--data", default=os.path.join(ROOT, "bench-data"))
    p.add_argument("--out", default=os.path.join(HERE, "results"))
    p.add_argument("--materials", nargs="+", default=list(MATERIALS), choices=MATERIALS)
    p.add_argument("--add-floor", action="store_true",
                   help="only add the interpolation floor to an existing basis_goals.json "
                        "and rewrite the tables")
    a = p.parse_args(argv)
    if a.add_floor:
        from encoder.evaluate import holdout_interpolation_floor
        jp = os.path.join(a.out, "basis_goals.json")
        with open(jp) as f:
            res = json.load(f)
        for m in res["materials"]:
            m["holdout_floor"] = holdout_interpolation_floor(
                open_btf(os.path.join(ROOT, m["input"])), HOLDOUT)["rmse"]
        return _write(a.out, res)

    def log(s):
        print(s, file=sys.stderr, flush=True)

    res = {"settings": {"size": 64, "machine": f"{platform.machine()}, {os.cpu_count()} CPU "
                                               f"cores, Dr.Jit {dr.__version__}",
                        "date": time.strftime("%Y-%m-%d")}, "materials": []}
    t0 = time.perf_counter()
    try:
        for m in a.materials:
            path = dataset(a.data, m, log)
            with tempfile.TemporaryDirectory(prefix="pwt-basis-") as work:
                res["materials"].append(measure(m, path, work, log))
    except BTFError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    res["total_s"] = time.perf_counter() - t0
    return _write(a.out, res)


if __name__ == "__main__":
    sys.exit(main())
