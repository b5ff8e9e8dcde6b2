"""``pwt-eval REFERENCE COMPRESSED [--json] [--holdout F]``: score a compressed BTF.

Example
-------
``pwt-eval leather.rbtf leather.pwt --json``
"""

from __future__ import annotations

import argparse
import json
import sys

from encoder.cli.common import run
from pwt_mitsuba.formats import open_btf


def _parser():
    p = argparse.ArgumentParser(
        prog="pwt-eval",
        description="RMSE / PSNR (peak = max reference value) of a compressed BTF against its "
                    "reference, over all views x lights x texels x channels, with a per-view "
                    "table, bytes on disk and compression ratios.")
    p.add_argument("reference")
    p.add_argument("compressed")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.add_argument("--holdout", type=float, metavar="F",
                   help="re-encode the reference without a fraction F of its lights (settings "
                        "of COMPRESSED) and score only those lights")
    return p


def _main(argv):
    from encoder.evaluate import evaluate, holdout_evaluate
    a = _parser().parse_args(argv)
    ref = open_btf(a.reference)
    cmp_ = open_btf(a.compressed)
    if a.holdout is not None:
        if getattr(cmp_, "format", "") != "pwt":
            from pwt_mitsuba.errors import BTFError
            raise BTFError(a.compressed, "--holdout needs a .pwt file (its settings are reused)")
        res = holdout_evaluate(ref, cmp_, a.holdout)
    else:
        res = evaluate(ref, cmp_)
    if a.json:
        print(json.dumps(res, indent=2, sort_keys=True))
        return 0
    print(f"reference   {res['reference']}")
    print(f"compressed  {res['compressed']} ({res['kind']})")
    print(f"RMSE        {res['rmse']:.6g}")
    print(f"PSNR        {res['psnr']:.3f} dB (peak {res['peak']:.6g})")
    if res["bytes"]:
        print(f"bytes       {res['bytes']}  (1:{res['ratio_vs_raw_float16']:.1f} vs raw float16, "
              f"{res['ratio_vs_ptm_rgb']:.3f} x PTM-RGB {res['ptm_rgb_bytes']})")
    if a.holdout is not None:
        print(f"held out    {len(res['held_out_lights'])} lights")
    print("view  theta    phi      RMSE        PSNR")
    for pv in res["per_view"]:
        print(f"{pv['view']:4d} {pv['theta']:6.1f} {pv['phi']:7.1f}  {pv['rmse']:.6g}  {pv['psnr']:8.3f}")
    return 0


def main(argv=None) -> int:
    return run(_main, argv)


if __name__ == "__main__":
    sys.exit(main())
