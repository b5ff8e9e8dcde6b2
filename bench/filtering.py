"""``filter_type`` bilinear vs stochastic (issue 16): render time, equal-spp and equal-time
error, and how often stochastic estimates are clamped.

    python bench/filtering.py [--tiles 2 8] [--spp 16] [--ref-spp 512] [--rounds 9]
                              [--width 160] [--height 120] [--out bench/results/filtering.json]
    python bench/filtering.py --btf FILE --pwt FILE [--mip-levels N] [...]

For each ``--tiles N`` the demo's built-in BTF repeated N x N times (render_bench's
``tiled``: N = 2 gives 64 x 64 texels, 8 gives 256 x 256) and its PWT file (the encoder's
defaults at ``--ratio`` x PTM-RGB bytes) render in two scenes, the preview (only the
sphere carries the material) and ``scenes/all_btf.xml``'s (sphere and floor), with:

* ``diffuse+bitmap`` (the baseline) and ``python-constant`` (a Python BSDF returning a
  constant: what any Python BSDF costs in this integrator, the floor);
* ``btf`` and ``pwt``, each ``bilinear`` and ``stochastic``.

``--btf FILE --pwt FILE`` runs one given pair instead (e.g. a real-size UBO2014 DFMF file
and its PWT file; ``--mip-levels`` is passed to the ``pwt`` BSDFs, whose two copies are
held at once).

Times: every material renders once to compile, then ``--rounds`` interleaved rounds;
medians as ratios to ``diffuse+bitmap`` (never absolute times).  Errors: image RMSE to a
converged reference (the same material, ``bilinear``, ``--ref-spp`` spp, another seed)
at ``--spp`` (equal spp) and at the spp the stochastic mode reaches in the bilinear
mode's time (equal time, rounded down, at least ``--spp``).  Clamping: over 2^20 random
lookups (uniform uv, cosine-distributed view and light), the share of valid lookups
whose stochastic estimate is 0 (a chosen corner value <= 0, clamped), and the mean
stochastic minus bilinear value relative to the mean value (the clamp's bias, with
its standard error).  Writes JSON and Markdown (``--out``, ``.md`` beside it).
"""

from __future__ import annotations

import argparse
import math
import os
import statistics
import sys

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, os.path.dirname(HERE))
sys.path.insert(0, HERE)

MODES = ("bilinear", "stochastic")


def _constant_bsdf(mi):
    """A Python BSDF returning a constant (cosine-weighted sampling): the cost floor."""
    import drjit as dr

    class Constant(mi.BSDF):
        def __init__(self, props):
            mi.BSDF.__init__(self, props)
            self.m_flags = mi.BSDFFlags.DiffuseReflection | mi.BSDFFlags.FrontSide
            self.m_components = [self.m_flags]

        def _val(self, si, wo, active):
            ok = active & (mi.Frame3f.cos_theta(si.wi) > 0) & (mi.Frame3f.cos_theta(wo) > 0)
            return dr.select(ok, mi.Color3f(0.12) * mi.Frame3f.cos_theta(wo), 0.0)

        def eval(self, ctx, si, wo, active=True):
            return self._val(si, wo, active)

        def pdf(self, ctx, si, wo, active=True):
            return dr.maximum(mi.Frame3f.cos_theta(wo), 0.0) * dr.inv_pi

        def eval_pdf(self, ctx, si, wo, active=True):
            return self._val(si, wo, active), self.pdf(ctx, si, wo, active)

        def sample(self, ctx, si, s1, s2, active=True):
            bs = dr.zeros(mi.BSDFSample3f)
            bs.wo = mi.warp.square_to_cosine_hemisphere(s2)
            bs.pdf = mi.warp.square_to_cosine_hemisphere_pdf(bs.wo)
            bs.eta = 1.0
            bs.sampled_type = mi.UInt32(+mi.BSDFFlags.DiffuseReflection)
            bs.sampled_component = mi.UInt32(0)
            ok = active & (mi.Frame3f.cos_theta(si.wi) > 0)
            return bs, dr.select(ok, mi.Color3f(0.12 * dr.pi), 0.0)

        def traverse(self, callback):
            pass

    mi.register_bsdf("python_constant", lambda props: Constant(props))


