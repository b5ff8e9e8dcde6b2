"""Dump or compare what the ``pwt`` BSDF's principal-store load builds (issue 27, goal 4).

    python bench/load_check.py FILE.pwt OUT.npz [--against REF.npz] [--variant llvm_ad_rgb]

Loads ``FILE.pwt`` with the default (principal) store and writes ``OUT.npz``: the byte
store's words (every packet part) and the float table before its half-float rounding.
``--against`` compares with a dump of another checkout (``PWT_ROOT=/path/to/checkout``
imports that checkout's ``pwt_mitsuba``): prints the number of differing bytes, the
largest level difference and the table's largest absolute difference.
"""

from __future__ import annotations

import argparse
import os
import sys

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, os.environ.get("PWT_ROOT", os.path.dirname(HERE)))


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("file")
    ap.add_argument("out")
    ap.add_argument("--against")
    ap.add_argument("--variant", default="llvm_ad_rgb")
    ap.add_argument("--btf", help="ground truth: also the RMSE of the store's lookups "
                                  "against its btf BSDF (bench/render_store.py's lookups)")
    ap.add_argument("--lookups", type=int, default=1 << 18)
    a = ap.parse_args()
    import numpy as np
    import mitsuba as mi
    mi.set_variant(a.variant)
    import pwt_mitsuba
    pwt_mitsuba.register()
    from pwt_mitsuba.plugins import principalstore as PS
    print("pwt_mitsuba from", pwt_mitsuba.__file__)
    got = {}
    half_rows = PS.HalfRows

    def capture(values, rows, n):
        got["table"] = np.asarray(values).astype(np.float32)
        return half_rows(values, rows, n)

    PS.HalfRows = capture
    b = mi.load_dict({"type": "pwt", "filename": a.file})
    store = b.principal.store
    words = [np.asarray(part.data).astype(np.uint32) for part in store.data.parts]
    out = {"table": got["table"], "bytes": np.concatenate(words).view(np.uint8)}
    np.savez(a.out, **out)
    print(f"wrote {a.out}: {out['bytes'].size} bytes, {out['table'].size} table values")
    if a.btf:
        sys.path.insert(0, HERE)
        from render_store import evaluate, lookups, rmse_psnr
        from pwt_mitsuba.formats import open_btf
        with open_btf(a.btf) as f:
            pts = lookups(f, a.lookups)
            gt = evaluate(mi, mi.load_dict({"type": "btf", "filename": a.btf,
                                            "filter_type": "bilinear"}), f, pts)
            vals = evaluate(mi, mi.load_dict({"type": "pwt", "filename": a.file,
                                              "filter_type": "bilinear"}), f, pts)
        rmse, psnr = rmse_psnr(vals, gt, max(gt))
        print(f"RMSE against the ground truth at {len(pts)} lookups: {rmse!r} "
              f"(PSNR {psnr:.4f} dB)")
    if a.against:
        ref = np.load(a.against)
        db = ref["bytes"].astype(np.int32) - out["bytes"].astype(np.int32)
        dt = np.abs(ref["table"].astype(np.float64) - out["table"].astype(np.float64))
        print(f"bytes: {np.count_nonzero(db)} of {db.size} differ (max level difference "
              f"{np.abs(db).max() if db.size else 0}); table: max |diff| {dt.max():.3g} "
              f"(values up to {np.abs(ref['table']).max():.3g}), "
              f"{np.count_nonzero(dt)} of {dt.size} differ")


if __name__ == "__main__":
    main()
