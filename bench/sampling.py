"""``sampling`` cosine vs btf (issue 17): render noise at equal spp and at equal time, and
the time per sample.

    python bench/sampling.py [--materials corduroy leather ...] [--size 32] [--spp 16]
                             [--ref-spp 512] [--rounds 4] [--width 96] [--height 72]
                             [--bsdf pwt] [--out bench/results/sampling.json]

For every built-in material (``encoder.synth.MATERIALS``; ``--size`` x ``--size``
texels, ubo81 directions, measured like the demo's BTF) and its PWT file (the encoder's
defaults, 25 % of PTM-RGB's bytes, which stores the sampling table of the raw data unless
it would take more than 1 % of the budget; the table marks such files),
two scenes render with the ``--bsdf`` material (``pwt`` by default; ``btf``, the ground
truth, samples the same directions): ``scenes/all_btf.xml`` (sphere and floor both carry
the material, constant sky plus sun) and ``scenes/cloth.xml`` (a draped cloth, two-sided,
on a diffuse floor), and ``cloth_nosun``, ``cloth.xml`` without its sun (a directional,
delta light: the noise of what it lights -- texture variation inside a pixel, the sunlit
floor seen in the material -- is the same for every BSDF sampling, so this row shows
what sampling changes), at ``--width`` x ``--height``.

For each of ``sampling`` = ``cosine`` and ``btf``:

* time: one render to compile, then ``--rounds`` renders at ``--spp``, the modes
  interleaved; the median time of ``btf`` over that of ``cosine`` is the time per sample
  ratio (never an absolute time);
* MSE at equal spp: the mean over the rounds (seeds 1..rounds) of the per-pixel,
  per-channel squared error to a converged reference, minus the reference's own
  variance.  The reference is the mean of one ``cosine`` and one ``btf`` render at
  ``--ref-spp`` (both unbiased, other seeds); its variance is estimated as a quarter of
  their mean squared difference and subtracted (``ref_variance`` in the JSON; raw MSEs are
  kept too);
* MSE at equal time: ``btf`` rendered at the spp it reaches in ``cosine``'s time
  (``floor(spp x time_cosine / time_btf)``, at least 1), same rounds and reference;
* the equal-spp MSE ratio also over the pixels whose samples all see a surface carrying
  the material (Mitsuba's ``aov`` integrator, ``shape_index``): in ``cloth.xml`` the
  diffuse floor fills most of the frame, and its noise does not depend on the material's
  sampling.

The table gives per material and scene the MSE ratio btf / cosine at equal spp and at
equal time and the time-per-sample ratio.  Writes JSON and Markdown (``--out`` with
``.md`` beside it) and, per scene, a PNG of the reference and both 16-spp renders of
the most glossy material (``glazed_tiles``) when it is measured.
"""

from __future__ import annotations

import argparse
import math
import os
import statistics
import sys

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(HERE)
sys.path.insert(0, ROOT)
sys.path.insert(0, HERE)

MODES = ("cosine", "btf")
#: scene name -> (file in scenes/, extra parameters); cloth_nosun: cloth.xml without its
#: sun (a delta light, whose lighting no BSDF sampling changes)
SCENES = {"all_btf": ("all_btf.xml", {}), "cloth": ("cloth.xml", {}),
          "cloth_nosun": ("cloth.xml", {"sun": 0})}
#: the materials the README calls glossy (a lobe much narrower than the hemisphere)
GLOSSY = ("glazed_tiles", "brushed_metal")


def _inputs(a, material):
    """The material's raw BTF and PWT file in ``--data`` (made once)."""
    from encoder.pwt import Target, encode_pwt
    from encoder.synth import generate
    from pwt_mitsuba.formats import open_btf, write_btf
    stem = os.path.join(a.data, f"{material}-{a.size}-ubo81")
    raw = stem + ".rbtf"
    if not os.path.exists(raw):
        print(f"measuring {material} ...", file=sys.stderr, flush=True)
        write_btf(generate(material, size=a.size, directions="ubo81", spp=4, depth=3, seed=0,
                           progress=True), raw)
    pwt = stem + "-pwt0.25.pwt"
    if not os.path.exists(pwt):
        print(f"encoding {pwt} ...", file=sys.stderr, flush=True)
        with open_btf(raw) as b:
            encode_pwt(b, pwt, target=Target("ratio", 0.25), progress=False)
    return raw, pwt


