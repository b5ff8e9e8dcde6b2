"""Render-time and render-memory benchmark of the plugins (issue 5 / 7 tables).

    python bench/render_bench.py [--btf FILE] [--ratio 0.25] [--spp 32] [--rounds 9]
                                 [--variant llvm_ad_rgb] [--out bench/results/render.json]

Renders one scene -- the preview sphere on a ground plane with sky and sun, 320 x 240 --
with four materials, same spp and seed:

* ``diffuse+bitmap``: Mitsuba's built-in ``diffuse`` with a ``bitmap`` texture of
  the BTF's top view at normal light (the baseline a BSDF should be compared to);
* ``btf``: the ground truth, raw BTF data;
* ``pwt``: the PWT file (encoded here at ``--ratio`` x PTM-RGB bytes with
  ``pwt-encode``'s defaults -- ``--basis auto``, degree chosen by held-out
  lights -- unless given);
* ``pwt-poly``: the same budget with ``--basis poly`` (polynomials only);
* ``pwt-16planes``: the same budget and basis as ``pwt`` with ``--max-planes 16``
  (the render budget: at most 16 coefficient planes per view);
* ``pwt-autoplanes``: the same with ``--max-planes auto`` (only the planes whose loss
  is negligible are dropped);
* ``ptm``: the PTM-RGB file rendered by the ``pwt`` plugin.

``--pair`` (with ``--btf`` and ``--pwt``) renders just that pair -- ``diffuse+bitmap``,
``btf`` on the given BTF (``store`` auto: DFMF/FMF files render from their factors
unless the raw store fits ``store_budget``, 2 GiB; the JSON's ``btf_store`` says
which) and ``pwt`` on the given file, nothing encoded or evaluated -- in two
scenes: the preview (only the
sphere carries the material) and ``scenes/all_btf.xml``'s (sphere and floor both
carry it, constant sky), at ``--width`` x ``--height``; each BSDF is loaded once
(its load seconds are reported) and shared by both scenes.  For captures too big
to encode here (e.g. 400 x 400 x 151 x 151: ``bench/results/render-400``).

``--filter-type`` sets the ``btf`` and ``pwt`` materials' ``filter_type`` (default
``bilinear``, as the README's rows were measured, although the plugins' default is
``stochastic``; ``bench/filtering.py`` compares both modes, with equal-time errors);
``--sampling`` their ``sampling`` (default ``cosine``, as the README's rows were
measured, although the plugins' default is ``btf``; ``bench/sampling.py`` compares both).

``--tile N`` renders a BTF of N x the resolution instead: the input repeated
N x N times (written once next to the input as ``<stem>-tiled<N>.rbtf`` and
encoded like any other).  The content stays that of the input, but the data a
lookup touches grows like real high-resolution captures (N^2 x the texels), so
the rows show how each plugin's cost scales with the BTF's size.

Every material renders once to compile its kernel, then ``--rounds`` times,
interleaved (round-robin), so machine noise hits all of them alike; the table
reports the median time of each as a **ratio** to ``diffuse+bitmap`` and to
``btf`` (never an absolute time), and each plugin's render-time texture memory.
Writes JSON and Markdown (``--out`` with ``.md`` beside it).
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, os.path.dirname(HERE))


def scene_dict(mi, bsdf, width=320, height=240, spp=32):
    T = mi.ScalarTransform4f
    return {
        "type": "scene",
        "integrator": {"type": "path", "max_depth": 4},
        "sensor": {"type": "perspective", "fov": 32,
                   "to_world": T().look_at(origin=[0, -5.2, 2.6], target=[0, 0, 0.85],
                                           up=[0, 0, 1]),
                   "sampler": {"type": "independent", "sample_count": spp},
                   "film": {"type": "hdrfilm", "width": width, "height": height}},
        "sphere": {"type": "sphere", "center": [0, 0, 1], "radius": 1.0, "bsdf": bsdf},
        "ground": {"type": "rectangle", "to_world": T().scale(6),
                   "bsdf": {"type": "diffuse", "reflectance": {"type": "rgb", "value": 0.45}}},
        "sky": {"type": "envmap", "filename": os.path.join(HERE, "..", "scenes", "textures",
                                                         "sky.exr"), "scale": 0.6},
        "sun": {"type": "directional", "direction": [-0.45, 0.55, -0.7],
                "irradiance": {"type": "rgb", "value": 2.5}},
    }


def scene_all_dict(mi, bsdf, width=320, height=240, spp=32):
    """``scenes/all_btf.xml``: the preview's camera and sun, the material on the sphere
    and the floor, constant sky."""
    d = scene_dict(mi, bsdf, width, height, spp)
    d["ground"]["bsdf"] = bsdf
    d["sky"] = {"type": "constant", "radiance": {"type": "rgb", "value": [0.35, 0.4, 0.5]}}
    return d


def interleaved_rounds(scenes, spp, rounds, seed=lambda r: 0, label="", keep_images=False):
    """Render every scene of ``scenes`` (a dict) once to compile its kernels, then
    ``rounds`` rounds of all of them in turn (round-robin, so machine noise hits them
    alike), round ``r`` with seed ``seed(r)``; prints ``<label>round r/N`` after each.

    Returns ``(times, images)``: per key the seconds of every round and, with
    ``keep_images``, its image of every round (else empty lists).  The benchmarks report
    medians of ``times`` as ratios (never absolute times).
    """
    from encoder.render import render
    times = {k: [] for k in scenes}
    images = {k: [] for k in scenes}
    for sc in scenes.values():
        render(sc, spp, 0)                                    # compile
    for r in range(rounds):
        for k, sc in scenes.items():
            img, secs = render(sc, spp, seed(r))
            times[k].append(secs)
            if keep_images:
                images[k].append(img)
        print(f"{label}round {r + 1}/{rounds}", file=sys.stderr, flush=True)
    return times, images


def pair_bench(a):
    """``--pair``: diffuse+bitmap vs btf vs pwt on a given pair, preview and all-BTF scenes."""
    import time
    import mitsuba as mi
    import pwt_mitsuba
    from pwt_mitsuba.variants import ensure_variant
    from pwt_mitsuba.formats import open_btf

    variant = ensure_variant(a.variant)
    pwt_mitsuba.register()
    ref = open_btf(a.btf)
    stem = os.path.join(a.data, os.path.splitext(os.path.basename(a.btf))[0])
    ensure_variant(variant)
    tex_path = f"{stem}-albedo.exr"
    tex = write_albedo(ref, tex_path)
    uv = [float(x) for x in a.uv_scale.replace(",", " ").split()]
    specs = {
        "diffuse+bitmap": {"type": "diffuse", "reflectance": {
            "type": "bitmap", "filename": tex_path,
            "to_uv": mi.ScalarTransform4f().scale([uv[0], uv[-1], 1])}},
        "btf": {"type": "btf", "filename": a.btf, "uv_scale": a.uv_scale,
                "filter_type": a.filter_type, "sampling": a.sampling},
        "pwt": {"type": "pwt", "filename": a.pwt, "uv_scale": a.uv_scale,
                "filter_type": a.filter_type, "sampling": a.sampling},
    }
    bsdfs, load_s = {}, {}
    for k, spec in specs.items():
        t0 = time.perf_counter()
        bsdfs[k] = mi.load_dict(spec)
        load_s[k] = time.perf_counter() - t0
        print(f"loaded {k} in {load_s[k]:.1f} s", file=sys.stderr, flush=True)
    makers = {"preview": scene_dict, "all_btf": scene_all_dict}
    scenes = {(sn, k): mk(mi, b, a.width, a.height, a.spp)
              for sn, mk in makers.items() for k, b in bsdfs.items()}
    scenes = {key: mi.load_dict(d) for key, d in scenes.items()}
    times, _ = interleaved_rounds(scenes, a.spp, a.rounds)
    med = {key: statistics.median(v) for key, v in times.items()}
    mem = {"diffuse+bitmap": tex.size * 4, "btf": bsdfs["btf"].texture_bytes(),
           "pwt": bsdfs["pwt"].texture_bytes()}
    ratios = {sn: {k: med[(sn, k)] / med[(sn, "diffuse+bitmap")] for k in specs}
              for sn in makers}
    vs_btf = {sn: {k: med[(sn, k)] / med[(sn, "btf")] for k in specs} for sn in makers}
    res = {"variant": variant, "spp": a.spp, "rounds": a.rounds, "film": [a.width, a.height],
           "filter_type": a.filter_type, "sampling": a.sampling,
           "btf_store": bsdfs["btf"].store_kind,
           "btf": os.path.basename(a.btf), "pwt": os.path.basename(a.pwt),
           "btf_size": [ref.width, ref.height], "n_views": ref.n_views,
           "n_lights": ref.n_lights, "load_average_1min": os.getloadavg()[0],
           "load_seconds": load_s, "median_seconds_do_not_quote":
               {f"{sn}/{k}": v for (sn, k), v in med.items()},
           "time_vs_diffuse_bitmap": ratios, "time_vs_btf": vs_btf, "texture_bytes": mem,
           "file_bytes": {"btf": os.path.getsize(a.btf), "pwt": os.path.getsize(a.pwt)},
           "pwt_planes": len(bsdfs["pwt"].plane_ids), "pwt_mip_levels": bsdfs["pwt"].levels}
    os.makedirs(os.path.dirname(a.out), exist_ok=True)
    with open(a.out, "w") as f:
        json.dump(res, f, indent=2)
    md = [f"Render benchmark, given pair ({variant}, {a.spp} spp, {a.width} x {a.height}; BTF "
          f"{res['btf']} and {res['pwt']}: {ref.width} x {ref.height} texels, {ref.n_views} x "
          f"{ref.n_lights} directions; pwt: {res['pwt_planes']} planes, "
          f"{res['pwt_mip_levels']} mip level(s); median of {a.rounds} interleaved rounds, "
          f"ratios measured in one run; 1-minute load average "
          f"{res['load_average_1min']:.1f}).  preview: only the sphere carries the material; "
          "all_btf: sphere and floor (scenes/all_btf.xml).", "",
          "| scene | material | time vs diffuse+bitmap | time vs btf | load s "
          "| render-time texture bytes | file bytes |",
          "|---|---|---|---|---|---|---|"]
    for sn in makers:
        for k in specs:
            md.append(f"| {sn} | {k} | {ratios[sn][k]:.2f} | {vs_btf[sn][k]:.2f} "
                      f"| {load_s[k]:.1f} | {mem[k]} | {res['file_bytes'].get(k, '-')} |")
    with open(os.path.splitext(a.out)[0] + ".md", "w") as f:
        f.write("\n".join(md) + "\n")
    print("\n".join(md))


def write_albedo(ref, path):
    """The ``diffuse``+``bitmap`` baseline's texture: ``ref``'s top view at normal light
    (index 0 of both tables) times pi, written to ``path``; returns the image."""
    import mitsuba as mi
    from pwt_mitsuba import compute as C
    tex = C.to_numpy(ref.view(0))[0] * 3.14159265
    mi.Bitmap(tex).write(path)
    return tex


def tiled(path, n):
    """``path`` repeated ``n x n`` times in space, written once beside it (``.rbtf``)."""
    import drjit as dr
    from pwt_mitsuba import compute as C
    from pwt_mitsuba.btf import FunctionBTF
    from pwt_mitsuba.formats import open_btf, write_btf
    out = f"{os.path.splitext(path)[0]}-tiled{n}.rbtf"
    if os.path.exists(out):
        return out
    src = open_btf(path)
    h, w = src.height, src.width

    def view(i):
        t = src.view(i)                                  # [L, h, w, 3]
        nl = t.shape[0]
        idx = dr.arange(C.UInt32, nl * n * h * n * w * 3)
        c = idx % 3
        x = (idx // 3) % (n * w)
        y = (idx // (3 * n * w)) % (n * h)
        l_ = idx // (3 * n * w * n * h)
        v = dr.gather(C.Float, t.array, ((l_ * h + y % h) * w + x % w) * 3 + c)
        return C.TensorXf(v, shape=(nl, n * h, n * w, 3))

    big = FunctionBTF(view, src.view_dirs, src.light_dirs, n * w, n * h,
                      name=f"{src.name}-tiled{n}", cosine_included=src.cosine_included,
                      meta=dict(src.meta, tiled=n))
    print(f"writing {out} ({n * w} x {n * h}) ...", file=sys.stderr, flush=True)
    write_btf(big, out)
    return out


def _arguments(argv):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--btf", help="ground-truth BTF (default: the demo's built-in one)")
    p.add_argument("--pwt", help="PWT file (default: encode at --ratio)")
    p.add_argument("--ratio", type=float, default=0.25)
    p.add_argument("--spp", type=int, default=32)
    p.add_argument("--rounds", type=int, default=9)
    p.add_argument("--uv-scale", default="6, 3")
    p.add_argument("--variant", default=None)
    p.add_argument("--tile", type=int, default=1,
                   help="render the input repeated N x N times (N x the resolution)")
    p.add_argument("--data", default=os.path.join(HERE, "..", "bench-data"))
    p.add_argument("--pair", action="store_true",
                   help="render only the given --btf / --pwt pair, preview and all-BTF scenes")
    p.add_argument("--width", type=int, default=320, help="film width (--pair)")
    p.add_argument("--height", type=int, default=240, help="film height (--pair)")
    p.add_argument("--filter-type", choices=("bilinear", "stochastic"), default="bilinear",
                   help="filter_type of the btf and pwt materials (default bilinear, as the "
                        "README's rows were measured; the plugins' default is stochastic; "
                        "bench/filtering.py compares both)")
    p.add_argument("--sampling", choices=("cosine", "btf"), default="cosine",
                   help="sampling of the btf and pwt materials (bench/sampling.py compares "
                        "both)")
    p.add_argument("--out", default=None,
                   help="JSON result (default: bench/results/render.json, or "
                        "render-tiled<N>.json with --tile)")
    a = p.parse_args(argv)
    return p, a


def _inputs(a):
    """The BTF, every file the benchmark renders (encoded once into ``--data``) and the
    baseline's albedo texture: ``(variant, ref, paths, tex)``."""
    import pwt_mitsuba
    from pwt_mitsuba.variants import ensure_variant
    from encoder.demo import default_btf
    from encoder.ptm import encode_ptm
    from encoder.pwt import Target, encode_pwt
    from pwt_mitsuba.formats import open_btf

    variant = ensure_variant(a.variant)
    pwt_mitsuba.register()
    os.makedirs(a.data, exist_ok=True)
    btf_path = a.btf or default_btf(a.data, quiet=True)
    if a.tile > 1:
        btf_path = tiled(btf_path, a.tile)
    ref = open_btf(btf_path)
    stem = os.path.join(a.data, os.path.splitext(os.path.basename(btf_path))[0])
    pwt_path = a.pwt or f"{stem}-pwt{a.ratio:g}-basis-auto.pwt"
    poly_path = f"{stem}-pwt{a.ratio:g}-basis-poly.pwt"
    capped_path = f"{stem}-pwt{a.ratio:g}-basis-auto-planes16.pwt"
    autoplanes_path = f"{stem}-pwt{a.ratio:g}-basis-auto-planesauto.pwt"
    for path, basis, planes in ((pwt_path, "auto", None), (poly_path, "poly", None),
                                (capped_path, "auto", 16), (autoplanes_path, "auto", "auto")):
        if not os.path.exists(path):
            encode_pwt(ref, path, target=Target("ratio", a.ratio), max_degree="auto",
                       basis=basis, max_planes=planes, progress=False)
    ptm_path = f"{stem}-ptm-rgb.pwt"
    if not os.path.exists(ptm_path):
        encode_ptm(ref, ptm_path, progress=False)
    ensure_variant(variant)
    tex_path = f"{stem}-albedo.exr"
    tex = write_albedo(ref, tex_path)

    paths = {"btf": btf_path, "pwt": pwt_path, "pwt-poly": poly_path,
             "pwt-16planes": capped_path, "pwt-autoplanes": autoplanes_path, "ptm": ptm_path,
             "albedo": tex_path}
    return variant, ref, paths, tex


