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
from encoder.ptm import PTM_KINDS
from encoder.pwt.bases import BASES, BASIS_MODES
from encoder.render_plan import RENDER_BUDGET
from encoder.pwt.options import CODERS, DEFAULT_CODER, DEFAULT_TARGET, TARGETS
from pwt_mitsuba.atomic import check_output_path
from pwt_mitsuba.errors import BTFError
from pwt_mitsuba.formats import open_btf
from pwt_mitsuba.kinds import KINDS
from pwt_mitsuba.sanitize import SanitizedBTF
from pwt_mitsuba.wavelets import WAVELETS


def _parser():
    p = argparse.ArgumentParser(
        prog="pwt-encode",
        description="Compress a BTF into a .pwt file: Polynomial Wavelet Tree (default), "
                    "or the PTM-RGB / PTM-LRGB / per-view PCA baselines.")
    p.add_argument("input", help="any BTF pwt-info reads")
    p.add_argument("-o", "--output", required=True, help="output .pwt (or .ptm with --export-ptm)")
    add_encoding_options(p)
    p.add_argument("--export-ptm", type=int, metavar="VIEW",
                   help="write view VIEW as an HP PTM 1.2 file instead (with --kind ptm-rgb/ptm-lrgb)")
    p.add_argument("--json", action="store_true", help="print the encoder report as JSON")
    p.add_argument("--quiet", action="store_true", help="no progress output")
    g = p.add_mutually_exclusive_group()
    g.add_argument("--scheduler", metavar="ADDRESS",
                   help="--kind pwt: run the stages that read the views (fit, transform, "
                        "rate-model passes, quantisation, LZMA) as tasks of this running "
                        "Dask scheduler (e.g. tcp://host:8786), the rate control here; its "
                        "workers read INPUT at the same path (a shared file system); the "
                        "same bytes as without")
    g.add_argument("--workers", type=int, metavar="N",
                   help="--kind pwt: the same on a local Dask cluster of N worker processes")
    return p


def add_encoding_options(p) -> None:
    """The options that decide what ``pwt-encode`` writes (everything but the input, the
    output, ``--export-ptm`` and how the result is shown); ``pwt-batch encode`` takes the
    same, from here."""
    p.add_argument("--kind", default="pwt", choices=KINDS)
    p.add_argument("--wavelet", default="cdf97", choices=WAVELETS)
    p.add_argument("--depth", type=int, default=None,
                   help="wavelet packet levels (default: subbands of >= 16 x 16, at most 3)")
    p.add_argument("--bits", type=int, default=16,
                   help="integer width of quantised coefficients (limits the finest step)")
    p.add_argument("--coder", default=DEFAULT_CODER, choices=CODERS,
                   help="entropy coder of the coefficients (pwt): lzma (LZMA2 on byte planes) "
                        "or range (per-band Laplace models, range coded); default "
                        f"{DEFAULT_CODER}")
    p.add_argument("--basis", default="auto", choices=BASIS_MODES,
                   help="light basis of each subband: "
                        + ", ".join(cls.label for cls in BASES.values())
                        + ", or per subband the cheapest by rate-distortion (default auto)")
    for cls in BASES.values():                 # each basis's size
        p.add_argument(cls.flag, type=cls.cli_type, default=cls.cli_default, help=cls.cli_help)
    p.add_argument("--max-planes", type=planes_arg, default=None, metavar="N|auto",
                   help="render budget (pwt): at most N coefficient planes per view, one per "
                        "light function and colour channel; the pwt BSDF's lookup cost grows "
                        "with them; 'auto' drops planes while the error grows by at most 1 %% "
                        "(default: no limit)")
    p.add_argument("--render-budget", type=float, default=None, metavar="B",
                   help=f"render budget (pwt): bytes per texel and view the pwt BSDF may hold "
                        f"to render the file (principal planes, every mip level; default "
                        f"{RENDER_BUDGET:g}, PTM-RGB's file is 18, which a tiny file whose "
                        f"smallest store exceeds it passes; a budget given here is a "
                        f"limit); the encoder chooses the smallest rank within 5 %% of the "
                        f"file's error that fits")
    p.add_argument("--components", type=int, default=4,
                   help="PCA components per view (--kind pca)")
    g = p.add_mutually_exclusive_group()
    g.add_argument("--psnr", type=float, help="quality target: PSNR in dB (peak = max value)")
    g.add_argument("--rmse", type=float, help="quality target: RMSE in linear units")
    g.add_argument("--energy", type=float, help="keep this fraction of the energy (0..1)")
    g.add_argument("--size", type=float, help="size budget in bytes")
    g.add_argument("--ratio", type=float,
                   help=f"size budget as a fraction of PTM-RGB bytes (default "
                        f"{DEFAULT_TARGET.value:g})")
    p.add_argument("--sanitize", action="store_true",
                   help="replace NaN / Inf values by 0 and report how many, instead of "
                        "refusing the input")