def _inputs(a, tile):
    from encoder.demo import default_btf
    from encoder.pwt import Target, encode_pwt
    from pwt_mitsuba.formats import open_btf
    from render_bench import tiled
    btf_path = default_btf(a.data, quiet=True)
    if tile > 1:
        btf_path = tiled(btf_path, tile)
    ref = open_btf(btf_path)
    stem = os.path.join(a.data, os.path.splitext(os.path.basename(btf_path))[0])
    pwt_path = f"{stem}-pwt{a.ratio:g}-basis-auto.pwt"
    if not os.path.exists(pwt_path):
        print(f"encoding {pwt_path} ...", file=sys.stderr, flush=True)
        encode_pwt(ref, pwt_path, target=Target("ratio", a.ratio), max_degree="auto",
                   basis="auto", progress=False)
    return ref, btf_path, pwt_path, _albedo(stem, ref)


def _albedo(stem, ref):
    """``<stem>-albedo.exr``, the ``diffuse``+``bitmap`` texture (written once)."""
    from render_bench import write_albedo
    tex_path = f"{stem}-albedo.exr"
    if not os.path.exists(tex_path):
        write_albedo(ref, tex_path)
    return tex_path


def _rmse(a, b):
    import numpy as np
    return float(np.sqrt(np.mean((np.asarray(a, np.float64) - np.asarray(b, np.float64)) ** 2)))


def _clamp_stats(mi, bsdfs, n=1 << 20):
    """Per material: share of valid lookups with a zero stochastic estimate, and the mean
    (stochastic - bilinear) / mean(bilinear) with its standard error."""
    import drjit as dr
    s = mi.PCG32(n)
    si = dr.zeros(mi.SurfaceInteraction3f, n)
    si.uv = mi.Point2f(s.next_float32() * 6, s.next_float32() * 3)
    si.wi = mi.warp.square_to_cosine_hemisphere(mi.Point2f(s.next_float32(), s.next_float32()))
    si.sh_frame = mi.Frame3f(mi.Vector3f(0, 0, 1))
    si.p = mi.Point3f(s.next_float32(), s.next_float32(), s.next_float32())
    wo = mi.warp.square_to_cosine_hemisphere(mi.Point2f(s.next_float32(), s.next_float32()))
    ctx = mi.BSDFContext()
    out = {}
    for name in ("btf", "pwt"):
        bil = bsdfs[name, "bilinear"].eval(ctx, si, wo)
        sto = bsdfs[name, "stochastic"].eval(ctx, si, wo)
        lum_b = (bil[0] + bil[1] + bil[2]) / 3
        lum_s = (sto[0] + sto[1] + sto[2]) / 3
        valid = lum_b > 0
        nv = dr.count(valid)[0]
        zero = dr.count(valid & (lum_s <= 0))[0]
        d = dr.select(valid, lum_s - lum_b, 0.0)
        mean_b = dr.sum(dr.select(valid, lum_b, 0.0))[0] / nv
        md = dr.sum(d)[0] / nv
        sd = math.sqrt(max(dr.sum(d * d)[0] / nv - md * md, 0.0))
        out[name] = {"lookups": int(nv), "zero_estimates_share": zero / nv,
                     "relative_bias": md / mean_b, "relative_bias_stderr": sd / mean_b / math.sqrt(nv)}
    return out


def _given_inputs(a):
    """``--btf`` / ``--pwt``: the pair, and a bitmap of the BTF's first view at normal
    light for ``diffuse+bitmap`` (written into ``--data`` once)."""
    from pwt_mitsuba.formats import open_btf
    ref = open_btf(a.btf)
    stem = os.path.join(a.data, os.path.splitext(os.path.basename(a.btf))[0])
    return ref, a.btf, a.pwt, _albedo(stem, ref)