def _mse(a, b):
    import numpy as np
    d = np.asarray(a, np.float64) - np.asarray(b, np.float64)
    return float(np.mean(d * d))


def _scene(scene, bsdf, material_file, mode, a):
    from encoder.render import load_scene
    path, extra = scene
    # filter_type pinned to bilinear, as the README's numbers were measured (the noise
    # compared is the sampling's; bench/filtering.py compares the filter types)
    return load_scene(os.path.join(ROOT, "scenes", path),
                      dict({"btf": material_file, "bsdf_type": bsdf, "sampling": mode,
                            "filter_type": "bilinear", "width": a.width,
                            "height": a.height, "spp": a.spp}, **extra),
                      a.variant)


def measure(a, material, scene_name):
    """One material in one scene: times, references and MSEs of both modes."""
    import numpy as np
    from encoder.render import render
    from render_bench import interleaved_rounds
    raw, pwt = _inputs(a, material)
    file = pwt if a.bsdf == "pwt" else raw
    scenes = {m: _scene(SCENES[scene_name], a.bsdf, file, m, a) for m in MODES}
    times, rounds = interleaved_rounds(scenes, a.spp, a.rounds, seed=lambda r: 1 + r,
                                       label=f"{material} {scene_name}: ", keep_images=True)
    imgs = {m: [np.array(x) for x in rounds[m]] for m in MODES}
    ref_a = np.array(render(scenes["cosine"], a.ref_spp, 1000)[0])
    ref_b = np.array(render(scenes["btf"], a.ref_spp, 2000)[0])
    ref = 0.5 * (ref_a + ref_b)
    ref_var = _mse(ref_a, ref_b) / 4.0
    med = {m: statistics.median(times[m]) for m in MODES}
    eq_spp = max(1, int(math.floor(a.spp * med["cosine"] / med["btf"])))
    eq = [np.array(render(scenes["btf"], eq_spp, 100 + r)[0]) for r in range(a.rounds)]
    mask = _material_mask(scenes["cosine"])
    masked = {m: statistics.mean(_mse(x[mask], ref[mask]) for x in imgs[m]) -
              _mse(ref_a[mask], ref_b[mask]) / 4.0 for m in MODES} if mask.any() else None
    raw_mse = {m: statistics.mean(_mse(x, ref) for x in imgs[m]) for m in MODES}
    raw_eq = statistics.mean(_mse(x, ref) for x in eq)
    mse = {m: raw_mse[m] - ref_var for m in MODES}
    mse_eq = raw_eq - ref_var
    from pwt_mitsuba.pwtfile import open_pwt
    with open_pwt(pwt) as f:
        stored = f.sampling_table() is not None
    row = {"material": material, "scene": scene_name, "table_stored": stored,
           "mse_cosine": mse["cosine"], "mse_btf": mse["btf"], "mse_btf_equal_time": mse_eq,
           "equal_spp_ratio": mse["btf"] / mse["cosine"],
           "equal_time_ratio": mse_eq / mse["cosine"], "equal_time_spp": eq_spp,
           "time_per_sample_ratio": med["btf"] / med["cosine"],
           "material_pixels": int(mask.sum()), "pixels": int(mask.size),
           "material_mse": masked,
           "material_equal_spp_ratio": masked["btf"] / masked["cosine"] if masked else None,
           "raw_mse": dict(raw_mse, btf_equal_time=raw_eq), "ref_variance": ref_var,
           "reference_mean": float(ref.mean()),
           "median_seconds_do_not_quote": med}
    if material == "glazed_tiles":
        _figure(a, scene_name, ref, imgs["cosine"][0], imgs["btf"][0])
    return row


def _material_mask(scene):
    """Pixels whose every sample hits a shape carrying the material (Mitsuba's ``aov``
    integrator, ``shape_index``: 1 + the shape's index in ``scene.shapes()``)."""
    import numpy as np
    import mitsuba as mi
    ids = [i + 1 for i, sh in enumerate(scene.shapes())
           if type(sh.bsdf()).__name__ in ("BTFBSDF", "PWTBSDF")]
    aov = mi.load_dict({"type": "aov", "aovs": "s:shape_index"})
    idx = np.array(mi.render(scene, integrator=aov, spp=16))[..., -1]
    whole = np.abs(idx - np.round(idx)) < 1e-4          # no edge blends two shapes
    return whole & np.isin(np.round(idx), ids)


