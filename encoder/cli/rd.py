"""``pwt-rd INPUT -o plot.png``: rate-distortion curves of PWT vs PTM, PCA and DFMF.

Encodes INPUT with PWT (each wavelet, at several budgets), PTM-RGB, PTM-LRGB,
per-view PCA (several K) and UBO2014 DFMF (float16 YUV, at each budget the
largest K that fits it), scores every file like ``pwt-eval`` and draws
PSNR against bytes / PTM-RGB bytes (see :mod:`encoder.rd`).

Examples::

    pwt-rd pebbles.rbtf -o pebbles-rd.png --json pebbles-rd.json --md pebbles-rd.md
    pwt-rd leather.rbtf -o rd.png --ratios 0.1 0.25 0.5 --wavelets cdf97 --components 1 2
"""

from __future__ import annotations

import argparse
import json
import os
import sys

from encoder.cli.common import run
from pwt_mitsuba.atomic import atomic_output, check_output_path, is_stream_output
from pwt_mitsuba.errors import BTFError
from pwt_mitsuba.formats import open_btf
from pwt_mitsuba.wavelets import WAVELETS
from encoder.pwt.options import CODERS, DEFAULT_CODER


def _parser():
    from encoder.rd import DEFAULT_COMPONENTS, DEFAULT_RATIOS, DEFAULT_WAVELETS
    p = argparse.ArgumentParser(
        prog="pwt-rd",
        description="Rate-distortion curves: PWT (each wavelet) vs PTM-RGB, PTM-LRGB, "
                    "per-view PCA and DFMF; x = bytes / PTM-RGB bytes, y = PSNR over all views "
                    "x lights "
                    "x texels x channels.")
    p.add_argument("input", help="any BTF pwt-info reads")
    p.add_argument("-o", "--output", required=True, help="the plot (.png)")
    p.add_argument("--json", metavar="FILE", help="also write the points as JSON")
    p.add_argument("--md", metavar="FILE", help="also write the points as a Markdown table")
    p.add_argument("--ratios", type=float, nargs="+", default=list(DEFAULT_RATIOS),
                   help="PWT budgets as fractions of PTM-RGB bytes "
                        f"(default {' '.join(map(str, DEFAULT_RATIOS))})")
    p.add_argument("--wavelets", nargs="+", default=list(DEFAULT_WAVELETS), choices=WAVELETS,
                   help="PWT wavelets, one curve each (default: all)")
    p.add_argument("--components", type=int, nargs="*", default=list(DEFAULT_COMPONENTS),
                   help="PCA components per view, one point each "
                        f"(default {' '.join(map(str, DEFAULT_COMPONENTS))})")
    p.add_argument("--no-dfmf", action="store_true",
                   help="no DFMF curve (default: at each ratio the float16 YUV DFMF with the "
                        "largest K whose file fits the ratio's budget)")
    p.add_argument("--bases", nargs="+", default=["poly", "auto"], choices=("poly", "pca", "auto"),
                   help="PWT --basis modes, one curve each per wavelet (default: poly auto)")
    p.add_argument("--coders", nargs="+", default=None, choices=CODERS,
                   help="PWT entropy coders (pwt-encode --coder), one curve each per "
                        f"wavelet and basis mode (default: {DEFAULT_CODER})")
    p.add_argument("--pca-components", type=int, default=None,
                   help="PWT principal light functions per view (--bases pca/auto; "
                        "default: scaled with each point's budget, as pwt-encode)")
    p.add_argument("--depth", type=int, help="PWT wavelet packet levels (default: automatic)")
    p.add_argument("--max-degree", type=int, default=6, help="PWT highest polynomial degree")
    p.add_argument("--keep", metavar="DIR", help="keep the encoded files in DIR")
    p.add_argument("--title", help="plot title")
    p.add_argument("-q", "--quiet", action="store_true", help="no per-point lines")
    return p


def _main(argv):
    from encoder.rd import plot_rd, rate_distortion, rd_markdown
    a = _parser().parse_args(argv)
    outs = [o for o in (a.output, a.json, a.md) if o]
    for out in outs:
        check_output_path(out, inputs=[a.input])
    files = [os.path.abspath(o) for o in outs if not is_stream_output(o)]   # /dev/null twice is fine
    if len(set(files)) < len(files):
        raise BTFError(outs[-1], "the plot, --json and --md outputs must be different files")
    btf = open_btf(a.input)
    for out in outs:
        check_output_path(out)                    # against what the input opened
    if a.keep:
        check_output_path(a.keep, inputs=[a.input], directory=True)
    log = None if a.quiet else (lambda s: print(s, file=sys.stderr, flush=True))
    opts = {"max_degree": a.max_degree}
    if a.depth is not None:
        opts["depth"] = a.depth
    if set(a.bases) - {"poly"} and a.pca_components is not None:
        opts["pca_components"] = a.pca_components
    rd = rate_distortion(btf, ratios=a.ratios, wavelets=a.wavelets, components=a.components,
                         bases=a.bases, workdir=a.keep, log=log, dfmf=not a.no_dfmf,
                         coders=a.coders, **opts)
    plot_rd(rd, a.output, title=a.title, inputs=[a.input])
    if a.json:
        with atomic_output(a.json, inputs=[a.input]) as tmp:
            with open(tmp, "w") as f:
                json.dump(rd, f, indent=2, sort_keys=True)
                f.write("\n")
    md = rd_markdown(rd)
    if a.md:
        with atomic_output(a.md, inputs=[a.input]) as tmp:
            with open(tmp, "w") as f:
                f.write(md)
    print(md, end="")
    print(f"wrote {a.output}")
    return 0


def main(argv=None) -> int:
    return run(_main, argv)


if __name__ == "__main__":
    sys.exit(main())