def encoding_option_names() -> list:
    """The ``argparse`` destinations of :func:`add_encoding_options`, in order."""
    p = argparse.ArgumentParser(add_help=False)
    add_encoding_options(p)
    return [a.dest for a in p._actions]


class OptionError(BTFError):
    """Options that do not parse or cannot go together (no file named); ``pwt-encode``
    exits with status 2 by ``SystemExit``, as for argparse's own errors."""


def _sizes(a) -> dict:
    """Each light basis's size option from the parsed arguments (a bad value:
    :class:`OptionError`)."""
    sizes = {}
    for cls in BASES.values():
        try:
            sizes[cls.option] = cls.from_cli(getattr(a, cls.option))
        except ValueError as e:
            raise OptionError(None, str(e)) from None
    return sizes


def _criteria(a) -> list:
    return [(k, getattr(a, k)) for k in TARGETS if getattr(a, k) is not None]


def check_options(a) -> None:
    """Refuse, with an :class:`OptionError`, encoding options that cannot go together or do
    not parse."""
    crit = _criteria(a)
    if crit and a.kind != "pwt":
        raise OptionError(None, f"--{crit[0][0]} applies to --kind pwt only; {a.kind} has a "
                             f"fixed size")
    if a.kind == "pwt":
        _sizes(a)


def _pwt(btf, a, crit, progress, stages=None) -> dict:
    from encoder.pwt import Target, encode_pwt
    target = Target(*crit[0]) if crit else DEFAULT_TARGET
    sizes = _sizes(a)
    return encode_pwt(btf, a.output, target=target, wavelet=a.wavelet, depth=a.depth,
                      bits=a.bits, basis=a.basis, coder=a.coder, max_planes=a.max_planes, progress=progress,
                      render_budget=a.render_budget, stages=stages, **sizes)


def _pca(btf, a, crit, progress) -> dict:
    from encoder.pca import encode_pca
    return encode_pca(btf, a.output, components=a.components, progress=progress)


def _ptm(btf, a, crit, progress) -> dict:
    from encoder.ptm import encode_ptm
    return encode_ptm(btf, a.output, kind=a.kind, progress=progress)


#: the encoder of every ``--kind`` (:data:`pwt_mitsuba.kinds.KINDS`)
ENCODERS = {"pwt": _pwt, "pca": _pca, **{k: _ptm for k in PTM_KINDS}}


def _summary(a, rep) -> str:
    line = f"wrote {a.output}: {rep['bytes']} bytes ({rep['bytes'] / rep['ptm_rgb_bytes']:.3f} x PTM-RGB)"
    if "psnr" in rep:
        line += f", RMSE {rep['rmse']:.6g}, PSNR {rep['psnr']:.2f} dB"
    if "basis_use" in rep:
        u = rep["basis_use"]
        line += "; subbands: " + ", ".join(f"{u[name]} {cls.count_label}"
                                           for name, cls in BASES.items())
        line += f", {u['pruned']} pruned"
    r = rep.get("render") or {}
    if r.get("store") == "principal":
        line += (f"; render store {r['bytes']} bytes ({r['bytes_per_texel_view']:.2f} B per "
                 f"texel and view, rank {r['rank']}, RMSE ~{r['estimated_rmse_ratio']:.3f} x "
                 f"the file's{'' if r['within_tolerance'] else ', the most the render budget allows'}"
                 f"{'; over the default budget: the smallest store' if r.get('over_default_budget') else ''}"
                 f"; subspace {r.get('rotation_note', 'not stored')})")
    if str(rep.get("sampling_table", "")).startswith("omitted"):
        line += f"; sampling table {rep['sampling_table']}"
    return line


