"""``pwt-render SCENE.xml [-D key=value ...] [--spp N] [--variant V] [--seed S] [--filter-type T] [--sampling S] -o out.exr``

Like the ``mitsuba`` command, with the ``btf`` and ``pwt`` plugins registered:
writes an EXR and a tone-mapped PNG beside it, and prints the render time.
"""

from __future__ import annotations

import argparse
import sys

from encoder.cli.common import add_debug, apply_debug, run
from encoder.render import (image_paths, load_scene, parse_defines, render, save_image,
                            scene_inputs)
from pwt_mitsuba.plugins.options import DEFAULT_FILTER_TYPE, FILTER_TYPES


def _parser():
    p = argparse.ArgumentParser(prog="pwt-render", description=__doc__.splitlines()[2].strip())
    p.add_argument("scene", help="Mitsuba XML scene")
    p.add_argument("-D", dest="defines", action="append", default=[], metavar="KEY=VALUE",
                   help="scene parameter, e.g. -D btf=cloth.pwt -D bsdf_type=pwt")
    p.add_argument("--spp", type=int, help="samples per pixel (default: the scene's)")
    p.add_argument("--variant", help="Mitsuba variant: any installed "
                   "{scalar,llvm,cuda}[_ad]_{rgb,mono,spectral}[_polarized] (default: "
                   "llvm_ad_rgb if available; mono variants write a 1-channel EXR)")
    p.add_argument("--seed", type=int, default=0, help="sampler seed (default 0)")
    p.add_argument("--filter-type", choices=FILTER_TYPES, default=None,
                   help="the BSDFs' filter_type, passed as the scene parameter filter_type "
                        f"(-D filter_type=...; the scenes in scenes/ and the BSDFs default to "
                        f"{DEFAULT_FILTER_TYPE}, where one eval is an unbiased estimate of the "
                        f"bilinear value; bilinear gives the exact, deterministic value)")
    p.add_argument("--sampling", choices=("cosine", "btf"), default=None,
                   help="the BSDFs' sampling, passed as the scene parameter sampling "
                        "(-D sampling=...; the scenes in scenes/ default to btf)")
    p.add_argument("--exposure", type=float, default=1.0, help="PNG exposure multiplier")
    p.add_argument("-o", "--output", required=True, help="output EXR path")
    add_debug(p)
    return p


def _main(argv):
    a = _parser().parse_args(argv)
    apply_debug(a)
    if a.spp is not None and a.spp <= 0:
        raise SystemExit("pwt-render: --spp must be positive")
    params = parse_defines(a.defines)
    if a.filter_type is not None:
        params["filter_type"] = a.filter_type
    if a.sampling is not None:
        params["sampling"] = a.sampling
    inputs = scene_inputs(a.scene, params)         # the scene and the files it names
    image_paths(a.output, inputs=inputs)           # refused before the render, not after
    scene = load_scene(a.scene, params, a.variant)
    img, secs = render(scene, a.spp, a.seed, path=a.scene)
    paths = save_image(img, a.output, exposure=a.exposure, inputs=inputs)
    print(f"rendered {a.scene} in {secs:.2f} s -> {', '.join(paths)}")
    return 0


def main(argv=None):
    sys.exit(run(_main, argv))


if __name__ == "__main__":
    main()
