"""Both entropy coders side by side (issue 29), as rate-distortion curves in one run.

Per input, :func:`encoder.rd.rate_distortion` encodes PWT with ``encode_pwt``'s defaults
(CDF 9/7, degree <= 6, ``--basis auto``) at every ``--ratios`` budget with ``--coder lzma`` and with
``--coder range``, and scores every file with ``pwt-eval``'s function; it adds PTM-RGB and
the DFMF curve (float16 YUV, the largest K that fits each budget).  From the curves:

* **bytes at equal RMSE** (goal 1): at each LZMA point, the range curve's bytes at that
  RMSE (piecewise linear in log bytes over log RMSE between the two range points around
  it; a point outside the range curve's span is not compared), and the saving
  ``1 - range / lzma``;
* **RMSE at equal bytes**: each coder's RMSE at the same ``--ratio``;
* **goal 2**: each coder's RMSE at 5 % of PTM-RGB's bytes against PTM-RGB's;
* **goal 3**: the DFMF curve's RMSE at the PWT file's bytes at 25 % (the same log-log
  interpolation) over the PWT file's RMSE;
* **load**: open and decode every view of both 25 % files (``PWTKind.packets``), the
  minimum of 3 alternated runs in this process, as a ratio.

``PYTHONPATH=. python bench/coders.py BTF... [--ratios ...] [--out bench/results/coders]``
writes ``<out>.json`` (every point) and ``<out>.md`` (the tables).

``PYTHONPATH=. python bench/coders.py --load LZMA.pwt RANGE.pwt [LZMA.pwt RANGE.pwt ...]
[--out ...]`` only times the loads of each pair (what the curves' files give; run it on a
quiet machine), into ``<out>-load.json`` / ``.md``; ``--encode BTF...`` only times both
coders' default encodes (``--ratio 0.25``) of each input, alternated, into
``<out>-encode.json`` / ``.md``; ``--real BTF... [--ratios 0.2 0.25] [--keep DIR]`` only
measures goal 1 at real size (:func:`real_size`: LZMA at 0.25, range at each ratio, the
encoders' exact RMSE, no ``pwt-eval`` pass), into ``<out>-real.json`` / ``.md``.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import platform
import sys
import tempfile
import time

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(HERE)
sys.path.insert(0, ROOT)

from encoder.rd import rate_distortion  # noqa: E402
from pwt_mitsuba.atomic import atomic_output  # noqa: E402
from pwt_mitsuba.formats import open_btf  # noqa: E402

RATIOS = (0.05, 0.1, 0.15, 0.25, 0.35, 0.5)
LZMA, RANGE = "pwt-cdf97-auto", "pwt-cdf97-auto-range"


def log(s):
    print(s, file=sys.stderr, flush=True)


def at_rmse(curve, rmse):
    """Bytes of ``curve`` (``[(bytes, rmse)]``) at ``rmse`` by log-log interpolation
    between the two points around it (``None`` outside the curve's span)."""
    pts = sorted(curve, key=lambda p: p[1])
    for (b0, e0), (b1, e1) in zip(pts, pts[1:]):
        if e0 <= rmse <= e1 and e1 > e0:
            t = (math.log(rmse) - math.log(e0)) / (math.log(e1) - math.log(e0))
            return math.exp(math.log(b0) + t * (math.log(b1) - math.log(b0)))
    if pts and any(abs(e - rmse) <= 1e-12 * rmse for _, e in pts):
        return min(b for b, e in pts if abs(e - rmse) <= 1e-12 * rmse)
    return None


def at_bytes(curve, nbytes):
    """RMSE of ``curve`` at ``nbytes`` (log-log; ``None`` outside its span)."""
    pts = sorted(curve)
    for (b0, e0), (b1, e1) in zip(pts, pts[1:]):
        if b0 <= nbytes <= b1 and b1 > b0:
            t = (math.log(nbytes) - math.log(b0)) / (math.log(b1) - math.log(b0))
            return math.exp(math.log(e0) + t * (math.log(e1) - math.log(e0)))
    return None


def load_s(path) -> float:
    """Seconds to open ``path`` and decode every view's packets (each evaluated: an
    unevaluated scatter would wait in Dr.Jit's queue, holding its inputs)."""
    import drjit as dr
    t = time.perf_counter()
    f = open_btf(path)
    try:
        for i in range(f.n_views):
            dr.eval(f.kind.packets(i))
    finally:
        f.close()
    return time.perf_counter() - t


def measure(path, ratios, dfmf, keep):
    btf = open_btf(path)
    name = os.path.basename(path).split(".")[0]
    work = os.path.join(keep, name) if keep else tempfile.mkdtemp(prefix="pwt-coders-")
    os.makedirs(work, exist_ok=True)
    log(f"{name}: curves of both coders ...")
    rd = rate_distortion(btf, ratios=ratios, wavelets=("cdf97",), bases=("auto",),
                         components=(), coders=("lzma", "range"), dfmf=dfmf, workdir=work,
                         log=lambda s: log(f"  {s}"))
    pts = rd["points"]
    curve = {m: [(p["bytes"], p["rmse"]) for p in pts if p["method"] == m]
             for m in (LZMA, RANGE, "dfmf")}
    by = {(p["method"], p["setting"]): p for p in pts}
    ptm = next(p for p in pts if p["method"] == "ptm-rgb")
    rows = []
    for r in ratios:
        lz, rg = by.get((LZMA, f"ratio {r:g}")), by.get((RANGE, f"ratio {r:g}"))
        if lz is None or rg is None:
            continue
        b = at_rmse(curve[RANGE], lz["rmse"])
        rows.append({"ratio": r, "lzma_bytes": lz["bytes"], "lzma_rmse": lz["rmse"],
                     "range_bytes": rg["bytes"], "range_rmse": rg["rmse"],
                     "range_bytes_at_lzma_rmse": b,
                     "saved_at_equal_rmse": None if b is None else 1 - b / lz["bytes"],
                     "rmse_drop_at_equal_budget": 1 - rg["rmse"] / lz["rmse"],
                     "lzma_encode_s": lz["encode_s"], "range_encode_s": rg["encode_s"]})
    out = {"input": name, "width": rd["width"], "height": rd["height"],
           "n_views": rd["n_views"], "n_lights": rd["n_lights"],
           "ptm_rgb_bytes": rd["ptm_rgb_bytes"], "ptm_rgb_rmse": ptm["rmse"], "rows": rows,
           "points": pts, "skipped": rd["skipped"]}
    for coder, m in (("lzma", LZMA), ("range", RANGE)):
        p5 = by.get((m, f"ratio {0.05:g}"))
        if p5:
            out[f"{coder}_5pc_rmse_over_ptm"] = p5["rmse"] / ptm["rmse"]
        p25 = by.get((m, f"ratio {0.25:g}"))
        if p25 and curve["dfmf"]:
            d = at_bytes(curve["dfmf"], p25["bytes"])
            out[f"{coder}_25pc_dfmf_rmse"] = d
            out[f"{coder}_25pc_dfmf_over_pwt"] = None if d is None else d / p25["rmse"]
    files = {c: os.path.join(work, f"{m}-r0.25.pwt") for c, m in (("lzma", LZMA),
                                                                  ("range", RANGE))}
    if all(os.path.exists(f) for f in files.values()):
        for f in files.values():
            load_s(f)                                       # warm-up (kernels, cache)
        t = {c: [] for c in files}
        for _ in range(3):
            for c, f in files.items():
                t[c].append(load_s(f))
        out["load_s"] = {c: min(v) for c, v in t.items()}
        out["load_range_over_lzma"] = out["load_s"]["range"] / out["load_s"]["lzma"]
    return out


def load_pairs(paths, rounds=3):
    """Per pair ``(lzma file, range file)``: the minimum over ``rounds`` alternated loads
    of each (after one untimed load of each), and their ratio."""
    out = []
    for a, b in zip(paths[::2], paths[1::2]):
        for f in (a, b):
            load_s(f)
        t = {a: [], b: []}
        for _ in range(rounds):
            for f in (a, b):
                t[f].append(load_s(f))
        out.append({"lzma": a, "range": b, "lzma_s": min(t[a]), "range_s": min(t[b]),
                    "ratio": min(t[b]) / min(t[a]), "lzma_all": t[a], "range_all": t[b],
                    "lzma_bytes": os.path.getsize(a), "range_bytes": os.path.getsize(b)})
        log(f"{os.path.basename(b)}: {out[-1]['ratio']:.2f} x")
    return out


def encode_times(paths, rounds=2):
    """Per input: the minimum over ``rounds`` alternated default encodes with each coder."""
    from encoder.pwt import Target, encode_pwt
    out = []
    with tempfile.TemporaryDirectory(prefix="pwt-coders-") as d:
        for path in paths:
            t = {"lzma": [], "range": []}
            btf = open_btf(path)
            for _ in range(rounds):
                for coder in t:
                    t0 = time.perf_counter()
                    encode_pwt(btf, os.path.join(d, f"{coder}.pwt"), target=Target("ratio", 0.25),
                               coder=coder, progress=False)
                    t[coder].append(time.perf_counter() - t0)
            btf.close()
            out.append({"input": os.path.basename(path).split(".")[0],
                        "lzma_s": min(t["lzma"]), "range_s": min(t["range"]),
                        "ratio": min(t["range"]) / min(t["lzma"]), "all": t})
            log(f"{out[-1]['input']}: encode range / LZMA {out[-1]['ratio']:.2f}")
    return out


def real_size(path, ratios, keep):
    """Goal 1 at real size, where ``pwt-eval`` over every value and a curve of six points
    per coder would take hours: ``encode_pwt``'s defaults at ``--ratio 0.25`` with LZMA and
    at each of ``ratios`` with the range coder, scored by the encoder's own exact RMSE
    (its report); the range bytes at the LZMA file's RMSE by :func:`at_rmse`.  An encode
    whose file and report (``<key>.pwt``, ``<key>.json``) are already in ``keep`` is
    reused."""
    from encoder.pwt import Target, encode_pwt
    os.makedirs(keep, exist_ok=True)
    name = os.path.basename(path).split(".")[0]
    points = {}
    for coder, r in [("lzma", 0.25)] + [("range", r) for r in sorted(ratios)]:
        key = f"{coder}-{r:g}"
        pwt, rep = os.path.join(keep, key + ".pwt"), os.path.join(keep, key + ".json")
        if not (os.path.exists(pwt) and os.path.exists(rep)):
            log(f"{name}: encoding {key}")
            t0 = time.perf_counter()
            with open_btf(path) as b:
                report = encode_pwt(b, pwt, target=Target("ratio", r), coder=coder,
                                    progress=False)
            report = {"bytes": report["bytes"], "rmse": report["rmse"],
                      "render": report.get("render"), "encode_s": time.perf_counter() - t0}
            with atomic_output(rep) as tmp:
                with open(tmp, "w") as f:
                    json.dump(report, f, default=str)
        with open(rep) as f:
            report = json.load(f)
        note = (report.get("render") or {}).get("rotation_note", "")
        points[key] = {"bytes": int(report["bytes"]), "rmse": float(report["rmse"]),
                       "subspace": note}
    lz = points["lzma-0.25"]
    curve = [(v["bytes"], v["rmse"]) for k, v in points.items() if k.startswith("range")]
    b = at_rmse(curve, lz["rmse"])
    rng = points.get("range-0.25")
    return {"input": name, "points": points, "range_bytes_at_lzma_rmse": b,
            "saved_at_equal_rmse": None if b is None else 1 - b / lz["bytes"],
            "rmse_change_at_equal_budget": None if rng is None else rng["rmse"] / lz["rmse"] - 1}


def real_markdown(res) -> str:
    lines = [f"Goal 1 at real size (`bench/coders.py --real`, {res['machine']}, {res['date']}): "
             "`encode_pwt`'s defaults, LZMA at 25 % of PTM-RGB's bytes and the range coder at "
             "each budget, scored by the encoder's exact RMSE over every value; range bytes at "
             "the LZMA file's RMSE by log-log interpolation between the range points.", "",
             "| input | file | bytes | RMSE | subspace in the header |", "|---|---|---|---|---|"]
    for o in res["inputs"]:
        for k, v in o["points"].items():
            lines.append(f"| {o['input']} | {k} | {v['bytes']} | {v['rmse']:.6g} | "
                         f"{v['subspace'] or '-'} |")
    lines += ["", "| input | range bytes at LZMA's RMSE | saved at equal RMSE | "
              "RMSE at equal budget |", "|---|---|---|---|"]
    for o in res["inputs"]:
        b = o["range_bytes_at_lzma_rmse"]
        lines.append(f"| {o['input']} | {'-' if b is None else round(b)} | "
                     f"**{pc(o['saved_at_equal_rmse'])}** | "
                     f"{pc(o['rmse_change_at_equal_budget'])} |")
    return "\n".join(lines) + "\n"


def run_info() -> dict:
    """The machine, date and load average a result was measured with."""
    return {"machine": f"{platform.machine()}, {os.cpu_count()} CPU cores",
            "date": time.strftime("%Y-%m-%d"), "load_avg": os.getloadavg()[0]}


def write_results(stem, res, md) -> None:
    """``stem.json`` (``res``) and ``stem.md`` (``md``), each written atomically; prints
    ``md``."""
    for ext, text in ((".json", json.dumps(res, indent=1)), (".md", md)):
        with atomic_output(stem + ext) as tmp:
            with open(tmp, "w") as f:
                f.write(text)
    print(md)


def pc(x):
    return "-" if x is None else f"{100 * x:+.1f} %"


def markdown(res) -> str:
    m = res["machine"]
    lines = [
        f"Both coders (`bench/coders.py`, {m}, {res['date']}, load average "
        f"{res['load_avg']:.1f} at the start): PWT with `encode_pwt`'s defaults (CDF 9/7, "
        "degree <= 6, `--basis auto`) at each budget with `--coder lzma` (today's default) and "
        "`--coder range`; RMSE over every value (`pwt-eval`).  *Saved at equal RMSE*: the "
        "range curve's bytes at the LZMA file's RMSE (log-log interpolation between the two "
        "range points around it), against the LZMA file's bytes.", "",
        "| input | budget | LZMA bytes, RMSE | range bytes, RMSE | range bytes at LZMA's RMSE "
        "| saved at equal RMSE | RMSE at equal budget | encode range / LZMA |",
        "|---|---|---|---|---|---|---|---|"]
    for o in res["inputs"]:
        for r in o["rows"]:
            b = r["range_bytes_at_lzma_rmse"]
            lines.append(
                f"| {o['input']} | {r['ratio']:g} | {r['lzma_bytes']}, {r['lzma_rmse']:.5g} | "
                f"{r['range_bytes']}, {r['range_rmse']:.5g} | "
                f"{'-' if b is None else round(b)} | **{pc(r['saved_at_equal_rmse'])}** | "
                f"{pc(-r['rmse_drop_at_equal_budget'])} | "
                f"{r['range_encode_s'] / r['lzma_encode_s']:.2f} |")
    lines += ["", "| input | PTM-RGB RMSE | RMSE at 5 %: LZMA / range (x PTM-RGB) | "
              "DFMF RMSE at the 25 % file's bytes / PWT's: LZMA, range | "
              "load range / LZMA (25 %) |", "|---|---|---|---|---|"]
    for o in res["inputs"]:
        f5 = " / ".join(f"{o[k]:.3f}" if k in o else "-"
                        for k in ("lzma_5pc_rmse_over_ptm", "range_5pc_rmse_over_ptm"))
        f25 = ", ".join(f"{o[k]:.2f} x" if o.get(k) else "-"
                        for k in ("lzma_25pc_dfmf_over_pwt", "range_25pc_dfmf_over_pwt"))
        ld = f"{o['load_range_over_lzma']:.2f}" if "load_range_over_lzma" in o else "-"
        lines.append(f"| {o['input']} | {o['ptm_rgb_rmse']:.5g} | {f5} | {f25} | {ld} |")
    return "\n".join(lines) + "\n"


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("inputs", nargs="*")
    p.add_argument("--ratios", type=float, nargs="+", default=list(RATIOS))
    p.add_argument("--no-dfmf", action="store_true", help="no DFMF curve (goal 3)")
    p.add_argument("--keep", help="keep the encoded files in this folder")
    p.add_argument("--out", default=os.path.join(HERE, "results", "coders"),
                   help="write OUT.json and OUT.md (default: bench/results/coders)")
    p.add_argument("--load", nargs="+", metavar="PWT",
                   help="only time the loads of pairs LZMA.pwt RANGE.pwt")
    p.add_argument("--rounds", type=int, default=3, help="--load: alternated rounds (3)")
    p.add_argument("--encode", nargs="+", metavar="BTF",
                   help="only time both coders' default encodes of these inputs")
    p.add_argument("--real", nargs="+", metavar="BTF",
                   help="only goal 1 at real size: LZMA at 0.25 and range at --ratios "
                        "(default 0.2 0.25), the encoders' exact RMSE; encodes kept in --keep")
    a = p.parse_args(argv)
    if a.real:
        ratios = a.ratios if a.ratios != list(RATIOS) else [0.2, 0.25]
        rows = []
        for path in a.real:
            keep = os.path.join(a.keep or os.path.join(HERE, "results", "real"),
                                os.path.basename(path).split(".")[0])
            rows.append(real_size(path, ratios, keep))
        write_results(a.out + "-real", dict(run_info(), inputs=rows), real_markdown(dict(
            run_info(), inputs=rows)))
        return
    if a.encode:
        rows = encode_times(a.encode, max(a.rounds - 1, 1))
        write_results(a.out + "-encode", dict(run_info(), inputs=rows), (
            "| input | encode LZMA | encode range | range / LZMA |\n|---|---|---|---|\n"
            + "".join(f"| {r['input']} | {r['lzma_s']:.1f} s | {r['range_s']:.1f} s | "
                      f"**{r['ratio']:.2f}** |\n" for r in rows)))
        return
    if a.load:
        if len(a.load) % 2:
            p.error("--load takes pairs of files: LZMA.pwt RANGE.pwt ...")
        rows = load_pairs(a.load, a.rounds)
        write_results(a.out + "-load", dict(run_info(), pairs=rows), (
            "| range file | bytes LZMA / range | load LZMA | load range | range / LZMA |\n"
            "|---|---|---|---|---|\n" + "".join(
                f"| {os.path.basename(os.path.dirname(r['range']))}/"
                f"{os.path.basename(r['range'])} | {r['lzma_bytes']} / {r['range_bytes']} | "
                f"{r['lzma_s']:.2f} s | {r['range_s']:.2f} s | **{r['ratio']:.2f}** |\n"
                for r in rows)))
        return
    ratios = sorted(set(a.ratios) | {0.05, 0.25})
    res = dict(run_info(), ratios=ratios, inputs=[])
    for path in a.inputs:                  # the results so far after each input
        res["inputs"].append(measure(path, ratios, not a.no_dfmf, a.keep))
        write_results(a.out, res, markdown(res))


if __name__ == "__main__":
    main()
