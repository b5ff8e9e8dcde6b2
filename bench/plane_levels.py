"""How much render memory storing each coefficient plane at the resolution its subbands need would save.

    python bench/plane_levels.py FILE.pwt [FILE.pwt ...]

For every view of a PWT file, a coefficient plane (light basis function x
opponent channel) needs full resolution as soon as one subband with a detail
(high-pass) step at the finest level uses it; a plane used only by subbands
that are low-pass at the finest ``j`` levels could be stored at ``1 / 2**j``
of the resolution.  The script prints, per file, the histogram of those
levels over all (view, plane) pairs and the fraction of full-resolution
texels that would remain.  (Storing coarse planes at reduced resolution and
upsampling them bilinearly is only exact for CDF 5/3, whose low-pass
synthesis *is* linear interpolation; the default CDF 9/7 synthesis is not.)
"""

from __future__ import annotations

import collections
import os
import sys

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, os.path.dirname(HERE))


def plane_levels(path):
    """``(histogram {level: count}, fraction of texels that remain, wavelet, depth)``."""
    from pwt_mitsuba import wavelets
    from pwt_mitsuba.pwtfile import open_pwt
    with open_pwt(path) as f:
        if f.kind.name != "pwt":
            raise SystemExit(f"{path}: a {f.kind.name} file has no subbands")
        d, paths = f.kind.depth, wavelets.subband_paths(f.kind.depth)

        def need(p):                      # finest level with a detail step
            return next((j for j, ch in enumerate(p) if ch != "a"), d)
        hist, split, full = collections.Counter(), 0, 0
        for i in range(f.n_views):
            lvl = {}
            for plane, sb in f.kind.stored_bands(i):
                lvl[plane] = min(lvl.get(plane, d), need(paths[sb]))
            for l in lvl.values():
                hist[l] += 1
                split += (f.width * f.height) >> (2 * l)
            full += len(lvl) * f.width * f.height
        return dict(sorted(hist.items())), split / max(full, 1), f.kind.wavelet, d


def main(argv=None):
    files = sys.argv[1:] if argv is None else argv
    if not files:
        raise SystemExit(__doc__)
    import mitsuba as mi
    mi.set_variant("scalar_rgb")
    print("| file | wavelet, depth | (view, plane) pairs by level needed (0 = full) "
          "| texels that remain |")
    print("|---|---|---|---:|")
    for p in files:
        hist, frac, wav, d = plane_levels(p)
        print(f"| {os.path.basename(p)} | {wav}, {d} | {hist} | {frac:.2f} |")


if __name__ == "__main__":
    main()
