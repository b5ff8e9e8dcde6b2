"""``pwt-batch encode|rd|compare INPUT... -o OUTDIR``: a library of captures on a Dask cluster.

Examples
--------
``pwt-batch encode lib/*.btf -o out/ --ratio 0.1``  (a local cluster; every pwt-encode option)
``pwt-batch encode lib/*.btf -o out/ --scheduler tcp://head:8786 --resume``
``pwt-batch rd lib/*.btf -o rd/ --setting quick='--ratios 0.1 0.25 --wavelets cdf97'``
``pwt-batch compare lib/*.btf -o cmp/ --setting spp16='--scene scenes/cloth.xml --spp 16'``

Each ``encode`` output ``OUTDIR/<input name>.pwt`` has the bytes ``pwt-encode INPUT -o X.pwt``
with the same options writes; ``rd`` and ``compare`` run one task per input and setting,
each report in its own folder ``OUTDIR/<input name>-<setting>/``, linked from
``OUTDIR/index.md``.  Every sub-command writes ``OUTDIR/batch.json`` and ``OUTDIR/batch.md``.
"""

from __future__ import annotations

import argparse
import contextlib
import io
import os
import sys

from encoder.cli.common import run
from pwt_mitsuba.errors import BTFError

_SETTING_HELP = ("NAME='OPTIONS': one task per input with these options of pwt-{tool} "
                 "(repeatable; default: one setting 'default' with none); NAME names the "
                 "report folder <input name>-NAME")


def _common(p):
    p.add_argument("inputs", nargs="+", metavar="INPUT", help="BTFs (any format pwt-info reads)")
    p.add_argument("-o", "--output", required=True, metavar="OUTDIR",
                   help="output folder (created if missing; never inside an input)")
    g = p.add_mutually_exclusive_group()
    g.add_argument("--scheduler", metavar="ADDRESS",
                   help="a running Dask scheduler (e.g. tcp://host:8786); its workers must see "
                        "the inputs and OUTDIR at the same paths (a shared file system)")
    g.add_argument("--workers", type=int, metavar="N",
                   help="worker processes of the local cluster (default: one per core, as "
                        "many as the memory holds at the largest task's estimated peak)")
    p.add_argument("--resume", action="store_true",
                   help="keep the outputs whose record verifies (same options, same input "
                        "content, output unchanged); run only the rest")
    p.add_argument("--quiet", action="store_true", help="no per-task lines or progress")


def _parser():
    from encoder.cli.encode import add_encoding_options
    p = argparse.ArgumentParser(prog="pwt-batch", description=__doc__.splitlines()[0]
                                .split(": ", 1)[1])
    sub = p.add_subparsers(dest="command", required=True, metavar="{encode,rd,compare}")
    e = sub.add_parser("encode", help="pwt-encode every input into OUTDIR/<name>.pwt",
                       description="pwt-encode every INPUT into OUTDIR/<input name>.pwt, "
                                   "one task each; every pwt-encode option applies to all.")
    _common(e)
    add_encoding_options(e)
    for tool in ("rd", "compare"):
        s = sub.add_parser(tool, help=f"pwt-{tool} of every input and setting, one report "
                                      f"folder each",
                           description=f"pwt-{tool} of every INPUT with each --setting, one "
                                       f"task and report folder each, and OUTDIR/index.md "
                                       f"linking them.")
        _common(s)
        s.add_argument("--setting", action="append", default=[], metavar="NAME='OPTIONS'",
                       help=_SETTING_HELP.format(tool=tool))
    return p


# -- encode --------------------------------------------------------------------------------
def _describe_encode(job, out) -> str:
    name = os.path.basename(job.output)
    if not out.ok:
        return f"{job.input}: failed: {out.error}"
    r = out.result
    line = f"{name}: {r['bytes']} bytes ({r['ratio_vs_ptm_rgb']:.3f} x PTM-RGB)"
    if r.get("psnr") is not None:
        line += f", PSNR {r['psnr']:.2f} dB"
    return line + f", {r['seconds']:.1f} s on {r['worker']}"


def _encode(a, argv) -> int:
    from encoder.batch.jobs import Job, command_line, input_name, run_batch
    from encoder.batch.report import ENCODE_COLUMNS
    from encoder.batch.tasks import encode_task
    from encoder.cli.encode import check_options, encoding_option_names
    check_options(a)
    options = {k: getattr(a, k) for k in encoding_option_names()}
    jobs = [Job(key=input_name(inp), input=os.path.abspath(inp),
                output=os.path.join(os.path.abspath(a.output), input_name(inp) + ".pwt"),
                tool="encode", options=options, function=encode_task) for inp in a.inputs]
    return run_batch(jobs, a.output, tool="encode", scheduler=a.scheduler, workers=a.workers,
                     resume=a.resume, quiet=a.quiet, describe=_describe_encode,
                     columns=ENCODE_COLUMNS, title="pwt-batch encode",
                     command=command_line("pwt-batch", argv))


