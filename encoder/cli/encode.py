"""``pwt-encode INPUT -o OUT.pwt``: compress a BTF (PWT, or the PTM / PCA baselines).

Example
-------
``pwt-encode leather.rbtf -o leather.pwt --wavelet cdf97 --ratio 0.25``
``pwt-encode metal.rbtf -o metal.pwt --basis auto --pca-components 8``
``pwt-encode leather.rbtf -o leather-ptm.pwt --kind ptm-rgb``
``pwt-encode leather.rbtf --export-ptm 0 -o view0.ptm``
``pwt-encode scan.btf -o scan.pwt --sanitize``  (NaN / Inf values become 0, counted)
"""

from __future__ import annotations

import argparse
import json
import sys

from encoder.cli.common import fail, planes_arg, run
from pwt_mitsuba.atomic import check_output_path
from pwt_mitsuba.formats import open_btf
from pwt_mitsuba.sanitize import SanitizedBTF
from pwt_mitsuba.wavelets import WAVELETS


def _parser():
    p = argparse.ArgumentParser(
        prog="pwt-encode",
        description="Compress a BTF into a .pwt file: Polynomial Wavelet Tree (default), "
                    "or the PTM-RGB / PTM-LRGB / per-view PCA baselines.")
    p.add_argument("input", help="any BTF pwt-info reads")
    p.add_argument("-o", "--output", required=True, help="output .pwt (or .ptm with --export-ptm)")
    p.add_argument("--kind", default="pwt", choices=("pwt", "ptm-rgb", "ptm-lrgb", "pca"))
    p.add_argument("--wavelet", default="cdf97", choices=WAVELETS)
    p.add_argument("--depth", type=int, default=None,
                   help="wavelet packet levels (default: subbands of >= 16 x 16, at most 3)")
    p.add_argument("--max-degree", default="auto",
                   help="highest polynomial degree, or 'auto' (default): the degree that best "
                        "predicts held-out lights")
    p.add_argument("--bits", type=int, default=16,
                   help="integer width of quantised coefficients (limits the finest step)")
    p.add_argument("--basis", default="auto", choices=("poly", "pca", "auto"),
                   help="light basis of each subband: polynomials, the view's tabulated "
                        "principal light functions, or the cheaper of the two by "
                        "rate-distortion (default auto)")
    p.add_argument("--pca-components", type=int, default=None,
                   help="most principal light functions a view stores (--basis pca/auto; "
                        "default: round(32 R) in [8, 16] for a budget of R x PTM-RGB, "
                        "16 for quality targets, at most lights / 5 beyond 8)")
    p.add_argument("--max-planes", type=planes_arg, default=None, metavar="N|auto",
                   help="render budget (pwt): at most N coefficient planes per view, one per "
                        "light function and colour channel; the pwt BSDF's lookup cost grows "
                        "with them; 'auto' drops planes while the error grows by at most 1 %% "
                        "(default: no limit)")
    p.add_argument("--components", type=int, default=4,
                   help="PCA components per view (--kind pca)")
    g = p.add_mutually_exclusive_group()
    g.add_argument("--psnr", type=float, help="quality target: PSNR in dB (peak = max value)")
    g.add_argument("--rmse", type=float, help="quality target: RMSE in linear units")
    g.add_argument("--energy", type=float, help="keep this fraction of the energy (0..1)")
    g.add_argument("--size", type=float, help="size budget in bytes")
    g.add_argument("--ratio", type=float,
                   help="size budget as a fraction of PTM-RGB bytes (default 0.25)")
    p.add_argument("--export-ptm", type=int, metavar="VIEW",
                   help="write view VIEW as an HP PTM 1.2 file instead (with --kind ptm-rgb/ptm-lrgb)")
    p.add_argument("--sanitize", action="store_true",
                   help="replace NaN / Inf values by 0 and report how many, instead of "
                        "refusing the input")
    p.add_argument("--json", action="store_true", help="print the encoder report as JSON")
    p.add_argument("--quiet", action="store_true", help="no progress output")
    return p


def _degree(value):
    if value == "auto":
        return "auto"
    try:
        return int(value)
    except ValueError:
        fail(f"--max-degree must be an integer or 'auto', got {value!r}")


def _main(argv):
    from encoder.pca import encode_pca
    from encoder.ptm import encode_ptm, export_hp_ptm
    from encoder.pwt import Target, encode_pwt
    a = _parser().parse_args(argv)
    check_output_path(a.output, inputs=[a.input])
    btf = open_btf(a.input)
    if a.sanitize:
        btf = SanitizedBTF(btf)
    progress = not a.quiet and sys.stderr.isatty()
    crit = [(k, getattr(a, k)) for k in ("psnr", "rmse", "energy", "size", "ratio")
            if getattr(a, k) is not None]
    if a.export_ptm is not None:
        kind = a.kind if a.kind in ("ptm-rgb", "ptm-lrgb") else "ptm-rgb"
        export_hp_ptm(btf, a.export_ptm, a.output, kind=kind)
        print(f"wrote {a.output} (HP PTM 1.2, {kind}, view {a.export_ptm})")
        if a.sanitize:
            print(btf.report(), file=sys.stderr)
        return 0
    if a.kind == "pwt":
        target = Target(*crit[0]) if crit else Target("ratio", 0.25)
        rep = encode_pwt(btf, a.output, target=target, wavelet=a.wavelet, depth=a.depth,
                         max_degree=_degree(a.max_degree), bits=a.bits, basis=a.basis,
                         pca_components=a.pca_components,
                         max_planes=a.max_planes, progress=progress)
    else:
        if crit:
            fail(f"--{crit[0][0]} applies to --kind pwt only; {a.kind} has a fixed size")
        if a.kind == "pca":
            rep = encode_pca(btf, a.output, components=a.components, progress=progress)
        else:
            rep = encode_ptm(btf, a.output, kind=a.kind, progress=progress)
    if a.sanitize:
        rep["sanitized_values"] = btf.total_replaced
        print(btf.report(), file=sys.stderr)
    if a.json:
        print(json.dumps(rep, indent=2, sort_keys=True))
    else:
        line = f"wrote {a.output}: {rep['bytes']} bytes ({rep['bytes'] / rep['ptm_rgb_bytes']:.3f} x PTM-RGB)"
        if "psnr" in rep:
            line += f", RMSE {rep['rmse']:.6g}, PSNR {rep['psnr']:.2f} dB"
        if "basis_use" in rep:
            u = rep["basis_use"]
            line += (f"; subbands: {u['poly']} polynomial, {u['pca']} principal functions, "
                     f"{u['pruned']} pruned")
        if str(rep.get("sampling_table", "")).startswith("omitted"):
            line += f"; sampling table {rep['sampling_table']}"
        print(line)
    return 0


def main(argv=None) -> int:
    return run(_main, argv)


if __name__ == "__main__":
    sys.exit(main())
