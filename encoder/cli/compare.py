"""``pwt-compare --btf INPUT [--pwt FILE ...] [--ptm FILE] [--dfmf FILE | --no-dfmf] [--filter-type T] [--sampling S] --scene SCENE -o DIR``

Encodes what is not given (PWT at the default budget, PTM-RGB, DFMF at the PWT's bytes), renders
the ground truth (``btf``), PWT, PTM and DFMF with the same seed and spp, and writes
renders, error maps, a labelled side-by-side figure, report.md and report.json.
"""

from __future__ import annotations

import argparse
import sys

from encoder.cli.common import add_debug, apply_debug, planes_arg, run
from encoder.compare import compare
from encoder.render import parse_defines
from pwt_mitsuba.plugins.options import DEFAULT_FILTER_TYPE, FILTER_TYPES


def _parser():
    p = argparse.ArgumentParser(prog="pwt-compare", description=__doc__.splitlines()[2].strip())
    p.add_argument("--btf", required=True, help="ground-truth BTF (any readable format)")
    p.add_argument("--pwt", action="append", default=[], help="PWT file(s) to compare")
    p.add_argument("--ptm", help="PTM .pwt file (default: encode PTM-RGB)")
    g = p.add_mutually_exclusive_group()
    g.add_argument("--dfmf", metavar="FILE",
                   help="UBO2014 DFMF file for the DFMF row (default: write the input as a "
                        "float16 YUV DFMF with the largest K whose file fits the PWT's bytes)")
    g.add_argument("--no-dfmf", action="store_true", help="no DFMF row")
    p.add_argument("--scene", required=True, help="Mitsuba scene with $btf and $bsdf_type")
    p.add_argument("--spp", type=int, default=64, help="samples per pixel (default 64)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--variant", help="Mitsuba variant (default llvm_ad_rgb if available)")
    p.add_argument("--ratio", type=float, default=0.25,
                   help="budget of the PWT encoded when --pwt is not given, x PTM-RGB bytes")
    p.add_argument("--max-planes", type=planes_arg, default=None, metavar="N|auto",
                   help="render budget of the PWT encoded when --pwt is not given "
                        "(see pwt-encode --max-planes)")
    p.add_argument("--filter-type", choices=FILTER_TYPES, default=None,
                   help="the BSDFs' filter_type (a scene parameter; default: the scene's, "
                        f"{DEFAULT_FILTER_TYPE} in scenes/ and in the BSDFs); every method "
                        "renders with it, so with stochastic the ground truth and the files "
                        "make the same choices; bilinear renders the exact filtered values")
    p.add_argument("--sampling", choices=("cosine", "btf"), default=None,
                   help="the BSDFs' sampling (a scene parameter; default: the scene's, btf "
                        "in scenes/); with btf the ground truth and the files sample the same "
                        "directions (the files store the table of the raw data)")
    p.add_argument("-D", dest="defines", action="append", default=[], metavar="KEY=VALUE",
                   help="extra scene parameter (e.g. -D width=640)")
    p.add_argument("-o", "--output", required=True, help="report folder")
    p.add_argument("-q", "--quiet", action="store_true")
    add_debug(p)
    return p


def _main(argv):
    a = _parser().parse_args(argv)
    apply_debug(a)
    params = parse_defines(a.defines)
    if a.filter_type is not None:
        params["filter_type"] = a.filter_type
    if a.sampling is not None:
        params["sampling"] = a.sampling
    compare(a.btf, a.scene, a.output, pwt_files=a.pwt, ptm_file=a.ptm, spp=a.spp,
                  seed=a.seed, variant=a.variant, params=params,
                  ratio=a.ratio, quiet=a.quiet, max_planes=a.max_planes,
                  dfmf=not a.no_dfmf, dfmf_file=a.dfmf)
    if not a.quiet:
        print(open(f"{a.output}/report.md").read())
    return 0


def main(argv=None):
    sys.exit(run(_main, argv))


if __name__ == "__main__":
    main()