def _materials(mi, a, paths):
    """Every material the benchmark renders, as Mitsuba dicts."""
    uv = [float(x) for x in a.uv_scale.replace(",", " ").split()]
    mats = {
        "diffuse+bitmap": {"type": "diffuse", "reflectance": {
            "type": "bitmap", "filename": paths["albedo"],
            "to_uv": mi.ScalarTransform4f().scale([uv[0], uv[-1], 1])}},
        "btf": {"type": "btf", "filename": paths["btf"], "uv_scale": a.uv_scale},
        "pwt": {"type": "pwt", "filename": paths["pwt"], "uv_scale": a.uv_scale},
        "pwt-poly": {"type": "pwt", "filename": paths["pwt-poly"], "uv_scale": a.uv_scale},
        "pwt-16planes": {"type": "pwt", "filename": paths["pwt-16planes"], "uv_scale": a.uv_scale},
        "pwt-autoplanes": {"type": "pwt", "filename": paths["pwt-autoplanes"], "uv_scale": a.uv_scale},
        "ptm": {"type": "pwt", "filename": paths["ptm"], "uv_scale": a.uv_scale},
    }
    for k, spec in mats.items():
        if spec["type"] in ("btf", "pwt"):
            spec["filter_type"] = a.filter_type
            spec["sampling"] = a.sampling
    return mats


