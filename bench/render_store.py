"""Render store benchmark (issue 27): today's coefficient store against the principal planes.

    python bench/render_store.py INPUT... [--data bench-data/render_store] [--ratio 0.25]
                                 [--lookups 1048576] [--width 256] [--height 256] [--spp 16]
                                 [--rounds 5] [--no-render] [--no-load] [--read]
                                 [--variant llvm_ad_rgb] [--out bench/results/render_store.json]

Per INPUT (any BTF ``open_btf`` reads: the built-in materials as ``.rbtf``, tiled or
non-periodic DFMF captures) the ground truth is INPUT and the compressed material its
default encode (``pwt-encode INPUT`` at ``--ratio``, every other option at its default,
cached in ``--data``).  In one run, for the ``pwt`` BSDF with ``store`` ``coefficients``
(today's representation) and ``principal`` (the default, at the file's rank):

* **bytes**: the file's, the store's (``texture_bytes()``, every mip level), bytes per
  texel and view, and the store over the file;
* **fidelity**: RMSE and PSNR (peak = the ground truth's largest value among the
  lookups) of ``eval`` against the ``btf`` BSDF's at ``--lookups`` (view, light, texel)
  triples drawn uniformly (a fixed seed; every triple when there are fewer) at measured
  directions and texel centres, ``filter_type`` ``bilinear`` -- so each lookup is one
  stored value of either BSDF -- and the principal store's RMSE over the coefficient
  store's, and its PSNR change;
* **load** (unless ``--no-load``): each BSDF (``pwt`` with either store, ``btf`` at
  its defaults) loaded in a fresh process: seconds and peak resident set size
  (``VmHWM``); ``--read`` adds reading INPUT (every view decoded), the baseline a
  load is compared to;
* **render** (unless ``--no-render``): the all-BTF scene (``scenes/all_btf.xml``'s
  setting: sphere and floor both carry the material, constant sky and a sun;
  ``--width`` x ``--height``, ``--spp``, path depth 3) with ``diffuse`` + ``bitmap``
  (the BTF's top view at normal light), ``btf`` and ``pwt`` with either store, **at
  the BSDFs' default parameters** (``filter_type``, ``sampling``), plus the principal
  store with ``sampling`` ``cosine`` (what ``sampling`` ``btf`` costs); one compile
  render each, then the minimum of ``--rounds`` interleaved rounds, reported as ratios
  to ``diffuse`` + ``bitmap`` measured in the same process (never absolute times).

Writes ``--out`` (JSON, every number) and the Markdown table beside it.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import random
import subprocess
import sys
import time

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(HERE)
for p in (ROOT, HERE):
    if p not in sys.path:
        sys.path.insert(0, p)

_LOAD = r'''
import json, sys, time


def hwm():
    """Peak resident set size of this process image (VmHWM; ru_maxrss would carry the
    parent's peak across fork and exec)."""
    with open("/proc/self/status") as f:
        for line in f:
            if line.startswith("VmHWM:"):
                return int(line.split()[1]) * 1024
    return 0


spec = json.loads(sys.argv[1])
import mitsuba as mi
mi.set_variant(spec.pop("_variant"))
import pwt_mitsuba
pwt_mitsuba.register()
t0 = time.perf_counter()
if spec.get("type") == "_read":
    import drjit as dr
    from pwt_mitsuba.formats import open_btf
    with open_btf(spec["filename"]) as b:
        for i in range(b.n_views):
            dr.eval(b.view(i, check_finite=False))
    nbytes = 0
else:
    b = mi.load_dict(spec)
    nbytes = int(b.texture_bytes())
secs = time.perf_counter() - t0
print(json.dumps({"seconds": secs, "peak_rss": hwm(),
                  "texture_bytes": nbytes}))
'''


def log(s):
    print(s, file=sys.stderr, flush=True)


def encoded(path, data, ratio):
    """The default encode of ``path`` (cached in ``data``); returns (pwt path, report)."""
    from encoder.pwt import Target, encode_pwt
    from pwt_mitsuba.formats import open_btf
    stem = os.path.splitext(os.path.basename(path))[0]
    out = os.path.join(data, f"{stem}-r{ratio:g}.pwt")
    rep_path = out + ".json"
    if os.path.exists(out) and os.path.exists(rep_path) and \
            os.path.getmtime(out) >= os.path.getmtime(path):
        with open(rep_path) as f:
            return out, json.load(f)
    log(f"{stem}: encoding (pwt-encode defaults, ratio {ratio:g}) ...")
    t0 = time.perf_counter()
    with open_btf(path) as b:
        rep = encode_pwt(b, out, target=Target("ratio", ratio), progress=sys.stderr.isatty())
    rep["encode_seconds"] = time.perf_counter() - t0
    rep.pop("importance", None)
    with open(rep_path, "w") as f:
        json.dump(rep, f, default=str)
    return out, rep


def lookups(f, n, seed=7):
    """``n`` (view, light, x, y) at measured directions and texel centres (all of them
    when there are fewer)."""
    V, L, W, H = f.n_views, f.n_lights, f.width, f.height
    total = V * L * W * H
    rng = random.Random(seed)
    if total <= n:
        return [(v, l, x, y) for v in range(V) for l in range(L) for y in range(H)
                for x in range(W)]
    return [(rng.randrange(V), rng.randrange(L), rng.randrange(W), rng.randrange(H))
            for _ in range(n)]


def _vec(d, i):
    th, ph = math.radians(d.theta[i]), math.radians(d.phi[i])
    return (math.sin(th) * math.cos(ph), math.sin(th) * math.sin(ph), math.cos(th))


def evaluate(mi, bsdf, f, pts, chunk=1 << 20):
    """``bsdf.eval`` at the lookups: a flat host list ``[r, g, b, r, g, b, ...]``."""
    import drjit as dr
    vd = [_vec(f.view_dirs, i) for i in range(f.n_views)]
    ld = [_vec(f.light_dirs, i) for i in range(f.n_lights)]
    out = []
    ctx = mi.BSDFContext()
    for s in range(0, len(pts), chunk):
        part = pts[s:s + chunk]
        n = len(part)
        si = dr.zeros(mi.SurfaceInteraction3f, n)
        si.wi = mi.Vector3f(*[[vd[p[0]][c] for p in part] for c in range(3)])
        si.uv = mi.Point2f([(p[2] + 0.5) / f.width for p in part],
                           [(p[3] + 0.5) / f.height for p in part])
        si.sh_frame = mi.Frame3f(mi.Vector3f(0, 0, 1))
        si.n = mi.Normal3f(0, 0, 1)
        si.p = mi.Point3f(dr.arange(mi.Float, n), 0.0, 0.0)
        wo = mi.Vector3f(*[[ld[p[1]][c] for p in part] for c in range(3)])
        v = bsdf.eval(ctx, si, wo)
        dr.eval(v)
        import numpy as np                        # host transfer (I/O boundary)
        a = np.stack([np.asarray(v[c]) for c in range(3)], axis=1).reshape(-1)
        out.extend(a.tolist())
    return out


def rmse_psnr(a, ref, peak):
    se = math.fsum((x - y) ** 2 for x, y in zip(a, ref))
    rmse = math.sqrt(se / max(1, len(ref)))
    return rmse, (20 * math.log10(peak / rmse) if rmse > 0 else float("inf"))


def load_in_process(spec, variant):
    """Load ``spec`` in a fresh Python: seconds, peak RSS, texture bytes."""
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([ROOT, os.environ.get("PYTHONPATH", "")]),
               PWT_QUIET="1")
    r = subprocess.run([sys.executable, "-c", _LOAD, json.dumps(dict(spec, _variant=variant))],
                       capture_output=True, text=True, env=env)
    if r.returncode != 0:
        return {"error": (r.stderr.strip().splitlines() or ["failed"])[-1]}
    lines = [x[x.index("{"):] for x in r.stdout.splitlines() if '{"seconds"' in x]
    return json.loads(lines[-1]) if lines else {"error": "no result"}     # Mitsuba logs too


def render_times(mi, specs, tex_path, uv, a):
    """Minimum over interleaved rounds of the all-BTF scene per material spec."""
    from render_bench import interleaved_rounds, scene_all_dict
    scenes = {}
    for k, spec in specs.items():
        d = scene_all_dict(mi, spec, a.width, a.height, a.spp)
        d["integrator"]["max_depth"] = 3
        scenes[k] = mi.load_dict(d)
    times, _ = interleaved_rounds(scenes, a.spp, a.rounds, label="  render ")
    best = {k: min(v) for k, v in times.items()}
    return {k: best[k] / best["diffuse+bitmap"] for k in specs}, \
        {k: sorted(v) for k, v in times.items()}


def median_ratios(times) -> dict:
    """Per key the median of its rounds over the median of ``diffuse+bitmap``'s."""
    import statistics
    d = statistics.median(times["diffuse+bitmap"])
    return {k: statistics.median(v) / d for k, v in times.items()}


def one(path, a):
    import mitsuba as mi
    import pwt_mitsuba
    from pwt_mitsuba.formats import open_btf
    from pwt_mitsuba.variants import ensure_variant
    from render_bench import write_albedo
    variant = ensure_variant(a.variant)
    pwt_mitsuba.register()
    pwt, rep = encoded(path, a.data, a.ratio)
    f = open_btf(path)
    name = os.path.splitext(os.path.basename(path))[0]
    texels = f.width * f.height * f.n_views
    out = {"input": path, "name": name, "width": f.width, "height": f.height,
           "n_views": f.n_views, "n_lights": f.n_lights, "format": f.format,
           "input_bytes": os.path.getsize(path), "file_bytes": os.path.getsize(pwt),
           "file_rmse": rep.get("rmse"), "file_psnr": rep.get("psnr"),
           "ratio_vs_ptm_rgb": rep.get("ratio_vs_ptm_rgb"),
           "encode_seconds": rep.get("encode_seconds"), "render_plan": {
               k: v for k, v in (rep.get("render") or {}).items() if k != "ranks"},
           "load_average_1min": os.getloadavg()[0]}
    stores = {"coefficients": {"store": "coefficients"}, "principal": {}}
    if a.quick or a.no_coefficients:
        stores = {"principal": {}}
    # fidelity: bilinear lookups at measured directions and texel centres
    pts = lookups(f, a.lookups)
    log(f"{name}: {len(pts)} lookups, ground truth ...")
    gt_bsdf = mi.load_dict({"type": "btf", "filename": path, "filter_type": "bilinear"})
    gt = evaluate(mi, gt_bsdf, f, pts)
    del gt_bsdf
    peak = max(gt)
    out["lookups"] = len(pts)
    out["stores"] = {}
    for k, extra in stores.items():
        log(f"{name}: {k} store ...")
        b = mi.load_dict({"type": "pwt", "filename": pwt, "filter_type": "bilinear", **extra})
        vals = evaluate(mi, b, f, pts)
        rmse, psnr = rmse_psnr(vals, gt, peak)
        tb = int(b.texture_bytes())
        out["stores"][k] = {"texture_bytes": tb, "bytes_per_texel_view": tb / texels,
                            "over_file": tb / out["file_bytes"], "rmse": rmse, "psnr": psnr,
                            "rank": getattr(b, "rank", None) if k == "principal" else None,
                            "planes": len(b.plane_ids), "mip_levels": b.levels}
        del b
    p = out["stores"]["principal"]
    c = out["stores"].get("coefficients")
    if c is not None:
        out["rmse_ratio"] = p["rmse"] / c["rmse"]
        out["psnr_change_db"] = p["psnr"] - c["psnr"]
        log(f"{name}: principal {p['bytes_per_texel_view']:.2f} B/tv (coefficients "
            f"{c['bytes_per_texel_view']:.2f}), RMSE x {out['rmse_ratio']:.4f}")
    if not a.no_load:
        out["load"] = {}
        specs = {"pwt principal": {"type": "pwt", "filename": pwt},
                 "pwt coefficients": {"type": "pwt", "filename": pwt, "store": "coefficients"},
                 "btf": {"type": "btf", "filename": path}}
        if a.quick or a.no_coefficients:
            specs.pop("pwt coefficients")
        if a.read:
            specs["read input"] = {"type": "_read", "filename": path}
        for k, spec in specs.items():
            log(f"{name}: load {k} (fresh process) ...")
            out["load"][k] = load_in_process(spec, variant)
    if not a.no_render:
        tex_path = os.path.join(a.data, f"{name}-albedo.exr")
        write_albedo(f, tex_path)
        specs = {
            "diffuse+bitmap": {"type": "diffuse", "reflectance": {"type": "bitmap",
                                                                  "filename": tex_path}},
            "btf": {"type": "btf", "filename": path},
            "pwt coefficients": {"type": "pwt", "filename": pwt, "store": "coefficients"},
            "pwt principal": {"type": "pwt", "filename": pwt},
            "pwt principal, sampling cosine": {"type": "pwt", "filename": pwt,
                                               "sampling": "cosine"},
        }
        if a.quick or a.no_coefficients:
            specs.pop("pwt coefficients")
        if a.quick:
            specs.pop("pwt principal, sampling cosine")
        if a.filter_type:
            for v in specs.values():
                if v["type"] != "diffuse":
                    v["filter_type"] = a.filter_type
        specs = {k: (mi.load_dict(v) if v["type"] != "diffuse" else v) for k, v in specs.items()}
        log(f"{name}: all-BTF scene, {a.width} x {a.height}, {a.spp} spp, {a.rounds} rounds")
        ratios, times = render_times(mi, specs, tex_path, None, a)
        out["render"] = {"vs_diffuse_bitmap": ratios,
                         "median_vs_diffuse_bitmap": median_ratios(times),
                         "sampling_btf_over_cosine": ratios["pwt principal"]
                         / ratios["pwt principal, sampling cosine"]
                         if "pwt principal, sampling cosine" in ratios else None,
                         "seconds_do_not_quote": times,
                         "defaults": {"filter_type": specs["pwt principal"].filter_type,
                                      "sampling": specs["pwt principal"].sampling}}
    return out


def sweep(path, a) -> list:
    """``--sweep``: the default encode of ``path`` at each ratio: file bytes and RMSE, and
    the render store the encoder chose (rank, bytes per texel and view, estimated RMSE
    ratio) -- how the store follows the budget."""
    out = []
    for r in a.sweep:
        pwt, rep = encoded(path, a.data, r)
        rp = rep.get("render") or {}
        out.append({"input": path, "ratio": r, "file_bytes": rep["bytes"], "rmse": rep["rmse"],
                    "rank": rp.get("rank"), "render_bytes_per_texel_view":
                        rp.get("bytes_per_texel_view"),
                    "estimated_rmse_ratio": rp.get("estimated_rmse_ratio"),
                    "file_bytes_per_texel_view": rep["bytes"] / (rep["ptm_rgb_bytes"] / 18.0)})
        log(f"{os.path.basename(path)} ratio {r:g}: rank {out[-1]['rank']}, "
            f"{out[-1]['render_bytes_per_texel_view']:.2f} B/tv")
    return out


def _sweep_table(rows) -> str:
    lines = ["| input | --ratio | file B/tv | file RMSE | rank | render B/tv | render / file | "
             "estimated RMSE ratio |", "|---|---|---|---|---|---|---|---|"]
    for r in rows:
        lines.append(f"| {os.path.splitext(os.path.basename(r['input']))[0]} | {r['ratio']:g} | "
                     f"{r['file_bytes_per_texel_view']:.2f} | {r['rmse']:.5f} | {r['rank']} | "
                     f"{r['render_bytes_per_texel_view']:.2f} | "
                     f"{r['render_bytes_per_texel_view'] / r['file_bytes_per_texel_view']:.2f} | "
                     f"{r['estimated_rmse_ratio']:.3f} |")
    return "\n".join(lines) + "\n"


def _table(res) -> str:
    rows = res["rows"]
    lines = [f"Render store benchmark (`bench/render_store.py`, {res['machine']}, "
             f"{res['variant']}, {res['date']}): default encode (ratio {res['ratio']:g}) of each "
             f"input; fidelity from `eval` at {rows[0]['lookups'] if rows else 0} lookups per "
             f"input at measured directions and texel centres (bilinear) against the `btf` "
             f"BSDF; render times the minimum of {res['rounds']} interleaved rounds of the "
             f"all-BTF scene ({res['film'][0]} x {res['film'][1]}, {res['spp']} spp, depth 3) "
             f"at the BSDFs' default parameters, as ratios to `diffuse`+`bitmap` in the same "
             f"process.", "",
             "| input | texels x views x lights | file B/tv | store | render B/tv | x file | "
             "RMSE | PSNR dB | RMSE vs coefficients | PSNR change dB |",
             "|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        tv = r["width"] * r["height"] * r["n_views"]
        for k in ("coefficients", "principal"):
            if k not in r["stores"]:
                continue
            s = r["stores"][k]
            rank = f" (rank {s['rank']})" if s.get("rank") else f" ({s['planes']} planes)"
            lines.append(f"| {r['name']} | {r['width']}^2 x {r['n_views']} x {r['n_lights']} | "
                         f"{r['file_bytes'] / tv:.2f} | {k}{rank} | "
                         f"{s['bytes_per_texel_view']:.2f} | {s['over_file']:.1f} | "
                         f"{s['rmse']:.5f} | {s['psnr']:.2f} | "
                         + ((f"{r['rmse_ratio']:.3f} | {r['psnr_change_db']:+.2f} |"
                             if "rmse_ratio" in r else "- | - |")
                            if k == "principal" else "1 | 0 |"))
    if any("load" in r for r in rows):
        lines += ["", "Load, each in a fresh process (seconds, peak RSS):", "",
                  "| input | pwt principal | pwt coefficients | btf (default store) | "
                  "read input |", "|---|---|---|---|---|"]
        for r in rows:
            if "load" not in r:
                continue
            cells = []
            for k in ("pwt principal", "pwt coefficients", "btf", "read input"):
                x = r["load"].get(k)
                cells.append("-" if x is None else (x["error"] if "error" in x else
                             f"{x['seconds']:.1f} s, {x['peak_rss'] / 2**20:.0f} MiB"))
            lines.append(f"| {r['name']} | " + " | ".join(cells) + " |")
    if any("render" in r for r in rows):
        keys = ["btf", "pwt coefficients", "pwt principal", "pwt principal, sampling cosine"]
        lines += ["", "All-BTF scene render time / diffuse+bitmap, minimum over the rounds "
                  "(in brackets: median over median; defaults: filter_type "
                  f"{rows[0]['render']['defaults']['filter_type']}, sampling "
                  f"{rows[0]['render']['defaults']['sampling']}):", "",
                  "| input | " + " | ".join(keys) + " | sampling btf / cosine |",
                  "|---|" + "---|" * (len(keys) + 1)]
        for r in rows:
            if "render" not in r:
                continue
            v = r["render"]["vs_diffuse_bitmap"]
            m = r["render"].get("median_vs_diffuse_bitmap", {})
            sb = r["render"]["sampling_btf_over_cosine"]
            lines.append(f"| {r['name']} | " + " | ".join(
                (f"{v[k]:.2f}" + (f" ({m[k]:.2f})" if k in m else "")) if k in v else "-"
                for k in keys)
                         + (f" | {sb:.3f} |" if sb is not None else " | - |"))
    return "\n".join(lines) + "\n"


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("inputs", nargs="+")
    p.add_argument("--data", default=os.path.join(ROOT, "bench-data", "render_store"))
    p.add_argument("--ratio", type=float, default=0.25)
    p.add_argument("--lookups", type=int, default=1 << 20)
    p.add_argument("--width", type=int, default=256)
    p.add_argument("--height", type=int, default=256)
    p.add_argument("--spp", type=int, default=16)
    p.add_argument("--rounds", type=int, default=5)
    p.add_argument("--no-render", action="store_true")
    p.add_argument("--no-load", action="store_true")
    p.add_argument("--read", action="store_true")
    p.add_argument("--quick", action="store_true",
                   help="the principal store only (no coefficient store, no cosine-sampling "
                        "render): real-size inputs whose coefficient store takes GBs")
    p.add_argument("--no-coefficients", action="store_true",
                   help="leave out the coefficient store (fidelity, load and render) but keep "
                        "the cosine-sampling render: real-size render timings")
    p.add_argument("--filter-type", default=None,
                   help="the render's filter_type (default: the BSDFs' default)")
    p.add_argument("--variant", default="llvm_ad_rgb")
    p.add_argument("--append", action="store_true", help="add to the rows already in --out")
    p.add_argument("--sweep", type=lambda x: [float(v) for v in x.split(",")], default=None,
                   metavar="R1,R2,...", help="only encode each input at these ratios and "
                                             "report the render store the encoder chose")
    p.add_argument("--out", default=os.path.join(HERE, "results", "render_store.json"))
    a = p.parse_args(argv)
    os.makedirs(a.data, exist_ok=True)
    import platform
    res = {"machine": f"{platform.machine()}, {os.cpu_count()} CPU cores", "variant": a.variant,
           "date": time.strftime("%Y-%m-%d"), "ratio": a.ratio, "rounds": a.rounds,
           "film": [a.width, a.height], "spp": a.spp, "rows": []}
    if a.append and os.path.exists(a.out):
        with open(a.out) as fh:
            res["rows"] = json.load(fh)["rows"]
    if a.sweep:
        rows = [x for path in a.inputs for x in sweep(path, a)]
        os.makedirs(os.path.dirname(a.out), exist_ok=True)
        with open(a.out, "w") as fh:
            json.dump(dict(res, sweep=rows), fh, indent=1)
        with open(os.path.splitext(a.out)[0] + ".md", "w") as fh:
            fh.write(_sweep_table(rows))
        print(_sweep_table(rows))
        return
    for path in a.inputs:
        row = one(path, a)
        res["rows"] = [r for r in res["rows"] if r["input"] != path] + [row]
        os.makedirs(os.path.dirname(a.out), exist_ok=True)
        with open(a.out, "w") as fh:
            json.dump(res, fh, indent=1)
        with open(os.path.splitext(a.out)[0] + ".md", "w") as fh:
            fh.write(_table(res))
    print(_table(res))


if __name__ == "__main__":
    main()
