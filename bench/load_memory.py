"""Load time and peak memory of one plugin on one file (run once per process).

    python bench/load_memory.py FILE [--plugin pwt|btf] [--variant llvm_ad_rgb]

Prints the plugin's render-time texture bytes, the load's wall time and the
process's peak resident memory (``ru_maxrss``), which is what a scene with
this material needs at load.
"""

from __future__ import annotations

import argparse
import os
import resource
import sys
import time

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, os.path.dirname(HERE))


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("file")
    p.add_argument("--plugin", choices=("pwt", "btf"), default=None,
                   help="default: pwt for .pwt files, else btf")
    p.add_argument("--variant", default="llvm_ad_rgb")
    a = p.parse_args(argv)
    import mitsuba as mi
    mi.set_variant(a.variant)
    import pwt_mitsuba
    pwt_mitsuba.register()
    plugin = a.plugin or ("pwt" if a.file.endswith(".pwt") else "btf")
    t0 = time.perf_counter()
    b = mi.load_dict({"type": plugin, "filename": a.file})
    dt = time.perf_counter() - t0
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 2 ** 20
    store = f", store {b.store_kind}" if plugin == "btf" else ""   # btf: store auto's choice
    print(f"{os.path.basename(a.file)} ({plugin}{store}): texture bytes {b.texture_bytes()}, "
          f"load {dt:.1f} s, peak RSS {peak:.2f} GiB")


if __name__ == "__main__":
    main()
