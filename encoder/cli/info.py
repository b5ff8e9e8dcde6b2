"""``pwt-info FILE [--json] [--no-range] [--directions] [--bases]``: describe a BTF file.

For ``.pwt`` files of kind ``pwt`` it prints, per view, how many subbands use
polynomials, principal light functions or were pruned; ``--bases`` lists the
basis of every subband and colour channel.
"""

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
    p.add_argument("--bases", action="store_true",
                   help="PWT files: list the light basis of every subband and channel per view")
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
    rs = s.get("render_store")
    if rs is not None and rs["store"] == "principal":
        src = "the file's" if rs["rank_source"] == "file" else "the default; the file names none"
        print(f"render      principal planes, rank {rs['rank']} ({src}): "
              f"{rs['bytes']} bytes, {rs['bytes_per_texel_view']:.2f} B per texel and view "
              f"({rs['mip_levels']} mip levels), {rs['over_file']:.2f} x the file; "
              f"subspace {rs['subspace']}"
              + (f" ({rs['subspace_format']})" if rs.get("subspace_format") else ""))
    elif rs is not None:
        print("render      coefficient planes (half floats; this kind is not linear in them)")
    if s.get("subband_bases"):
        print(f"pwt         {s['wavelet']} depth {s['depth']}, max degree {s['max_degree']}, "
              f"up to {s.get('pca_max', 0)} principal light functions per view "
              f"(format version {s.get('format_version', 1)}, codec "
              f"{s.get('codec', 'lzma2-raw')})")
        rp = s["render_planes"]
        print(f"planes      {rp['planes']} coefficient planes per view (per opponent channel: "
              f"max degree {rp['max_degree']}, principal functions {rp['principal']})")
        print("light basis per view (subband x channel groups): polynomial / principal "
              "functions / pruned; functions stored")
        for vb in s["subband_bases"]:
            c = vb["counts"]
            print(f"  view {vb['view']:4d}  {c['poly']:4d} / {c['pca']:4d} / {c['pruned']:4d}"
                  f"   {vb['functions']:3d}")
            if a.bases:
                for path, b in vb["bases"].items():
                    print(f"      {path:<8} {' '.join(f'{x:<7}' for x in b)}")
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
