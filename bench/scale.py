"""How every capability scales to the captures users hold (issue 20): 64^2 .. 400^2 texels x 151 x 151.

    python bench/scale.py [--sizes 64 128 256 400] [--tile FILE.btf] [--data bench-data]
                          [--layout tiled|warped] [--seed 0]
                          [--spp 8] [--width 160] [--height 120] [--rounds 3]
                          [--out bench/results/scale.json]

Test data: a synthetic 151 x 151 tile (``pwt-synth leather --size 32 --directions
ubo151 --spp 4``, written as a DFMF with 48 components per channel; made once in
``--data`` unless ``--tile`` names a DFMF), brought to each size as a DFMF with the
tile's own factors, laid out by ``--layout``:

* ``tiled`` (default): the tile repeated (:func:`encoder.synth.tiled.tile_dfmf`: exact
  and fast; a 400 x 400 file is 53 MB, 44 GB decompressed), ``scale<N>-ubo151.btf``.
  Its SxV rows repeat, which LZMA finds: it flatters every size figure.
* ``warped``: the tile's rows resampled along a smooth non-periodic warp drawn from
  ``--seed`` (:func:`encoder.synth.warped.warp_dfmf`: no two texels alike, like a real
  capture; same size), ``np<N>-s<SEED>.btf`` (the encodes and albedos of the run are
  ``scale-np<N>-s<SEED>.*``); results go to ``bench/results/scale-warped.json`` by default.

Per size, each stage runs in its own process, whose peak resident set size
(``ru_maxrss``) is reported:

* **read**: decode every view (``BTF.view``), the baseline the encoder is timed against;
* **encode**: ``pwt-encode`` at the default budget (``--ratio 0.25``, ``--basis auto``,
  degree by held-out lights): seconds, values per second, file bytes, BTF RMSE over the
  measured lights (exact);
* **load**: the ``btf`` BSDF (the ground truth; from the factors) and the ``pwt`` BSDF
  (the encoded file): seconds, peak RSS, render-time bytes;
* **render**: ``scenes/all_btf.xml``'s setting (sphere and floor both carry the material,
  constant sky plus sun) with ``diffuse`` + ``bitmap`` (the BTF's top view at normal light),
  ``btf`` and ``pwt``; median of ``--rounds`` interleaved renders after a compile render,
  as ratios to ``diffuse`` + ``bitmap`` measured in the same process.

Times on the shared 2-core machine are noisy: the table reports each stage's seconds
next to the read of the same size (measured in the same run), and render times only as
ratios.  Writes ``--out`` (JSON) and the Markdown table beside it.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(HERE)
sys.path.insert(0, ROOT)
sys.path.insert(0, HERE)                  # bench/tables.py

_STAGE = r'''
import json, os, resource, statistics, sys, time
stage, args = sys.argv[1], json.loads(sys.argv[2])
out = {}
t0 = time.perf_counter()
if stage == "read":
    import drjit as dr
    from pwt_mitsuba.formats import open_btf
    with open_btf(args["btf"]) as b:
        for i in range(b.n_views):
            dr.eval(b.view(i, check_finite=False))
        out["values"] = b.n_views * b.n_lights * b.width * b.height * 3
elif stage == "encode":
    from pwt_mitsuba.formats import open_btf
    from encoder.pwt import Target, encode_pwt
    with open_btf(args["btf"]) as b:
        rep = encode_pwt(b, args["pwt"], target=Target("ratio", 0.25), max_degree="auto",
                         progress=False)
    out.update(bytes=rep["bytes"], budget=rep["budget_bytes"], rmse=rep["rmse"],
               psnr=rep["psnr"], planes=rep["planes"], rounds=len(rep.get("rate_rounds", [])),
               stat_passes=rep["stat_passes"], timings=rep["timings"])
elif stage in ("btf", "pwt"):
    import mitsuba as mi
    from pwt_mitsuba.variants import ensure_variant
    ensure_variant(args["variant"])
    import pwt_mitsuba
    pwt_mitsuba.register()
    spec = {"type": stage, "filename": args[stage]}
    if stage == "btf":      # the factor store, as measured (auto takes raw below 2 GiB)
        spec["store"] = "factors"
    bsdf = mi.load_dict(spec)
    out["texture_bytes"] = bsdf.texture_bytes()
elif stage == "render":
    import mitsuba as mi
    from pwt_mitsuba.variants import ensure_variant
    variant = ensure_variant(args["variant"])
    import pwt_mitsuba
    pwt_mitsuba.register()
    from pwt_mitsuba import compute as C
    from pwt_mitsuba.formats import open_btf
    from encoder.render import render
    sys.path.insert(0, args["bench"])
    from render_bench import scene_all_dict, write_albedo
    ensure_variant(variant)
    with open_btf(args["btf"]) as b:
        write_albedo(b, args["albedo"])
    su, sv = args["uv_scale"]
    specs = {"diffuse+bitmap": {"type": "diffuse", "reflectance": {
                 "type": "bitmap", "filename": args["albedo"],
                 "to_uv": mi.ScalarTransform4f().scale([su, sv, 1])}},
             # sampling, filter_type and the factor store pinned, as the README's rows
             # were measured (the plugins' defaults: btf, stochastic, auto)
             "btf": {"type": "btf", "filename": args["btf"], "uv_scale": f"{su}, {sv}",
                     "sampling": "cosine", "filter_type": "bilinear", "store": "factors"},
             "pwt": {"type": "pwt", "filename": args["pwt"], "uv_scale": f"{su}, {sv}",
                     "sampling": "cosine", "filter_type": "bilinear"}}
    # one BSDF object per material, shared by the sphere and the floor (as the XML's <ref>)
    scenes = {k: mi.load_dict(scene_all_dict(mi, mi.load_dict(spec), args["width"],
                                             args["height"], args["spp"]))
              for k, spec in specs.items()}
    for sc in scenes.values():
        render(sc, args["spp"], 0)                       # compile
    times = {k: [] for k in scenes}
    for _ in range(args["rounds"]):
        for k, sc in scenes.items():
            times[k].append(render(sc, args["spp"], 0)[1])
    med = {k: statistics.median(v) for k, v in times.items()}
    out["time_vs_diffuse_bitmap"] = {k: med[k] / med["diffuse+bitmap"] for k in med}
out["seconds"] = time.perf_counter() - t0
out["maxrss"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024
print("scale-result " + json.dumps(out), flush=True)
'''


def _stage(name, **args):
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([ROOT, os.environ.get("PYTHONPATH", "")]))
    r = subprocess.run([sys.executable, "-c", _STAGE, name, json.dumps(args)],
                       capture_output=True, text=True, env=env)
    if r.returncode != 0:
        raise SystemExit(f"scale: stage {name} failed:\n{r.stderr[-3000:]}")
    # the result line (plugins may log to stdout before and after it, without newlines)
    tail = r.stdout.rsplit("scale-result ", 1)
    if len(tail) != 2:
        raise SystemExit(f"scale: stage {name} printed no result:\n{r.stdout[-2000:]}")
    return json.loads(tail[1].splitlines()[0])


def _tile_source(data, quiet=False):
    """The 32 x 32 x 151 x 151 synthetic leather tile as a K = 48 DFMF (made once)."""
    dfmf = os.path.join(data, "leather32-ubo151.btf")
    if os.path.exists(dfmf):
        return dfmf
    from encoder.synth import generate
    from pwt_mitsuba.formats import write_btf
    os.makedirs(data, exist_ok=True)
    btf = generate("leather", size=32, directions="ubo151", spp=4, progress=not quiet)
    write_btf(btf, dfmf, components=48, progress=False if quiet else None)
    return dfmf


def _capture_paths(a, n):
    """The size-``n`` capture of this layout and the stem of the run's own outputs."""
    if a.layout == "tiled":
        stem = os.path.join(a.data, f"scale{n}-ubo151")
        return stem + ".btf", stem
    return (os.path.join(a.data, f"np{n}-s{a.seed}.btf"),
            os.path.join(a.data, f"scale-np{n}-s{a.seed}"))


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--sizes", type=int, nargs="+", default=[64, 128, 256, 400])
    p.add_argument("--tile", help="a DFMF tile (default: the synthetic leather, made once)")
    p.add_argument("--data", default=os.path.join(ROOT, "bench-data"))
    p.add_argument("--layout", choices=("tiled", "warped"), default="tiled",
                   help="the tile repeated (default) or resampled along a non-periodic warp")
    p.add_argument("--seed", type=int, default=0, help="--layout warped: the warp's seed")
    p.add_argument("--spp", type=int, default=8)
    p.add_argument("--width", type=int, default=160)
    p.add_argument("--height", type=int, default=120)
    p.add_argument("--rounds", type=int, default=3)
    p.add_argument("--variant", default="llvm_ad_rgb")
    p.add_argument("--out", help="result JSON (default: bench/results/scale.json, "
                                 "--layout warped: scale-warped.json)")
    a = p.parse_args(argv)
    if a.out is None:
        a.out = os.path.join(HERE, "results", "scale.json" if a.layout == "tiled"
                             else "scale-warped.json")
    from encoder.synth.tiled import tile_dfmf
    from encoder.synth.warped import warp_dfmf
    # rows of earlier runs (other sizes) are kept: a size rerun replaces its own row
    rows = []
    if os.path.exists(a.out):
        with open(a.out) as f:
            old = json.load(f)
        if old.get("layout", "tiled") != a.layout or old.get("seed", a.seed) != a.seed:
            raise SystemExit(f"scale: {a.out} holds --layout {old.get('layout', 'tiled')} rows "
                             f"(seed {old.get('seed', '-')}); name another --out")
        rows = [r for r in old.get("rows", []) if r["size"] not in a.sizes]
    tile = a.tile or _tile_source(a.data)
    for n in a.sizes:
        btf, stem = _capture_paths(a, n)
        pwt = stem + ".pwt"
        if not os.path.exists(btf):
            if a.layout == "tiled":
                tile_dfmf(tile, btf, n, n)
            else:
                warp_dfmf(tile, btf, n, n, seed=a.seed)
        print(f"scale: {n} x {n}", file=sys.stderr, flush=True)
        row = {"size": n, "file_bytes": os.path.getsize(btf)}
        row["read"] = _stage("read", btf=btf)
        print(f"  read {row['read']['seconds']:.1f} s", file=sys.stderr, flush=True)
        row["encode"] = _stage("encode", btf=btf, pwt=pwt)
        print(f"  encode {row['encode']['seconds']:.1f} s", file=sys.stderr, flush=True)
        for k in ("btf", "pwt"):
            row[k] = _stage(k, btf=btf, pwt=pwt, variant=a.variant)
        row["render"] = _stage("render", btf=btf, pwt=pwt, variant=a.variant, bench=HERE,
                               albedo=stem + "-albedo.exr", uv_scale=[6, 3], spp=a.spp,
                               width=a.width, height=a.height, rounds=a.rounds)
        row["load_average_1min"] = os.getloadavg()[0]
        rows = sorted([r for r in rows if r["size"] != n] + [row], key=lambda r: r["size"])
        _write(a, rows)


