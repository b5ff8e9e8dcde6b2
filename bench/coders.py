"""Both entropy coders side by side (issue 29): per material, PWT with ``--coder lzma``
and ``--coder range`` at the same size budget (RMSE at equal bytes), ``--coder range``
at the LZMA file's RMSE (bytes at equal RMSE), and the load time of both files (open
and decode every view), all in one run.

``PYTHONPATH=. python bench/coders.py BTF... [--ratio 0.25] [--json out.json]``
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, os.path.dirname(HERE))

from encoder.pwt import Target, encode_pwt  # noqa: E402
from pwt_mitsuba.formats import open_btf  # noqa: E402


def load_s(path) -> float:
    t = time.perf_counter()
    f = open_btf(path)
    for i in range(f.n_views):
        f.kind.packets(i)
    return time.perf_counter() - t


def main(argv=None):
    p = argparse.ArgumentParser()
    p.add_argument("inputs", nargs="+")
    p.add_argument("--ratio", type=float, default=0.25)
    p.add_argument("--json")
    a = p.parse_args(argv)
    rows = []
    with tempfile.TemporaryDirectory() as d:
        for src in a.inputs:
            btf = open_btf(src)
            name = os.path.basename(src).split(".")[0]
            row = {"input": name, "ratio": a.ratio}
            for coder in ("lzma", "range"):
                out = os.path.join(d, f"{name}-{coder}.pwt")
                t = time.perf_counter()
                r = encode_pwt(btf, out, target=Target("ratio", a.ratio), coder=coder,
                               progress=False)
                row[coder] = {"bytes": r["bytes"], "rmse": r["rmse"],
                              "encode_s": time.perf_counter() - t}
                load_s(out)                                  # warm-up
                row[coder]["load_s"] = min(load_s(out) for _ in range(2))
            out = os.path.join(d, f"{name}-range-q.pwt")
            r = encode_pwt(btf, out, target=Target("rmse", row["lzma"]["rmse"]), coder="range",
                           progress=False)
            row["range_equal_rmse"] = {"bytes": r["bytes"], "rmse": r["rmse"]}
            row["bytes_saved_at_equal_rmse"] = 1 - r["bytes"] / row["lzma"]["bytes"]
            row["rmse_drop_at_equal_bytes"] = 1 - row["range"]["rmse"] / row["lzma"]["rmse"]
            row["load_ratio_range_vs_lzma"] = row["range"]["load_s"] / row["lzma"]["load_s"]
            rows.append(row)
            print(json.dumps(row), flush=True)
    if a.json:
        with open(a.json, "w") as f:
            json.dump({"load_avg": os.getloadavg(), "rows": rows}, f, indent=1)


if __name__ == "__main__":
    main()