def _figure(a, scene_name, ref, cos, btf):
    """reference | cosine | btf, tone-mapped side by side (PNG, ``encoder.render.tonemap``)."""
    import numpy as np
    import mitsuba as mi
    from encoder.render import tonemap
    strip = np.ascontiguousarray(np.concatenate([ref, cos, btf], axis=1)[..., :3])
    path = os.path.join(os.path.dirname(a.out), f"sampling-{scene_name}.png")
    mi.Bitmap(tonemap(mi.TensorXf(strip))).convert(
        mi.Bitmap.PixelFormat.RGB, mi.Struct.Type.UInt8, srgb_gamma=False).write(path)


def write_tables(res, out, echo=True):
    """The JSON result and its Markdown table (:func:`tables.write_table`)."""
    from tables import write_table
    title = (f"`sampling`: cosine vs btf ({res['bsdf']} BSDF, {res['film'][0]} x "
             f"{res['film'][1]}, {res['spp']} spp, reference {res['ref_spp']} spp x 2, "
             f"{res['rounds']} rounds, {res['variant']}, 1-minute load "
             f"{res['load_average_1min']:.1f}). MSE ratios btf / cosine to a converged "
             f"reference (its variance subtracted); time per sample btf / cosine (medians of "
             f"interleaved rounds, measured in one run).")
    rows = []
    for r in res["rows"]:
        g = " (glossy)" if r["material"] in GLOSSY else ""
        g += "" if r.get("table_stored", True) or res["bsdf"] != "pwt" else " *"
        mat = r.get("material_equal_spp_ratio")
        share = r.get("material_pixels", 0) / max(r.get("pixels", 1), 1)
        rows.append([f"{r['material']}{g}", r["scene"], f"{r['equal_spp_ratio']:.3f}",
                     "-" if mat is None else f"{mat:.3f} ({100 * share:.0f} %)",
                     f"{r['equal_time_ratio']:.3f} ({r['equal_time_spp']})",
                     f"{r['time_per_sample_ratio']:.2f}"])
    notes = []
    if any(not r.get("table_stored", True) for r in res["rows"]) and res["bsdf"] == "pwt":
        notes.append("\\* the file was encoded without the sampling table (it would have taken "
                     "more than 1 % of the 25 % budget), so the pwt BSDF computed it from its "
                     "decoded views.")
    return write_table(out, res, title, ["material", "scene", "MSE ratio, equal spp",
                                         "on the material's pixels (their share)",
                                         "MSE ratio, equal time (btf spp)", "time per sample"],
                       rows, notes=notes, echo=echo)


def main(argv=None):
    from encoder.synth import MATERIALS
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--materials", nargs="+", default=list(MATERIALS), choices=MATERIALS)
    p.add_argument("--scenes", nargs="+", default=list(SCENES), choices=list(SCENES))
    p.add_argument("--size", type=int, default=32)
    p.add_argument("--spp", type=int, default=16)
    p.add_argument("--ref-spp", type=int, default=512)
    p.add_argument("--rounds", type=int, default=4)
    p.add_argument("--width", type=int, default=96)
    p.add_argument("--height", type=int, default=72)
    p.add_argument("--bsdf", choices=("pwt", "btf"), default="pwt")
    p.add_argument("--variant", default=None)
    p.add_argument("--data", default=os.path.join(ROOT, "bench-data", "sampling"))
    p.add_argument("--out", default=os.path.join(HERE, "results", "sampling.json"))
    a = p.parse_args(argv)
    os.makedirs(a.data, exist_ok=True)
    os.makedirs(os.path.dirname(os.path.abspath(a.out)), exist_ok=True)
    from pwt_mitsuba.variants import ensure_variant
    a.variant = ensure_variant(a.variant)
    rows = []
    for m in a.materials:
        for sn in a.scenes:
            rows.append(measure(a, m, sn))
            r = rows[-1]
            print(f"{m:14s} {sn:8s} equal spp {r['equal_spp_ratio']:.3f}  equal time "
                  f"{r['equal_time_ratio']:.3f}  time/sample {r['time_per_sample_ratio']:.2f}",
                  file=sys.stderr, flush=True)
    res = {"bsdf": a.bsdf, "variant": a.variant, "spp": a.spp, "ref_spp": a.ref_spp,
           "rounds": a.rounds, "film": [a.width, a.height], "size": a.size,
           "load_average_1min": os.getloadavg()[0], "rows": rows}
    write_tables(res, a.out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