def run_tile(a, tile):
    import mitsuba as mi
    from encoder.render import render
    from render_bench import interleaved_rounds, scene_all_dict, scene_dict
    ref, btf_path, pwt_path, tex_path = _inputs(a, tile) if tile else _given_inputs(a)
    uv = [float(x) for x in a.uv_scale.replace(",", " ").split()]
    specs = {"diffuse+bitmap": {"type": "diffuse", "reflectance": {
                 "type": "bitmap", "filename": tex_path,
                 "to_uv": mi.ScalarTransform4f().scale([uv[0], uv[-1], 1])}},
             "python-constant": {"type": "python_constant"}}
    for m in MODES:
        # sampling pinned to cosine: the README's numbers were measured so (bench/sampling.py
        # compares the sampling modes)
        specs[f"btf/{m}"] = {"type": "btf", "filename": btf_path, "uv_scale": a.uv_scale,
                             "filter_type": m, "sampling": "cosine"}
        specs[f"pwt/{m}"] = {"type": "pwt", "filename": pwt_path, "uv_scale": a.uv_scale,
                             "filter_type": m, "sampling": "cosine",
                             "mip_levels": a.mip_levels}
    bsdfs = {k: mi.load_dict(v) for k, v in specs.items()}
    makers = {"preview": scene_dict, "all_btf": scene_all_dict}
    scenes = {(sn, k): mi.load_dict(mk(mi, b, a.width, a.height, a.spp))
              for sn, mk in makers.items() for k, b in bsdfs.items()}
    times, rounds = interleaved_rounds(scenes, a.spp, a.rounds, label=f"tile {tile or 'pair'}: ",
                                       keep_images=True)
    imgs = {key: v[-1] for key, v in rounds.items()}         # the last round's renders
    med = {key: statistics.median(v) for key, v in times.items()}
    ratio = {sn: {k: med[sn, k] / med[sn, "diffuse+bitmap"] for k in specs} for sn in makers}
    errors = {}
    for sn in makers:
        for mat in ("btf", "pwt"):
            conv = render(scenes[sn, f"{mat}/bilinear"], a.ref_spp, 12345)[0]
            e_bil = _rmse(imgs[sn, f"{mat}/bilinear"], conv)
            e_sto = _rmse(imgs[sn, f"{mat}/stochastic"], conv)
            speed = med[sn, f"{mat}/bilinear"] / med[sn, f"{mat}/stochastic"]
            spp_eq = max(a.spp, int(a.spp * speed))
            img_eq = render(scenes[sn, f"{mat}/stochastic"], spp_eq, 0)[0]
            e_eq = _rmse(img_eq, conv)
            errors[f"{sn}/{mat}"] = {
                "rmse_bilinear": e_bil, "rmse_stochastic_equal_spp": e_sto,
                "equal_spp_ratio": e_sto / e_bil, "stochastic_spp_in_bilinear_time": spp_eq,
                "rmse_stochastic_equal_time": e_eq, "equal_time_ratio": e_eq / e_bil}
            print(f"tile {tile or 'pair'}: {sn}/{mat} errors done", file=sys.stderr, flush=True)
    clamp = _clamp_stats(mi, {(m.split("/")[0], m.split("/")[1]): b
                              for m, b in bsdfs.items() if "/" in m})
    return {"tile": tile, "btf": os.path.basename(btf_path),
            "btf_size": [ref.width, ref.height], "n_views": ref.n_views,
            "n_lights": ref.n_lights, "pwt": os.path.basename(pwt_path),
            "pwt_planes": len(bsdfs["pwt/bilinear"].plane_ids),
            "btf_store": bsdfs["btf/bilinear"].store_kind,     # store auto's choice
            "median_seconds_do_not_quote": {f"{sn}/{k}": v for (sn, k), v in med.items()},
            "time_vs_diffuse_bitmap": ratio, "errors": errors, "clamping": clamp}


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--tiles", type=int, nargs="+", default=[2, 8])
    p.add_argument("--spp", type=int, default=16)
    p.add_argument("--ref-spp", type=int, default=512)
    p.add_argument("--rounds", type=int, default=9)
    p.add_argument("--width", type=int, default=160)
    p.add_argument("--height", type=int, default=120)
    p.add_argument("--ratio", type=float, default=0.25)
    p.add_argument("--uv-scale", default="6, 3")
    p.add_argument("--variant", default=None)
    p.add_argument("--btf", help="ground-truth BTF of a given pair (with --pwt), instead "
                                 "of --tiles")
    p.add_argument("--pwt", help="PWT file of the given pair")
    p.add_argument("--mip-levels", type=int, default=0,
                   help="the pwt BSDFs' mip_levels (0: auto)")
    p.add_argument("--data", default=os.path.join(HERE, "..", "bench-data"))
    p.add_argument("--out", default=os.path.join(HERE, "results", "filtering.json"))
    a = p.parse_args(argv)
    import mitsuba as mi
    import pwt_mitsuba
    from pwt_mitsuba.variants import ensure_variant
    variant = ensure_variant(a.variant)
    pwt_mitsuba.register()
    _constant_bsdf(mi)
    os.makedirs(a.data, exist_ok=True)
    res = {"variant": variant, "spp": a.spp, "ref_spp": a.ref_spp, "rounds": a.rounds,
           "film": [a.width, a.height], "ratio": a.ratio, "runs": []}
    if bool(a.btf) != bool(a.pwt):
        p.error("--btf and --pwt go together")
    for tile in ([None] if a.btf else a.tiles):
        res["runs"].append(run_tile(a, tile))
        res["load_average_1min"] = os.getloadavg()[0]
        _write(a, res)