def main(argv=None):
    p, a = _arguments(argv)
    if a.pair:
        if not (a.btf and a.pwt):
            p.error("--pair needs --btf and --pwt")
        if a.out is None:
            a.out = os.path.join(HERE, "results", "render-pair.json")
        return pair_bench(a)
    if a.out is None:
        name = "render.json" if a.tile <= 1 else f"render-tiled{a.tile}.json"
        a.out = os.path.join(HERE, "results", name)

    import mitsuba as mi
    from pwt_mitsuba.formats import open_btf
    variant, ref, paths, tex = _inputs(a)
    mats = _materials(mi, a, paths)
    btf_path = paths["btf"]
    scenes = {k: mi.load_dict(scene_dict(mi, b, spp=a.spp)) for k, b in mats.items()}
    times, _ = interleaved_rounds(scenes, a.spp, a.rounds)
    med = {k: statistics.median(v) for k, v in times.items()}
    mem = {"diffuse+bitmap": tex.size * 4}
    for k in ("btf", "pwt", "pwt-poly", "pwt-16planes", "pwt-autoplanes", "ptm"):
        mem[k] = next(s.bsdf() for s in scenes[k].shapes()
                      if hasattr(s.bsdf(), "texture_bytes")).texture_bytes()
    files = {k: os.path.getsize(path) for k, path in paths.items() if k != "albedo"}
    from encoder.evaluate import evaluate
    compressed = [k for k in paths if k not in ("btf", "albedo")]
    btf_rmse = {"btf": 0.0}
    for k in compressed:
        btf_rmse[k] = evaluate(ref, open_btf(paths[k]))["rmse"]
    planes = {k: len(next(s.bsdf() for s in scenes[k].shapes()
                          if hasattr(s.bsdf(), "texture_bytes")).plane_ids) for k in compressed}
    res = {"variant": variant, "spp": a.spp, "rounds": a.rounds, "film": [320, 240],
           "filter_type": a.filter_type, "sampling": a.sampling,
           "btf": os.path.basename(btf_path), "btf_size": [ref.width, ref.height], "tile": a.tile,
           "n_views": ref.n_views, "n_lights": ref.n_lights, "ratio": a.ratio,
           "load_average_1min": os.getloadavg()[0],
           "median_seconds_do_not_quote": med,
           "time_vs_diffuse_bitmap": {k: med[k] / med["diffuse+bitmap"] for k in med},
           "time_vs_btf": {k: med[k] / med["btf"] for k in med},
           "texture_bytes": mem, "file_bytes": files, "btf_rmse": btf_rmse,
           "planes": planes}
    _write(a, res, list(mats))


