"""Measure the encoder Goals of issue 4 on the built-in synthetic materials.

For each of corduroy, leather, brushed_metal and pebbles at 64 x 64 texels
and UBO 81 x 81 directions (measured once by :func:`encoder.synth.generate`
with ``spp`` 4, ``depth`` 3, ``seed`` 0 and cached as ``DATA/<material>-64.rbtf``),
this script encodes and scores, with the functions ``pwt-eval`` uses
(:func:`encoder.evaluate.evaluate` on the file written to disk):

* PTM-RGB and PTM-LRGB (Malzbender 2001);
* PWT (default settings: CDF 9/7, automatic depth, degree <= 6, 16 bits) with
  budgets of 25 % and 50 % of the PTM-RGB bytes;
* per-view PCA with K = 1 and K = 2 components, and PWT with the PCA file's
  exact size as its budget (equal bytes);
* the time to just read the BTF (open + decode every view) and the PWT encode
  time at the default budget, in the same run, after one untimed warm-up read.

It writes ``bench/results/encoder_goals.json`` (every number) and
``bench/results/encoder_goals.md`` (the tables for the README).  Rerunning
reuses the cached BTFs (their generator settings are checked).

Example
-------
``PYTHONPATH=. python bench/encoder_goals.py``  (first run ~15 min for the data,
then ~3 min per material on 2 cores)

``PYTHONPATH=. python bench/encoder_goals.py --materials pebbles --data /tmp/bd``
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
if ROOT not in sys.path:
    sys.path.insert(0, ROOT)

import drjit as dr  # noqa: E402

from pwt_mitsuba.atomic import atomic_output  # noqa: E402
from pwt_mitsuba.errors import BTFError  # noqa: E402
from pwt_mitsuba.formats import open_btf, write_btf  # noqa: E402

MATERIALS = ("corduroy", "leather", "brushed_metal", "pebbles", "glazed_tiles")
SIZE, DIRECTIONS, SPP, DEPTH, SEED = 64, "ubo81", 4, 3, 0
PCA_K = (1, 2)
PWT_SETTINGS = ("cdf97, automatic depth, max degree 6, --basis auto with up to round(32 R) "
                "principal light functions per view in [8, 16] for a budget of R x PTM-RGB "
                "(8 at 25 %, 16 at 50 %), 16 bits")


def dataset(data_dir, material, log):
    """The cached BTF of ``material`` (generated on first use)."""
    path = os.path.join(data_dir, f"{material}-{SIZE}.rbtf")
    if not os.path.exists(path):
        from encoder.synth import generate
        os.makedirs(data_dir, exist_ok=True)
        log(f"{material}: generating {path} ({SIZE} x {SIZE}, {DIRECTIONS}, spp {SPP}, "
            f"depth {DEPTH}, seed {SEED}) ...")
        t0 = time.perf_counter()
        write_btf(generate(material, size=SIZE, directions=DIRECTIONS, spp=SPP, depth=DEPTH,
                           seed=SEED, progress=sys.stderr.isatty()), path)
        log(f"{material}: generated in {time.perf_counter() - t0:.0f} s")
    btf = open_btf(path)
    m = btf.meta
    want = {"spp": SPP, "depth": DEPTH, "seed": SEED}
    got = {k: m.get(k) for k in want}
    name = (m.get("material") or {}).get("name")
    if (got != want or name != material or (btf.width, btf.height) != (SIZE, SIZE)
            or btf.n_views != 81 or btf.n_lights != 81):
        raise BTFError(path, f"cached BTF does not match the benchmark settings (material "
                             f"{name}, {btf.width} x {btf.height}, {btf.n_views} x "
                             f"{btf.n_lights}, {got}); delete it to regenerate")
    return path


def read_time(path):
    """Seconds to open the BTF and decode every view."""
    t0 = time.perf_counter()
    b = open_btf(path)
    for i in range(b.n_views):
        dr.eval(b.view(i))
    dr.sync_thread()
    return time.perf_counter() - t0


def score(ref_path, pwt_path):
    from encoder.evaluate import evaluate
    ev = evaluate(open_btf(ref_path), open_btf(pwt_path))
    return {k: ev[k] for k in ("rmse", "psnr", "bytes", "ptm_rgb_bytes", "ratio_vs_ptm_rgb",
                               "ratio_vs_raw_float16")}


def _psnr(peak, mse):
    import math
    return math.inf if mse <= 0 else 10.0 * math.log10(peak * peak / mse)


def measure(material, path, work, log):
    from encoder.pca import encode_pca
    from encoder.ptm import encode_ptm
    from encoder.pwt import Target, encode_pwt
    out = {"material": material, "input": os.path.relpath(path, ROOT),
           "load_average_1min": os.getloadavg()[0]}
    read_time(path)                                   # warm-up (file cache, kernels)
    out["read_s"] = read_time(path)
    for kind in ("ptm-rgb", "ptm-lrgb"):
        f = os.path.join(work, f"{kind}.pwt")
        encode_ptm(open_btf(path), f, progress=False, kind=kind)
        out[kind] = score(path, f)
        log(f"{material}: {kind:8s} PSNR {out[kind]['psnr']:.2f} dB  RMSE {out[kind]['rmse']:.5g}")
    for r in (0.25, 0.5):
        f = os.path.join(work, f"pwt-{r}.pwt")
        t0 = time.perf_counter()
        rep = encode_pwt(open_btf(path), f, target=Target("ratio", r), progress=False)
        t = time.perf_counter() - t0
        out[f"pwt_{int(r * 100)}"] = dict(score(path, f), encode_s=t,
                                          budget_bytes=rep["budget_bytes"],
                                          timings=rep["timings"], delta=rep["delta"],
                                          encoder_rmse=rep["rmse"],
                                          fit_floor_psnr=_psnr(rep["peak"],
                                                               rep["fit_residual_mse"]))
        log(f"{material}: pwt <= {r:.0%} PSNR {out[f'pwt_{int(r * 100)}']['psnr']:.2f} dB  "
            f"({rep['bytes']} bytes, encode {t:.1f} s)")
    # the same 50 % budget with the 25 % default's 8 principal light functions per view
    # (the default scales them with the budget: 16 at 50 %)
    f = os.path.join(work, "pwt-0.5-k8.pwt")
    encode_pwt(open_btf(path), f, target=Target("ratio", 0.5), pca_components=8,
               progress=False)
    out["pwt_50_k8"] = score(path, f)
    log(f"{material}: pwt <= 50% --pca-components 8 PSNR {out['pwt_50_k8']['psnr']:.2f} dB")
    out["encode_s"] = out["pwt_25"]["encode_s"]
    out["encode_over_read"] = out["encode_s"] / out["read_s"]
    out["pca"] = []
    for k in PCA_K:
        f = os.path.join(work, f"pca-{k}.pwt")
        encode_pca(open_btf(path), f, components=k, progress=False)
        pca = score(path, f)
        g = os.path.join(work, f"pwt-pca-{k}.pwt")
        encode_pwt(open_btf(path), g, target=Target("size", pca["bytes"]), progress=False)
        pwt = score(path, g)
        out["pca"].append({"components": k, "pca": pca, "pwt": pwt})
        log(f"{material}: pca K={k} PSNR {pca['psnr']:.2f} dB vs PWT {pwt['psnr']:.2f} dB "
            f"at {pca['bytes']} bytes")
    p = out["ptm-rgb"]
    out["goals"] = {
        "pwt_25_beats_ptm_rgb": (out["pwt_25"]["rmse"] < p["rmse"]
                                 and out["pwt_25"]["bytes"] <= 0.25 * p["ptm_rgb_bytes"]),
        "pwt_50_gain_db": out["pwt_50"]["psnr"] - p["psnr"],
        "pwt_50_plus_3db": (out["pwt_50"]["psnr"] >= p["psnr"] + 3.0
                            and out["pwt_50"]["bytes"] <= 0.5 * p["ptm_rgb_bytes"]),
        **({"pwt_50_k8_gain_db": out["pwt_50_k8"]["psnr"] - p["psnr"],
            "pwt_50_k8_plus_3db": (out["pwt_50_k8"]["psnr"] >= p["psnr"] + 3.0
                                   and out["pwt_50_k8"]["bytes"] <= 0.5 * p["ptm_rgb_bytes"])}
           if "pwt_50_k8" in out else {}),
        "pwt_beats_pca": all(c["pwt"]["rmse"] < c["pca"]["rmse"]
                             and c["pwt"]["bytes"] <= c["pca"]["bytes"] for c in out["pca"]),
        "encode_under_60s": out["encode_s"] < 60.0,
        "encode_le_2x_read": out["encode_over_read"] <= 2.0,
    }
    return out


def yn(b):
    return "yes" if b else "**no**"


def markdown(res):
    s = res["settings"]
    lines = [
        f"Measured by `bench/encoder_goals.py` on {s['machine']} ({s['date']}): built-in "
        f"synthetic materials, {s['size']} x {s['size']} texels, {s['directions']} "
        f"({s['views']} views x {s['lights']} lights), measured with spp {s['spp']}, depth "
        f"{s['depth']}, seed {s['seed']}.  PWT: default settings ({s['pwt']}).  All errors are "
        "from `pwt-eval` (RMSE / PSNR over all views x lights x texels x channels, linear "
        "values, peak = max reference value); bytes are file sizes on disk; PTM-RGB = 18 "
        "bytes x texels x views.  Times are wall-clock seconds on a machine shared with other "
        "jobs (1-minute load average when each material started: "
        + ", ".join(f"{m['material']} {m['load_average_1min']:.1f}" for m in res["materials"])
        + "); read = open + decode every view, encode = `encode_pwt` at the default 25 % "
        "budget, measured back to back.  *Fit floor*: PSNR of the residual outside the span "
        "of the degree-6 polynomials and the view's 8 principal light functions of the 25 % "
        "encode (unquantised, "
        "nothing pruned), a bound no PWT budget can pass with these settings (a subband uses "
        "one of the two bases, so the reachable floor is somewhat lower); what it misses is "
        "light dependence neither basis captures plus the Monte Carlo noise of the "
        "measurement.  PCA columns: PCA PSNR vs PWT PSNR at the PCA file's size (bold: the "
        "better one).",
        "",
        "| material | PTM-RGB PSNR (RMSE) | PTM-LRGB PSNR | PWT <= 25 %: bytes, PSNR (RMSE) "
        "| PWT <= 50 %: PSNR (gain) | PCA K=1 vs PWT, equal bytes | PCA K=2 vs PWT, equal bytes "
        "| fit floor | read s | encode s | encode / read |",
        "|---|---|---|---|---|---|---|---:|---:|---:|---:|",
    ]
    for m in res["materials"]:
        p, lr, a, b = m["ptm-rgb"], m["ptm-lrgb"], m["pwt_25"], m["pwt_50"]
        cols = []
        for c in m["pca"]:
            a_, b_ = f"{c['pca']['psnr']:.2f}", f"{c['pwt']['psnr']:.2f}"
            if c["pwt"]["psnr"] > c["pca"]["psnr"]:
                b_ = f"**{b_}**"
            else:
                a_ = f"**{a_}**"
            cols.append(f"{a_} vs {b_} dB ({c['pca']['ratio_vs_ptm_rgb']:.3f} x)")
        lines.append(
            f"| {m['material']} | {p['psnr']:.2f} dB ({p['rmse']:.4g}) | {lr['psnr']:.2f} dB "
            f"| {a['ratio_vs_ptm_rgb']:.3f} x, **{a['psnr']:.2f} dB** ({a['rmse']:.4g}) "
            f"| **{b['psnr']:.2f} dB** ({b['psnr'] - p['psnr']:+.2f} dB) | {cols[0]} | {cols[1]} "
            f"| {a['fit_floor_psnr']:.2f} dB | {m['read_s']:.1f} | {m['encode_s']:.1f} "
            f"| {m['encode_over_read']:.2f} |")
    lines += ["", "| goal | " + " | ".join(m["material"] for m in res["materials"]) + " |",
              "|---|" + "---|" * len(res["materials"])]
    rows = [("PWT RMSE below PTM-RGB's at <= 25 % of its bytes", "pwt_25_beats_ptm_rgb", None),
            ("PWT >= PTM-RGB + 3 dB at <= 50 % of its bytes", "pwt_50_plus_3db",
             "pwt_50_gain_db"),
            ("... the same with 8 principal functions (`--pca-components 8`)",
             "pwt_50_k8_plus_3db", "pwt_50_k8_gain_db"),
            ("PWT beats per-view PCA at equal bytes (K = 1, 2)", "pwt_beats_pca", None),
            ("encode < 1 minute", "encode_under_60s", "encode_s"),
            ("encode <= 2 x read time", "encode_le_2x_read", "encode_over_read")]
    for label, key, num in rows:
        if any(key not in m["goals"] for m in res["materials"]):
            continue                                  # (a result file from an older script)
        cells = []
        for m in res["materials"]:
            g = m["goals"]
            if num in ("pwt_50_gain_db", "pwt_50_k8_gain_db"):
                cells.append(f"{yn(g[key])} ({g[num]:+.2f} dB)")
            elif num == "encode_s":
                cells.append(f"{yn(g[key])} ({m['encode_s']:.1f} s)")
            elif num == "encode_over_read":
                cells.append(f"{yn(g[key])} ({m['encode_over_read']:.2f} x)")
            else:
                cells.append(yn(g[key]))
        lines.append(f"| {label} | " + " | ".join(cells) + " |")
    lines.append("")
    return "\n".join(lines)


def main(argv=None):
    p = argparse.ArgumentParser(description="Measure the encoder Goals (issue 4).")
    p.add_argument("--data", default=os.path.join(ROOT, "bench-data"),
                   help="cache folder of the generated BTFs (default: bench-data/)")
    p.add_argument("--out", default=os.path.join(HERE, "results"),
                   help="folder of encoder_goals.json / .md (default: bench/results/)")
    p.add_argument("--materials", nargs="+", default=list(MATERIALS), choices=MATERIALS)
    a = p.parse_args(argv)

    def log(s):
        print(s, file=sys.stderr, flush=True)

    os.environ.setdefault("PWT_QUIET", "1")
    t_all = time.perf_counter()
    res = {"settings": {"size": SIZE, "directions": DIRECTIONS, "views": 81, "lights": 81,
                        "spp": SPP, "depth": DEPTH, "seed": SEED,
                        "pwt": PWT_SETTINGS,
                        "machine": f"{platform.machine()}, {os.cpu_count()} CPU cores, "
                                   f"Dr.Jit {dr.__version__}",
                        "date": time.strftime("%Y-%m-%d")},
           "materials": []}
    try:
        for m in a.materials:
            path = dataset(a.data, m, log)
            with tempfile.TemporaryDirectory(prefix="pwt-goals-") as work:
                res["materials"].append(measure(m, path, work, log))
    except BTFError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    res["total_s"] = time.perf_counter() - t_all
    os.makedirs(a.out, exist_ok=True)
    with atomic_output(os.path.join(a.out, "encoder_goals.json")) as tmp:
        with open(tmp, "w") as f:
            json.dump(res, f, indent=2, sort_keys=True)
            f.write("\n")
    md = markdown(res)
    with atomic_output(os.path.join(a.out, "encoder_goals.md")) as tmp:
        with open(tmp, "w") as f:
            f.write(md)
    print(md)
    return 0


if __name__ == "__main__":
    sys.exit(main())
