"""``pwt-convert INPUT -o OUTPUT``: convert a BTF between formats.

The output format follows OUTPUT's extension (``.rbtf``, ``.zip``, ``.btf``, a
folder name without extension) or ``--format``.  Format options are passed
only when given; a format that does not take an option says so.  An input
holding NaN or Inf is refused (the error names view, light and texel) unless
``--sanitize`` replaces those values by 0 and reports their count.

``--size W[xH]`` makes a real-size test capture from a DFMF input's factors instead
(no SVD, seconds): ``--layout warped`` (the default) resamples its texels along a
smooth non-periodic warp drawn from ``--seed``
(:func:`encoder.synth.warped.warp_dfmf`: no two texels alike, like a real capture),
``--layout tiled`` repeats them (:func:`encoder.synth.tiled.tile_dfmf`: periodic,
which LZMA finds, so it flatters every size figure).
"""

from __future__ import annotations

import argparse
import os
import sys

from encoder.cli.common import run
from pwt_mitsuba.atomic import check_output_path, is_stream_output
from pwt_mitsuba.errors import BTFError
from pwt_mitsuba.formats import open_btf, registry, write_btf
from pwt_mitsuba.progress import Progress
from pwt_mitsuba.sanitize import SanitizedBTF


def _parser():
    names = ", ".join(f.name for f in registry.formats() if f.write)
    p = argparse.ArgumentParser(
        prog="pwt-convert",
        description=f"Convert a BTF to another format (writers: {names}).")
    p.add_argument("input", help="BTF file or folder (any supported format)")
    p.add_argument("-o", "--output", required=True, help="output file or folder")
    p.add_argument("--format", help="output format name (default: from the extension)")
    p.add_argument("--dtype", choices=("float16", "float32"),
                   help="sample type of .rbtf / EXR / DFMF outputs")
    p.add_argument("--components", type=int, help="DFMF: SVD components per channel")
    p.add_argument("--color-model", type=int, help="DFMF: colour model (0 RGB, 1 YUV)")
    p.add_argument("--image-format", choices=("jpg", "png", "exr", "hdr"),
                   help="zip/folder: image type of the members")
    p.add_argument("--quality", type=int, help="zip: JPEG quality (1-100)")
    p.add_argument("--sanitize", action="store_true",
                   help="replace NaN / Inf values by 0 and report how many, instead of "
                        "refusing the input")
    p.add_argument("--size", metavar="W[xH]",
                   help="DFMF input and output: a W x H texel test capture from the input's "
                        "factors (no SVD), laid out by --layout")
    p.add_argument("--layout", choices=("warped", "tiled"),
                   help="with --size: warped (default; resampled along a smooth non-periodic "
                        "warp drawn from --seed) or tiled (the texels repeated)")
    p.add_argument("--seed", type=int, help="with --size --layout warped: the warp (default 0)")
    p.add_argument("-q", "--quiet", action="store_true", help="no progress output")
    return p


def _size(text):
    parts = text.lower().split("x")
    try:
        w, h = (int(parts[0]), int(parts[-1])) if len(parts) in (1, 2) else (0, 0)
    except ValueError:
        w = h = 0
    if w < 1 or h < 1:
        raise BTFError(None, f"--size {text!r}: expected W or WxH, positive integers")
    return w, h


def _resized(a, opts):
    """``--size``: a tiled or warped DFMF of the input's factors."""
    from encoder.synth.tiled import tile_dfmf
    from encoder.synth.warped import warp_dfmf
    w, h = _size(a.size)
    given = [f"--{k.replace('_', '-')}" for k in opts] + (["--sanitize"] if a.sanitize else [])
    if given:
        raise BTFError(None, f"--size copies the input's factors; it takes no {', '.join(given)}")
    layout = a.layout or "warped"
    if layout == "tiled" and a.seed is not None:
        raise BTFError(None, "--seed applies to --layout warped")
    if registry.for_output(a.output, a.format).name != "ubo2014":
        raise BTFError(a.output, "--size writes a DFMF: name a .btf output")
    if registry.detect(a.input).name != "ubo2014":
        raise BTFError(a.input, f"--size takes a DFMF input; convert it first "
                                f"(pwt-convert {a.input} -o X.btf --components K)")
    if layout == "tiled":
        tile_dfmf(a.input, a.output, w, h)
        what = "tiled"
    else:
        seed = 0 if a.seed is None else a.seed
        warp_dfmf(a.input, a.output, w, h, seed=seed)
        what = f"warped, seed {seed}"
    if not a.quiet:
        print(f"wrote {a.output} (ubo2014 DFMF, {w} x {h} texels, {what})")
    return 0


_OPTIONS = {"dtype": "dtype", "components": "components", "color_model": "color_model",
            "image_format": "image_format", "quality": "quality"}


def _main(argv):
    a = _parser().parse_args(argv)
    opts = {k: getattr(a, attr) for attr, k in _OPTIONS.items() if getattr(a, attr) is not None}
    check_output_path(a.output, inputs=[a.input])
    if a.size is not None:
        return _resized(a, opts)
    if a.layout is not None or a.seed is not None:
        raise BTFError(None, "--layout and --seed apply to --size")
    if is_stream_output(a.output) and not a.format and not os.path.splitext(a.output)[1]:
        raise BTFError(a.output, "is a device or FIFO without an extension: name the output "
                                 "format with --format (a folder format cannot be streamed)")
    with open_btf(a.input) as btf:
        fmt = registry.for_output(a.output, a.format)
        prog = Progress(btf.n_views, f"{fmt.name}: views", enabled=not a.quiet)
        src = SanitizedBTF(btf) if a.sanitize else btf
        write_btf(src, a.output, format=a.format, progress=prog.update, **opts)
    if a.sanitize:
        print(src.report(), file=sys.stderr)
    if not a.quiet:
        print(f"wrote {a.output} ({fmt.name})")
    return 0


def main(argv=None):
    sys.exit(run(_main, argv))


if __name__ == "__main__":
    main()
