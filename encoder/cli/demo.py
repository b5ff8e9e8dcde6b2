"""``pwt-demo [-o DIR]``: the built-in default job (what ``make demo`` runs).

Measures a small synthetic BTF (or reuses it), prints its summary, encodes it
as PWT (25 % of PTM-RGB's bytes) and PTM-RGB, renders the preview scene with
the ground truth and both compressions, and prints the comparison table.
"""

from __future__ import annotations

import argparse
import os
import sys

from encoder.cli.common import run


def _parser():
    p = argparse.ArgumentParser(prog="pwt-demo", description=__doc__.splitlines()[2].strip())
    p.add_argument("-o", "--output", default="demo-out", help="output folder (default demo-out)")
    p.add_argument("--scene", default="preview", choices=("preview", "cloth", "grazing"))
    p.add_argument("--spp", type=int, default=32, help="render samples per pixel (default 32)")
    p.add_argument("--width", type=int, default=320)
    p.add_argument("--height", type=int, default=240)
    p.add_argument("--material", help="built-in material (default leather)")
    p.add_argument("-q", "--quiet", action="store_true")
    return p


def _main(argv):
    from encoder.demo import run_demo
    a = _parser().parse_args(argv)
    settings = {"material": a.material} if a.material else None
    run_demo(a.output, scene=a.scene, spp=a.spp, width=a.width, height=a.height,
             quiet=a.quiet, settings=settings)
    rd = os.path.join(a.output, f"compare-{a.scene}")
    print(open(os.path.join(rd, "report.md")).read())
    print(f"figure: {os.path.join(rd, 'figure.png')}")
    return 0


def main(argv=None):
    sys.exit(run(_main, argv))


if __name__ == "__main__":
    main()