def encode(a, progress: bool, log=None, client=None) -> dict:
    """Encode ``a.input`` into ``a.output`` with the parsed options ``a`` (the one code
    path of ``pwt-encode`` and of every ``pwt-batch encode`` task); returns the report.
    ``log(text)`` receives the sanitiser's report (``--sanitize``).  ``client``: a Dask
    client whose workers run the per-view stages of ``--kind pwt``
    (:class:`encoder.batch.single.DaskStages`; the same bytes)."""
    check_output_path(a.output, inputs=[a.input])
    btf = open_btf(a.input)
    if a.sanitize:
        btf = SanitizedBTF(btf)
    check_options(a)
    if client is not None:
        from encoder.batch.single import DaskStages
        if a.kind != "pwt":
            raise OptionError(None, f"--scheduler / --workers apply to --kind pwt only, not "
                                    f"{a.kind}")
        stages = DaskStages(client, a.input, sanitize=a.sanitize)
        rep = _pwt(btf, a, _criteria(a), progress, stages=stages)
        rep["tasks"] = dict(stages.counts)
    else:
        rep = ENCODERS[a.kind](btf, a, _criteria(a), progress)
    if a.sanitize:
        rep["sanitized_values"] = btf.total_replaced
        if log is not None:
            log(btf.report())
    return rep


def _main(argv):
    from encoder.ptm import export_hp_ptm
    a = _parser().parse_args(argv)
    progress = not a.quiet and sys.stderr.isatty()
    if a.export_ptm is not None:
        if a.scheduler or a.workers is not None:
            fail("--export-ptm writes one view here; it takes no --scheduler / --workers")
        check_output_path(a.output, inputs=[a.input])
        btf = open_btf(a.input)
        if a.sanitize:
            btf = SanitizedBTF(btf)
        kind = a.kind if a.kind in PTM_KINDS else PTM_KINDS[0]
        export_hp_ptm(btf, a.export_ptm, a.output, kind=kind)
        print(f"wrote {a.output} (HP PTM 1.2, {kind}, view {a.export_ptm})")
        if a.sanitize:
            print(btf.report(), file=sys.stderr)
        return 0
    log = (lambda text: print(text, file=sys.stderr, flush=True))
    try:
        if a.scheduler or a.workers is not None:
            rep = _distributed(a, progress, log)
        else:
            rep = encode(a, progress, log=log)
    except OptionError as e:
        fail(str(e))
    if a.json:
        print(json.dumps(rep, indent=2, sort_keys=True))
    else:
        print(_summary(a, rep))
    return 0


def _distributed(a, progress, log) -> dict:
    """:func:`encode` with a Dask client: of ``--scheduler``, or of a local cluster of
    ``--workers`` processes (:func:`encoder.batch.cluster.connect`); the options and the
    output are checked before any connection."""
    if a.workers is not None and a.workers < 1:
        raise OptionError(None, f"--workers must be at least 1, got {a.workers}")
    if a.kind != "pwt":
        raise OptionError(None, f"--scheduler / --workers apply to --kind pwt only, not "
                                f"{a.kind}")
    check_options(a)
    check_output_path(a.output, inputs=[a.input])
    from encoder.batch.cluster import connect, require_distributed
    require_distributed()
    with connect(a.scheduler, workers=a.workers or 1, log=None if a.quiet else log,
                 label="pwt-encode") as client:
        return encode(a, progress, log=log, client=client)


def main(argv=None) -> int:
    return run(_main, argv)


if __name__ == "__main__":
    sys.exit(main())