def _write(a, res):
    from tables import table_lines, write_report
    md = [f"filter_type benchmark ({res['variant']}, {a.spp} spp, {a.width} x {a.height}, "
          f"path depth 4; median of {a.rounds} interleaved rounds, ratios measured in one "
          f"run; 1-minute load average {res['load_average_1min']:.1f}).  preview: only the "
          "sphere carries the material; all_btf: sphere and floor (scenes/all_btf.xml).  "
          "python-constant: a Python BSDF returning a constant (the floor of any Python "
          "BSDF here).", ""]
    for run in res["runs"]:
        w, h = run["btf_size"]
        what = (f"the built-in BTF tiled {run['tile']} x {run['tile']}" if run["tile"]
                else f"{run['btf']}, {run['pwt']}")
        md += [f"BTF {w} x {h} texels ({what}), "
               f"{run['n_views']} x {run['n_lights']} directions; pwt: {run['pwt_planes']} "
               "planes.", ""]
        rows = []
        for sn, ratios in run["time_vs_diffuse_bitmap"].items():
            for k, r in ratios.items():
                mat, _, mode = k.partition("/")
                e = run["errors"].get(f"{sn}/{mat}")
                if mode == "stochastic" and e:
                    cols = (f"{e['equal_spp_ratio']:.3f}", str(e["stochastic_spp_in_bilinear_time"]),
                            f"{e['equal_time_ratio']:.3f}")
                elif mode == "bilinear":
                    cols = ("1", str(a.spp), "1")
                else:
                    cols = ("-", "-", "-")
                rows.append([sn, mat, mode or "-", f"{r:.2f}", *cols])
        md += table_lines(["scene", "material", "filter_type", "time vs diffuse+bitmap",
                           "RMSE vs bilinear (equal spp)", "stochastic spp in bilinear's time",
                           "RMSE vs bilinear (equal time)"], rows)
        md += [""] + table_lines(
            ["material", "valid lookups", "stochastic estimates clamped to 0",
             "relative bias (stochastic - bilinear)"],
            [[mat, c["lookups"], f"{100 * c['zero_estimates_share']:.4f} %",
              f"{c['relative_bias']:+.2e} +- {c['relative_bias_stderr']:.1e}"]
             for mat, c in run["clamping"].items()])
        md.append("")
    write_report(a.out, res, md)


if __name__ == "__main__":
    main()