def _write(a, res, names):
    """``--out`` (JSON) and the Markdown table (rows ``names``) beside it."""
    mem, files, planes, btf_rmse = (res[k] for k in ("texture_bytes", "file_bytes", "planes",
                                                     "btf_rmse"))
    w, h = res["btf_size"]
    os.makedirs(os.path.dirname(a.out), exist_ok=True)
    with open(a.out, "w") as f:
        json.dump(res, f, indent=2)
    md = [f"Render benchmark ({res['variant']}, {a.spp} spp, 320 x 240, preview sphere; BTF "
          f"{w} x {h} texels"
          f"{f' (the input tiled {a.tile} x {a.tile})' if a.tile > 1 else ''}, "
          f"{res['n_views']} x {res['n_lights']} directions; "
          f"median of {a.rounds} interleaved rounds, ratios measured in one run; 1-minute load "
          f"average {res['load_average_1min']:.1f}):", "",
          "| material | time vs diffuse+bitmap | time vs btf | render-time texture bytes "
          "| file bytes | planes | BTF RMSE |",
          "|---|---|---|---|---|---|---|"]
    for k in names:
        rm = btf_rmse.get(k)
        md.append(f"| {k} | {res['time_vs_diffuse_bitmap'][k]:.2f} | {res['time_vs_btf'][k]:.2f} "
                  f"| {mem[k]} | {files.get(k, '-')} | {planes.get(k, '-')} "
                  f"| {'-' if rm is None else f'{rm:.5f}'} |")
    with open(os.path.splitext(a.out)[0] + ".md", "w") as f:
        f.write("\n".join(md) + "\n")
    print("\n".join(md))


if __name__ == "__main__":
    main()
