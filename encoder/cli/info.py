"""``pwt-info FILE [--json] [--no-range] [--directions]``: describe a BTF file."""

from __future__ import annotations

import argparse
import json
import sys

from encoder.cli.common import run
from encoder.info import describe


def _parser():
    p = argparse.ArgumentParser(
        prog="pwt-info",
        description="Show format, resolution, direction tables, value range and size of a BTF "
                    "(UBO2003/ATRIUM zip, UBO2014 .btf, image folder, .rbtf, .pwt).")
    p.add_argument("file", help="BTF file or folder")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.add_argument("--no-range", action="store_true",
                   help="skip the value range (it decodes every view)")
    p.add_argument("--directions", action="store_true",
                   help="list the view and light direction tables")
    return p


def _main(argv):
    a = _parser().parse_args(argv)
    s = describe(a.file, with_range=not a.no_range, progress=not a.json and sys.stderr.isatty())
    if a.json:
        print(json.dumps(s, indent=2, sort_keys=True))
        return 0
    print(f"file        {s['path']}")
    print(f"format      {s['format']}")
    print(f"name        {s['name']}")
    print(f"resolution  {s['width']} x {s['height']} texels")
    print(f"directions  {s['n_views']} views x {s['n_lights']} lights")
    print(f"cosine      {'included' if s['cosine_included'] else 'not included'}")
    if s["value_range"] is not None:
        print(f"range       [{s['value_range'][0]:.6g}, {s['value_range'][1]:.6g}] (linear RGB)")
    print(f"bytes       {s['bytes']}")
    for k, v in sorted(s.get("meta", {}).items()):
        if isinstance(v, (str, int, float, bool)):
            print(f"meta.{k:<7} {v}")
    if a.directions:
        for label, key in (("view", "view_dirs"), ("light", "light_dirs")):
            d = s[key]
            print(f"{label} directions (theta, phi in degrees):")
            for i, (t, ph) in enumerate(zip(d["theta"], d["phi"])):
                print(f"  {i:4d}  {t:7.3f}  {ph:8.3f}")
    return 0


def main(argv=None):
    sys.exit(run(_main, argv))


if __name__ == "__main__":
    main()