# -- rd / compare --------------------------------------------------------------------------
#: per tool: the options a setting may not give (the batch decides them)
_RESERVED = {"rd": ("-o", "--output", "--json", "--md", "--keep"),
             "compare": ("-o", "--output", "--btf")}


def _settings(tool, texts) -> list:
    """``[(name, argv)]`` from ``--setting NAME='OPTIONS'`` (checked with the tool's own
    parser, on a dummy input and output)."""
    import importlib
    import shlex
    from encoder.batch.tasks import tool_argv
    mod = importlib.import_module(f"encoder.cli.{tool}")
    out, seen = [], set()
    for text in texts or ["default="]:
        name, sep, rest = text.partition("=")
        name = name.strip()
        if not sep or not name or any(c in name for c in "/\\") or name.startswith("."):
            raise BTFError(None, f"--setting {text!r}: expected NAME='OPTIONS' with a plain "
                                 f"NAME (it names the report folders)")
        if name in seen:
            raise BTFError(None, f"--setting {name} is given twice")
        seen.add(name)
        try:
            argv = shlex.split(rest)
        except ValueError as e:
            raise BTFError(None, f"--setting {name}: {e}") from None
        bad = [x for x in argv if x.split("=", 1)[0] in _RESERVED[tool]]
        if bad:
            raise BTFError(None, f"--setting {name}: {bad[0].split('=', 1)[0]} is decided by "
                                 f"pwt-batch (the report goes to OUTDIR/<input name>-{name})")
        err = io.StringIO()
        try:
            with contextlib.redirect_stderr(err):
                mod._parser().parse_args(tool_argv(tool, "INPUT", "OUT", argv))
        except SystemExit:
            lines = [x for x in err.getvalue().splitlines() if "error:" in x]
            msg = lines[-1].split("error:", 1)[1].strip() if lines else "bad options"
            raise BTFError(None, f"--setting {name}: pwt-{tool}: {msg}") from None
        out.append((name, argv))
    return out


def _describe_report(job, out) -> str:
    if not out.ok:
        return f"{job.input} [{job.row['setting']}]: failed: {out.error}"
    r = out.result
    return (f"{os.path.basename(job.output)}/: {r['bytes']} bytes of report, "
            f"{r['seconds']:.1f} s on {r['worker']}")


def _write_index(tool):
    def index(outdir, rows):
        from encoder.batch.report import REPORT_COLUMNS, markdown_table
        from pwt_mitsuba.atomic import atomic_output
        main = "rd.md" if tool == "rd" else "report.md"
        shown = [dict(r, report=f"{r['output']}/{main}" if r["status"] != "failed" else "")
                 for r in rows]
        text = f"# pwt-batch {tool}: reports\n\n" + markdown_table(shown, REPORT_COLUMNS)
        with atomic_output(os.path.join(outdir, "index.md"),
                           inputs=[r["input"] for r in rows]) as tmp:
            with open(tmp, "w", encoding="utf-8") as f:
                f.write(text)
    return index


def _reports(a, argv) -> int:
    from encoder.batch import tasks
    from encoder.batch.jobs import Job, command_line, input_name, run_batch
    from encoder.batch.report import REPORT_COLUMNS
    tool = a.command
    settings = _settings(tool, a.setting)
    outdir = os.path.abspath(a.output)
    fn = tasks.rd_task if tool == "rd" else tasks.compare_task
    jobs = []
    for inp in a.inputs:
        for name, argv_s in settings:
            folder = os.path.join(outdir, f"{input_name(inp)}-{name}")
            src = os.path.abspath(inp)
            jobs.append(Job(key=f"{input_name(inp)}-{name}", input=src, output=folder,
                            tool=tool, options={"setting": name, "argv": argv_s},
                            function=fn, row={"setting": name},
                            payload={"argv": argv_s}))
    return run_batch(jobs, a.output, tool=tool, scheduler=a.scheduler, workers=a.workers,
                     resume=a.resume, quiet=a.quiet, describe=_describe_report,
                     columns=REPORT_COLUMNS, title=f"pwt-batch {tool}",
                     command=command_line("pwt-batch", argv), index=_write_index(tool))


def _main(argv):
    argv = list(sys.argv[1:] if argv is None else argv)
    a = _parser().parse_args(argv)
    from encoder.batch.cluster import require_distributed
    require_distributed()
    if a.workers is not None and a.workers < 1:
        raise BTFError(None, f"--workers must be at least 1, got {a.workers}")
    if a.command == "encode":
        return _encode(a, argv)
    return _reports(a, argv)


def main(argv=None) -> int:
    return run(_main, argv)


if __name__ == "__main__":
    sys.exit(main())