def _gib(b):
    return f"{b / 2 ** 30:.2f}"


def _write(a, rows):
    from tables import write_table
    res = {"spp": a.spp, "film": [a.width, a.height], "rounds": a.rounds,
           "variant": a.variant, "layout": a.layout, "rows": rows}
    if a.layout == "warped":
        res["seed"] = a.seed
    how = ("repeated to each size as a DFMF" if a.layout == "tiled" else
           f"resampled to each size along a smooth non-periodic warp (seed {a.seed}, "
           f"`encoder.synth.warped.warp_dfmf`) as a DFMF")
    title = (f"Scale benchmark (`bench/scale.py --layout {a.layout}`): the synthetic leather "
             f"tile (32 x 32, 151 x 151 UBO2014 directions, DFMF K = 48) {how}; each stage in "
             f"its own process (peak RSS = its `ru_maxrss`); render: `scenes/all_btf.xml`'s "
             f"setting (sphere and floor both carry the material), {a.width} x {a.height}, "
             f"{a.spp} spp, median of {a.rounds} interleaved renders, as a ratio to "
             f"`diffuse`+`bitmap` in the same process, {a.variant}; load = the 1-minute load "
             f"average when the row ended (2 cores: above 2 the stages shared the CPUs with "
             f"other work).")
    columns = ["texels", "DFMF bytes", "read s", "encode s (x read)", "encode M values/s",
               "encode peak GiB", ".pwt bytes", "BTF RMSE", "`btf` load s / peak GiB",
               "`pwt` load s / peak GiB", "render bytes `btf` / `pwt`",
               "render time vs diffuse+bitmap `btf` / `pwt`", "load"]
    table = []
    for r in rows:
        e, rd = r["encode"], r["read"]
        t = r["render"]["time_vs_diffuse_bitmap"]
        table.append([
            f"{r['size']}^2", r["file_bytes"], f"{rd['seconds']:.1f}",
            f"{e['seconds']:.0f} ({e['seconds'] / rd['seconds']:.1f} x)",
            f"{rd['values'] / e['seconds'] / 1e6:.1f}", _gib(e["maxrss"]), e["bytes"],
            f"{e['rmse']:.5f}", f"{r['btf']['seconds']:.1f} / {_gib(r['btf']['maxrss'])}",
            f"{r['pwt']['seconds']:.1f} / {_gib(r['pwt']['maxrss'])}",
            f"{r['btf']['texture_bytes']} / {r['pwt']['texture_bytes']}",
            f"{t['btf']:.2f} / {t['pwt']:.2f}", f"{r.get('load_average_1min', 0):.1f}"])
    write_table(a.out, res, title, columns, table)


if __name__ == "__main__":
    main()
