"""Load speed of the ``pwt`` BSDF's principal store against reading the ground truth (issue 27, goal 4).

    python bench/load_speed.py PWT=BTF... [--rounds 1] [--coefficients-below 16384]
                               [--variant llvm_ad_rgb] [--out bench/results/load_speed.json]

Per pair (a ``.pwt`` file and its ground truth, any BTF ``open_btf`` reads), each in a
fresh process (:func:`render_store.load_in_process`) and interleaved per round: the
``pwt`` BSDF at its default (principal) store, the ``coefficients`` store (files of at
most ``--coefficients-below`` texels only), and reading every view of the ground truth
(the baseline).  Reports the minimum seconds over ``--rounds``, the ratios principal /
read and principal / coefficients (measured in the same run), and peak RSS.  Writes
``--out`` (JSON) and the Markdown table beside it.
"""

from __future__ import annotations

import argparse
import json
import os
import sys

HERE = os.path.dirname(os.path.abspath(__file__))
if HERE not in sys.path:
    sys.path.insert(0, HERE)

from render_store import load_in_process, log  # noqa: E402


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("pairs", nargs="+", help="PWT=BTF")
    ap.add_argument("--rounds", type=int, default=1)
    ap.add_argument("--coefficients-below", type=int, default=1 << 14)
    ap.add_argument("--variant", default="llvm_ad_rgb")
    ap.add_argument("--out", default=os.path.join(HERE, "results", "load_speed.json"))
    a = ap.parse_args()
    rows = []
    for pair in a.pairs:
        pwt, btf = pair.split("=", 1)
        import mitsuba as mi
        mi.set_variant(a.variant)
        from pwt_mitsuba.pwtfile import open_pwt
        with open_pwt(pwt) as f:
            texels, V, L = f.width * f.height, f.n_views, f.n_lights
            size = f"{f.width}x{f.height}, {V} x {L}"
        specs = {"principal": {"type": "pwt", "filename": pwt},
                 "read": {"type": "_read", "filename": btf}}
        if texels <= a.coefficients_below:
            specs["coefficients"] = {"type": "pwt", "filename": pwt, "store": "coefficients"}
        got = {k: [] for k in specs}
        for r in range(a.rounds):
            for k, spec in specs.items():
                res = load_in_process(spec, a.variant)
                log(f"{os.path.basename(pwt)} round {r}: {k}: {res}")
                got[k].append(res)
        row = {"pwt": pwt, "btf": btf, "size": size}
        for k, res in got.items():
            ok = [x for x in res if "seconds" in x]
            row[k] = {"seconds": min(x["seconds"] for x in ok) if ok else None,
                      "peak_rss_mib": max(x["peak_rss"] for x in ok) / 2**20 if ok else None,
                      "all": res}
        p = row["principal"]["seconds"]
        row["principal_over_read"] = p / row["read"]["seconds"] if p and row["read"]["seconds"] else None
        if "coefficients" in row and row["coefficients"]["seconds"] and p:
            row["principal_over_coefficients"] = p / row["coefficients"]["seconds"]
        rows.append(row)
    os.makedirs(os.path.dirname(a.out), exist_ok=True)
    with open(a.out, "w") as f:
        json.dump({"rounds": a.rounds, "variant": a.variant, "rows": rows}, f, indent=1)
    md = ["| file | size | principal / read | principal / coefficients | principal peak RSS "
          "| read peak RSS |", "|---|---|---|---|---|---|"]
    for r in rows:
        pc = r.get("principal_over_coefficients")
        md.append(f"| {os.path.basename(r['pwt'])} | {r['size']} | "
                  f"{r['principal_over_read']:.2f} | {'' if pc is None else f'{pc:.2f}'} | "
                  f"{r['principal']['peak_rss_mib']:.0f} MiB | {r['read']['peak_rss_mib']:.0f} MiB |")
    with open(os.path.splitext(a.out)[0] + ".md", "w") as f:
        f.write("\n".join(md) + "\n")
    print("\n".join(md))


if __name__ == "__main__":
    main()
