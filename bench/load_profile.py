"""Stage times of the ``pwt`` BSDF's principal-store load (issue 27, goal 4).

    python bench/load_profile.py FILE.pwt [--chunks N] [--variant llvm_ad_rgb] [--cprofile]

Loads ``FILE.pwt`` with the default (principal) store, the stages of
:func:`pwt_mitsuba.plugins.principalstore.build` wrapped in timers that wait for the
device after each stage (``dr.sync_thread``), so each stage's time includes its kernels;
``--chunks N`` builds only the first ``N`` chunks of views (the store is then partial
and not usable).  Prints seconds per stage and in all; ``--cprofile`` also prints the
top host functions by cumulative time.
"""

from __future__ import annotations

import argparse
import os
import sys
import time

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(HERE)
if ROOT not in sys.path:
    sys.path.insert(0, ROOT)


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("file")
    ap.add_argument("--chunks", type=int, default=0)
    ap.add_argument("--variant", default="llvm_ad_rgb")
    ap.add_argument("--cprofile", action="store_true")
    a = ap.parse_args()
    import drjit as dr
    import mitsuba as mi
    mi.set_variant(a.variant)
    import pwt_mitsuba
    pwt_mitsuba.register()
    from pwt_mitsuba import principal as PR
    from pwt_mitsuba.plugins import principalstore as PS
    from pwt_mitsuba.plugins import bytestore as BS

    times = {}

    def timed(name, fn):
        def wrapper(*args, **kw):
            dr.sync_thread()
            t0 = time.perf_counter()
            out = fn(*args, **kw)
            dr.sync_thread()
            times[name] = times.get(name, 0.0) + time.perf_counter() - t0
            return out
        return wrapper

    stages = [(PR, n) for n in ("read_chunk", "solve_gram", "rotation", "synthesise", "packet_planes", "planes", "quantise",
                                "table_rows", "quantise_views", "table_rows_views")
              if hasattr(PR, n)]
    stages += [(PS, n) for n in ("mip_chain",) if hasattr(PS, n)]
    for mod, n in stages:
        setattr(mod, n, timed(n, getattr(mod, n)))
    from pwt_mitsuba.kinds.pwt import PWTKind
    for cls, n in ((PWTKind, "payload"), (PWTKind, "bands"), (PWTKind, "quantised"), (PWTKind, "light_factors"), (PR.Chunk, "principal_planes"),
                   (PR.Chunk, "solve"), (PR.Chunk, "moments"), (PR.Chunk, "nonzero_planes"),
                   (BS.ByteStore, "write_tile"), (BS.ByteStore, "write_tiles")):
        if hasattr(cls, n):
            setattr(cls, n, timed(n, getattr(cls, n)))
    if a.chunks:
        build = PS.build

        class First:
            """The file, its first ``--chunks`` chunks of views alone."""

            def __init__(self, f, n):
                self._f, self.n_views = f, n

            def __getattr__(self, name):
                return getattr(self._f, name)

        def first_chunks(f, plane_ids, *args, **kw):
            per = PR.chunks_of(f.n_views, len(plane_ids) * f.height * f.width * 4)[0][1]
            return build(First(f, min(f.n_views, a.chunks * per)), plane_ids, *args, **kw)
        PS.build = first_chunks
        import pwt_mitsuba.plugins.pwt_bsdf as PB
        PB.build_principal = first_chunks
    prof = None
    if a.cprofile:
        import cProfile
        prof = cProfile.Profile()
        prof.enable()
    t0 = time.perf_counter()
    try:
        mi.load_dict({"type": "pwt", "filename": a.file})
    except Exception as e:                      # a partial store cannot finish the load
        print(f"(load stopped: {type(e).__name__}: {str(e)[-300:]})")
    total = time.perf_counter() - t0
    if prof is not None:
        prof.disable()
    for n, t in sorted(times.items(), key=lambda x: -x[1]):
        print(f"{n:18s} {t:8.2f} s  {100 * t / total:5.1f} %")
    print(f"{'total':18s} {total:8.2f} s")
    with open("/proc/self/status") as f:
        print([line.strip() for line in f if line.startswith("VmHWM")][0])
    if prof is not None:
        import pstats
        pstats.Stats(prof).sort_stats("cumulative").print_stats(40)


if __name__ == "__main__":
    main()
