"""The main job: render a scene with the ground-truth BTF and its compressions, and compare.

:func:`compare` encodes what it is not given (PWT at the default budget,
PTM-RGB, and the DFMF row: the input written as a UBO2014 DFMF --
:func:`pwt_mitsuba.formats.ubo2014.write_dfmf`, float16, YUV -- with the largest
K whose file is not larger than the (first) PWT file, :func:`encoder.rd.dfmf_components`),
renders the scene with the ``btf`` BSDF (ground truth, and the DFMF row;
``store`` auto: a UBO2014 file decoded into the raw store when that fits
``store_budget``, from its factors otherwise, so the ground truth is not what
slows the comparison; ``report.json`` names the store of each) and with the
``pwt`` BSDF for every compressed file -- same sampler, seed and spp, so the
renders trace the same paths and their difference is the compression error
(also with the scenes' default ``filter_type`` stochastic: every BSDF makes the
same choices for the same lookup) -- and writes, into the report folder:

* ``<method>.exr`` / ``<method>.png`` renders, ``<method>-error.png`` (absolute
  error, false colour, common scale) and ``<method>-flip.png`` (FLIP map);
* ``figure.png``: GT | PWT | PTM | DFMF | error maps, labelled;
* ``report.json`` and ``report.md``: per method image RMSE, PSNR, SSIM and
  FLIP against GT, BTF-space RMSE / PSNR, file bytes and ratio to PTM-RGB bytes,
  render time as a ratio to GT's (each method's second render, after a
  compile-only warm-up render; measured in the same run).

Example
-------
>>> method_label("pwt", {"kind": "pwt"})
'PWT'
>>> method_label("dfmf", {"kind": "dfmf", "components": [6, 6, 6]})
'DFMF K=6'
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import time

from pwt_mitsuba import compute as C
from pwt_mitsuba.atomic import atomic_output, check_output_path, protect_input
from pwt_mitsuba.errors import BTFError
from pwt_mitsuba.formats import open_btf
from pwt_mitsuba.plugins.options import DEFAULT_FILTER_TYPE

from . import metrics
from .figure import Canvas
from .ptm import ptm_rgb_bytes
from .render import load_scene, render, save_image, tonemap

__all__ = ["compare", "method_label", "write_report"]


def method_label(name: str, info: dict) -> str:
    kind = info.get("kind", name)
    if kind == "pwt" and name.startswith("pwt-"):
        return "PWT " + name[4:]                     # a named PWT variant, e.g. "pwt-poly"
    if kind == "dfmf":
        ks = list(info.get("components") or [])
        return "DFMF K=" + (str(ks[0]) if len(set(ks)) == 1 else ",".join(map(str, ks)))
    return {"btf": "GT", "pwt": "PWT", "ptm-rgb": "PTM-RGB", "ptm-lrgb": "PTM-LRGB",
            "pca": "PCA"}.get(kind, name.upper())


def _log(msg, quiet):
    if not quiet:
        print(msg, flush=True)


def _encode_missing(btf, out_dir, pwt_files, ptm_file, ratio, quiet, max_planes=None):
    from .ptm import encode_ptm
    from .pwt import Target, encode_pwt
    methods = []
    if not pwt_files:
        from .degree import select_max_degree
        p = os.path.join(out_dir, "pwt.pwt")
        degree, table = select_max_degree(btf)
        _log(f"max polynomial degree {degree} (held-out-light RMSE by degree: "
             + ", ".join(f"{d}: {e:.4f}" for d, e in table.items()) + ")", quiet)
        cap = f", at most {max_planes} planes per view" if max_planes else ""
        _log(f"encoding PWT at {ratio:g} x PTM-RGB bytes{cap} -> {p}", quiet)
        encode_pwt(btf, p, target=Target("ratio", ratio), max_degree=degree,
                   max_planes=max_planes, progress=not quiet)
        pwt_files = [p]
    for i, p in enumerate(pwt_files):
        if isinstance(p, (tuple, list)):            # (name, path): a named method
            methods.append((str(p[0]), p[1]))
        else:
            methods.append((f"pwt{i}" if len(pwt_files) > 1 else "pwt", p))
    if ptm_file is None:
        ptm_file = os.path.join(out_dir, "ptm.pwt")
        _log(f"encoding PTM-RGB -> {ptm_file}", quiet)
        encode_ptm(btf, ptm_file, kind="ptm-rgb", progress=not quiet)
    methods.append(("ptm", ptm_file))
    return methods


def compare(btf_path, scene, out_dir, *, pwt_files=(), ptm_file=None, spp: int = 64,
            seed: int = 0, variant: str | None = None, params: dict | None = None,
            ratio: float = 0.25, quiet: bool = False, max_planes: int | None = None,
            dfmf: bool = True, dfmf_file=None) -> dict:
    """Run the comparison (see module doc); returns the report dict.

    ``max_planes`` is passed to ``encode_pwt`` when the PWT file is encoded here
    (the render budget, ``pwt-encode --max-planes``).  ``dfmf=False`` leaves the
    DFMF row out; ``dfmf_file`` is an existing UBO2014 DFMF to use for it instead
    of writing one (its own K and bytes are reported).
    """
    t_all = time.perf_counter()
    btf_path = os.fspath(btf_path)
    out_dir = os.fspath(out_dir)
    if dfmf_file is not None:
        if not dfmf:
            raise BTFError(os.fspath(dfmf_file), "a DFMF file was given with the DFMF row off")
        dfmf_file = os.fspath(dfmf_file)
    inputs = _inputs(btf_path, scene, pwt_files, ptm_file, params) + \
        ([dfmf_file] if dfmf_file else [])
    for p in inputs:
        protect_input(p)
    check_output_path(out_dir, inputs, directory=True)   # not an input, nor around or inside one
    if os.path.lexists(out_dir) and not os.path.isdir(out_dir):
        raise BTFError(out_dir, "exists and is not a folder; choose another report folder")
    created = not os.path.isdir(out_dir)
    if created:
        try:
            os.makedirs(out_dir)
        except OSError as e:
            raise BTFError(out_dir, f"cannot create the report folder: {e.strerror or e}") \
                from None
    try:
        return _compare(btf_path, scene, out_dir, pwt_files, ptm_file, spp, seed, variant,
                        params, ratio, quiet, max_planes, t_all, dfmf, dfmf_file)
    except BaseException:
        if created:                           # a report folder this run made, still empty
            with contextlib.suppress(OSError):
                os.rmdir(out_dir)
        raise


def _inputs(btf_path, scene, pwt_files, ptm_file, params) -> list:
    """Every file a comparison reads: the BTF, the given compressions, the scene and
    the files it names."""
    from .render import scene_inputs
    files = [btf_path]
    for p in pwt_files or ():
        files.append(p[1] if isinstance(p, (tuple, list)) else p)
    if ptm_file is not None:
        files.append(ptm_file)
    if os.path.isfile(os.fspath(scene)):
        files += scene_inputs(scene, params)
    return [os.fspath(f) for f in files if f is not None]


def _open_dfmf(path, ref):
    """An existing DFMF for the DFMF row, checked against the reference."""
    from .evaluate import check_compatible
    f = open_btf(path)
    if getattr(f, "format", None) != "ubo2014-dfmf":
        f.close()
        raise BTFError(path, f"is not a UBO2014 DFMF file (it reads as "
                             f"{getattr(f, 'format', 'another format')}); --dfmf takes a DFMF "
                             f"written by pwt-convert or the Bonn database")
    try:
        check_compatible(ref, f)
        if not ref.light_dirs.same_as(f.light_dirs):
            raise BTFError(path, "light directions differ from the reference's")
    except BTFError:
        f.close()
        raise
    return f


def _dfmf_method(ref, btf_path, out_dir, methods, dfmf_file, quiet):
    """The DFMF row: (path, info dict) or (None, info dict with ``note``) when none fits."""
    from pwt_mitsuba.formats.ubo2014 import dfmf_bytes, write_dfmf
    from pwt_mitsuba.pwtfile import open_pwt
    from .rd import dfmf_components
    pwt_name, pwt_path = next((n, p) for n, p in methods if n != "ptm")
    with open_pwt(pwt_path) as f:
        budget = f.bytes_on_disk
    sizes = (ref.n_views, ref.n_lights, ref.width, ref.height)
    info = {"budget_bytes": budget, "budget_of": pwt_name}
    if dfmf_file is not None:
        f = _open_dfmf(dfmf_file, ref)
        info.update(components=list(f.components), source="given",
                    note=f"the DFMF row is the given file `{os.path.basename(dfmf_file)}` "
                         f"(K = {','.join(map(str, f.components))}); its bytes are not matched "
                         f"to the {budget} bytes of {method_label(pwt_name, {'kind': 'pwt'})}")
        f.close()
        return dfmf_file, info
    k = dfmf_components(budget, *sizes)
    info["components_fit"] = k
    if getattr(ref, "format", None) == "ubo2014-dfmf" and 1 <= max(ref.components) <= k:
        info.update(components=list(ref.components), source="input", lossless=True,
                    note=f"the input is itself a DFMF with K = "
                         f"{','.join(map(str, ref.components))}, not above the K = {k} that "
                         f"fits the {budget} bytes of {method_label(pwt_name, {'kind': 'pwt'})}: "
                         f"the DFMF row is the input file itself (lossless), not a compression")
        _log(f"DFMF row: {info['note']}", quiet)
        return btf_path, info
    if k == 0:
        one = dfmf_bytes(*sizes, 1)
        info["note"] = (f"no DFMF row: even K = 1 takes {one} bytes, more than the {budget} "
                        f"bytes of {method_label(pwt_name, {'kind': 'pwt'})}")
        _log(info["note"], quiet)
        return None, info
    p = os.path.join(out_dir, "dfmf.btf")
    size = dfmf_bytes(*sizes, k)
    nxt = dfmf_bytes(*sizes, k + 1)
    _log(f"writing DFMF K={k} (float16, YUV; {size} bytes <= {budget} bytes of the PWT"
         + (f", K={k + 1} would take {nxt}" if nxt > size else ", the rank bound") + f") -> {p}",
         quiet)
    write_dfmf(ref, p, components=k, dtype="float16", color_model=1,
               progress=False if quiet else None)
    info.update(components=[k, k, k], source="written",
                note=f"DFMF K={k}: the input written by `write_dfmf` (float16, YUV) with the "
                     f"largest K whose file ({size} bytes) is not larger than the {budget} bytes "
                     f"of {method_label(pwt_name, {'kind': 'pwt'})}"
                     + (f" (K={k + 1}: {nxt} bytes)" if nxt > size
                        else f" (K={k} is the rank bound)"))
    return p, info


def _compare(btf_path, scene, out_dir, pwt_files, ptm_file, spp, seed, variant, params, ratio,
             quiet, max_planes, t_all, dfmf=True, dfmf_file=None):
    from .evaluate import evaluate
    ref = open_btf(btf_path)
    if dfmf_file is not None:                 # refuse a wrong file before any encoding
        _open_dfmf(dfmf_file, ref).close()
    ptm_bytes = ptm_rgb_bytes(ref)
    base = dict(params or {})
    notes, dfmf_info = [], {}
    images, info = {}, {}

    def render_method(name, bsdf_type, path):
        _log(f"rendering {name} ({bsdf_type}: {os.path.basename(path)}) at {spp} spp", quiet)
        sc = load_scene(scene, dict(base, btf=path, bsdf_type=bsdf_type), variant)
        render(sc, spp, seed, path=scene)             # warm-up: compiles the kernel
        img, secs = render(sc, spp, seed, path=scene)
        img = metrics.as_compute(img)
        images[name] = img
        save_image(img, os.path.join(out_dir, f"{name}.exr"))
        entry = {"file": path, "bsdf": bsdf_type, "render_seconds": secs}
        if bsdf_type == "btf":                        # which store auto took (raw / factors)
            entry["store"] = next((sh.bsdf().store_kind for sh in sc.shapes()
                                   if hasattr(sh.bsdf(), "store_kind")), None)
        if bsdf_type == "pwt":
            from pwt_mitsuba.pwtfile import open_pwt
            with open_pwt(path) as f:
                entry["kind"] = f.kind.name
                entry["bytes"] = f.bytes_on_disk
                _log(f"  BTF-space error of {name}", quiet)
                ev = evaluate(ref, f)
            entry["btf_rmse"], entry["btf_psnr"] = ev["rmse"], ev["psnr"]
            entry["ratio_to_ptm_rgb"] = entry["bytes"] / ptm_bytes
        elif name == "dfmf":
            entry.update({k: v for k, v in dfmf_info.items() if k != "note"})
            entry["kind"] = "dfmf"
            entry["bytes"] = _bytes(path)
            _log(f"  BTF-space error of {name}", quiet)
            f = open_btf(path)
            try:
                ev = evaluate(ref, f)
            finally:
                f.close()
            entry["btf_rmse"], entry["btf_psnr"] = ev["rmse"], ev["psnr"]
            entry["ratio_to_ptm_rgb"] = entry["bytes"] / ptm_bytes
        else:
            entry["kind"] = "btf"
            entry["bytes"] = _bytes(path)
        info[name] = entry

    # the ground truth first: a mistake in the scene is reported before anything is encoded
    render_method("gt", "btf", btf_path)
    methods = _encode_missing(ref, out_dir, list(pwt_files), ptm_file, ratio, quiet, max_planes)
    runs = [(n, "pwt", p) for n, p in methods]
    if dfmf:
        dfmf_path, dfmf_info = _dfmf_method(ref, btf_path, out_dir, methods, dfmf_file, quiet)
        notes.append(dfmf_info["note"])
        if dfmf_path is not None:
            runs.append(("dfmf", "btf", dfmf_path))
    for name, bsdf_type, path in runs:
        render_method(name, bsdf_type, path)
    gt = images["gt"]
    err_scale = None
    for name in images:
        e = info[name]
        e["label"] = method_label(name, e)
        e["render_time_vs_gt"] = e["render_seconds"] / info["gt"]["render_seconds"]
        e["image_rmse"] = metrics.rmse(gt, images[name])
        e["image_psnr"] = metrics.psnr(gt, images[name])
        e["ssim"] = metrics.ssim(gt, images[name])
        e["flip"], fmap = metrics.flip(gt, images[name])
        if name != "gt":
            _save_display(fmap, os.path.join(out_dir, f"{name}-flip.png"))
            emap, err_scale = metrics.abs_error_map(gt, images[name], err_scale)
            e["error_map_scale"] = err_scale
            _save_display(emap, os.path.join(out_dir, f"{name}-error.png"))
    report = {
        "btf": btf_path, "scene": os.fspath(scene), "spp": spp, "seed": seed,
        "variant": _variant(), "width": gt.shape[1], "height": gt.shape[0],
        "btf_size": [ref.width, ref.height], "n_views": ref.n_views, "n_lights": ref.n_lights,
        "ptm_rgb_bytes": ptm_bytes, "methods": info, "notes": notes,
        "filter_type": base.get("filter_type", DEFAULT_FILTER_TYPE),   # scenes/' default
        "sampling": base.get("sampling", "btf"),
        "seconds_total": time.perf_counter() - t_all,
    }
    write_figure(images, info, os.path.join(out_dir, "figure.png"), err_scale)
    write_report(report, out_dir)
    return report


def _bytes(path):
    from .info import bytes_on_disk
    return bytes_on_disk(path)


def _variant():
    import mitsuba as mi
    return mi.variant()


def _save_display(img, path):
    c = Canvas(img.shape[1], img.shape[0])
    c.paste(img, 0, 0)
    c.save_png(path)


def write_figure(images, info, path, err_scale=None):
    """GT | methods (top row) and their error maps (bottom row), labelled."""
    names = list(images)
    h, w = images["gt"].shape[0], images["gt"].shape[1]
    pad, label_h = 8, 22
    n = len(names)
    c = Canvas(n * w + (n + 1) * pad, 2 * (h + label_h) + 3 * pad, background=(1, 1, 1))
    for k, name in enumerate(names):
        x = pad + k * (w + pad)
        e = info[name]
        c.paste(C.TensorXf(tonemap(images[name]).array, shape=(h, w, 3)), x, pad + label_h)
        if name == "gt":
            title = "GT (BTF)"
        else:
            title = f"{e['label']} {100 * e['ratio_to_ptm_rgb']:.0f}% PTM"
        c.text(x, pad + 4, title, scale=2)
        y2 = 2 * pad + h + label_h
        if name == "gt":
            c.text(x, y2 + 4, "ERROR MAPS:", scale=2)
            c.text(x, y2 + label_h + 4, f"ABS ERR, RED = {err_scale or 0:.3g}", scale=1)
            c.text(x, y2 + label_h + 16, "(LINEAR RADIANCE)", scale=1)
            continue
        emap, _ = metrics.abs_error_map(images["gt"], images[name], err_scale)
        c.paste(emap, x, y2 + label_h)
        c.text(x, y2 + 4, f"RMSE {e['image_rmse']:.4f} FLIP {e['flip']:.3f}", scale=1)
        c.text(x, y2 + 14, f"SSIM {e['ssim']:.4f}", scale=1)
    c.save_png(path)


def _fmt(x, nd=4):
    if x is None:
        return "-"
    if isinstance(x, float) and math.isinf(x):
        return "inf"
    return f"{x:.{nd}f}" if isinstance(x, float) else str(x)


def write_report(report: dict, out_dir) -> None:
    """``report.json`` and ``report.md`` in ``out_dir``."""
    js = json.dumps(report, indent=2, sort_keys=True, default=float)
    with atomic_output(os.path.join(out_dir, "report.json")) as tmp:
        with open(tmp, "w") as f:
            f.write(js + "\n")
    lines = [f"# Comparison: {os.path.basename(report['btf'])} in {os.path.basename(report['scene'])}",
             "",
             f"{report['width']} x {report['height']} pixels, {report['spp']} spp, seed "
             f"{report['seed']}, variant `{report['variant']}`; BTF {report['btf_size'][0]} x "
             f"{report['btf_size'][1]} texels, {report['n_views']} views x {report['n_lights']} "
             f"lights. Errors are against the ground-truth render (`btf` BSDF) with the same "
             f"seed; render time is each method's second render (after a warm-up that compiles "
             f"the kernel), as a ratio to the ground truth's, measured in this run.",
             "",
             "| method | bytes | x PTM-RGB | BTF RMSE | BTF PSNR | image RMSE | image PSNR | SSIM | FLIP | render time vs GT |",
             "|---|---|---|---|---|---|---|---|---|---|"]
    for name, e in report["methods"].items():
        ratio = e.get("ratio_to_ptm_rgb")
        lines.append(
            f"| {e['label']} | {e['bytes']} | {_fmt(ratio, 3)} | {_fmt(e.get('btf_rmse'), 5)} | "
            f"{_fmt(e.get('btf_psnr'), 2)} | {_fmt(e['image_rmse'], 5)} | "
            f"{_fmt(e['image_psnr'], 2)} | {_fmt(e['ssim'], 4)} | {_fmt(e['flip'], 4)} | "
            f"{_fmt(e['render_time_vs_gt'], 2)} |")
    notes = report.get("notes") or []
    if notes:
        lines += [""] + [f"- {n}" for n in notes]
    lines += ["", "![side by side](figure.png)", ""]
    with atomic_output(os.path.join(out_dir, "report.md")) as tmp:
        with open(tmp, "w") as f:
            f.write("\n".join(lines))
