"""One batch: its inputs, outputs and tasks, checked before anything runs, then run.

:func:`run_batch` is what every ``pwt-batch`` sub-command does with its list of
:class:`Job` (one task each):

1. the output folder and every output are checked against every input (no output may be,
   contain or lie inside an input, :func:`pwt_mitsuba.atomic.check_output_path`), two
   jobs may not share an output;
2. each input is opened on the client (a bad one is refused in one line before any task
   runs) and its task's peak memory estimated (:mod:`encoder.batch.memory`);
3. with ``resume``, jobs whose output verifies (:func:`encoder.batch.records.verifies`)
   are skipped;
4. the cluster is sized (local) or checked (``--scheduler``): a task that cannot fit
   any worker is refused in one line;
5. the tasks run (:func:`encoder.batch.cluster.run_tasks`), then ``batch.json`` and
   ``batch.md`` are written.  Interrupted (Ctrl-C, SIGTERM) or with the scheduler lost,
   the finished outputs stay (with their records; ``--resume`` keeps them), the batch
   table is not written and no temporary is left.
"""

from __future__ import annotations

import os
import shlex
import sys
import time
from dataclasses import dataclass, field

from pwt_mitsuba.atomic import check_output_path
from pwt_mitsuba.errors import BTFError
from pwt_mitsuba.limits import available_bytes

from .cluster import connect, default_workers, run_tasks, sweep_temporaries, worker_memory
from .memory import btf_peak_bytes, format_gib
from .records import verifies
from .report import write_reports

__all__ = ["Job", "run_batch", "input_name"]


@dataclass
class Job:
    """One task: ``function(job dict)`` on a worker, writing ``output`` from ``input``."""

    key: str                     # unique, for the table and the task name
    input: str
    output: str
    tool: str                    # "encode", "rd", "compare" (the record's tool)
    options: dict                # what the record compares
    function: object             # an encoder.batch.tasks function
    payload: dict = field(default_factory=dict)   # more of the job dict (argv)
    row: dict = field(default_factory=dict)       # more columns of the table
    estimated_peak: int = 0

    def job(self) -> dict:
        return {"input": self.input, "output": self.output, "options": self.options,
                **self.payload}


def input_name(path) -> str:
    """The name an input's outputs take: its file name without the extension (a
    folder: its name).

    >>> input_name("/data/leather.btf"), input_name("caps/wool/"), input_name("a.b.rbtf")
    ('leather', 'wool', 'a.b')
    """
    base = os.path.basename(os.path.normpath(os.fspath(path)))
    if os.path.isdir(path):
        return base
    stem, _ = os.path.splitext(base)
    return stem or base


def _check_outputs(outdir, jobs, extra=()):
    inputs = sorted({j.input for j in jobs})
    check_output_path(outdir, inputs=inputs, directory=True)
    if os.path.lexists(outdir) and not os.path.isdir(outdir):
        raise BTFError(outdir, "exists and is not a folder; choose another output folder")
    seen = {}
    for j in jobs:
        if j.output in seen:
            raise BTFError(j.input, f"would write the same output {os.path.basename(j.output)} "
                                    f"as {seen[j.output]}; rename one of the inputs")
        seen[j.output] = j.input
    if os.path.isdir(outdir):   # (a new folder cannot hold an input: checked above)
        for out in [*seen, *extra]:
            check_output_path(out, inputs=inputs)


def _open_inputs(jobs):
    """Open every distinct input once (a bad one raises, naming it) and set each job's
    peak estimate."""
    from pwt_mitsuba.formats import open_btf
    est = {}
    for j in jobs:
        if j.input not in est:
            if not os.path.exists(j.input):
                raise BTFError(j.input, "no such file or folder")
            btf = open_btf(j.input)
            est[j.input] = btf_peak_bytes(btf)
            del btf
        j.estimated_peak = est[j.input]


def _fit_local(todo, workers):
    """Workers and each one's memory limit for a local cluster (a task that fits no
    worker: BTFError)."""
    need = max(j.estimated_peak for j in todo)
    avail = available_bytes()
    n = min(workers or default_workers(need, avail), len(todo))   # no idle workers
    if avail is not None and n * need > avail:
        big = max(todo, key=lambda j: j.estimated_peak)
        if n == 1 or need > avail:
            raise BTFError(big.input, f"needs about {format_gib(need)} to encode (estimated "
                                      f"from its size), more than the {format_gib(avail)} "
                                      f"of memory available")
        raise BTFError(big.input, f"{n} workers x {format_gib(need)} (its estimated peak) "
                                  f"need more than the {format_gib(avail)} available; use "
                                  f"--workers {max(1, avail // need)}")
    limit = None if avail is None else max(need, avail // n)
    return n, limit


def _fit_remote(client, todo, scheduler):
    mem = worker_memory(client)
    if not mem:
        raise BTFError(scheduler, "the Dask scheduler has no workers")
    limits = [m for m in mem.values()]
    if all(m is not None for m in limits):
        top = max(limits)
        for j in todo:
            if j.estimated_peak > top:
                raise BTFError(j.input, f"needs about {format_gib(j.estimated_peak)} to "
                                        f"encode, more than any worker's memory limit (at most "
                                        f"{format_gib(top)}); refused before submission")


def _make_folder(outdir) -> None:
    if not os.path.isdir(outdir):
        try:
            os.mkdir(outdir)
        except OSError as e:
            raise BTFError(outdir, f"cannot create the output folder: {e.strerror or e}") \
                from None


def _row(j: Job, outdir, status, result=None, error=None) -> dict:
    r = {"key": j.key, "input": j.input, "output": os.path.relpath(j.output, outdir),
         "status": status, "estimated_peak": j.estimated_peak, **j.row}
    if result:
        r.update(result)
    if error:
        r["error"] = error
    return r


def run_batch(jobs, outdir, *, tool: str, scheduler=None, workers=None, resume=False,
              quiet=False, describe, columns, title, command, index=None) -> int:
    """Run ``jobs`` into ``outdir`` (see the module docstring); returns the exit status
    (0: every task done or verified, 2: some failed).  ``describe(job, outcome)`` is a
    finished task's line; ``index(outdir, rows)``, when given, writes more files at the
    end (the rd / compare index)."""
    if not jobs:
        raise BTFError(None, "no inputs")
    outdir = os.path.abspath(outdir)
    table = [os.path.join(outdir, f) for f in ("batch.json", "batch.md")]
    _check_outputs(outdir, jobs, table)
    _open_inputs(jobs)
    log = None if quiet else (lambda s: print(s, file=sys.stderr, flush=True))
    rows, todo = {}, []
    for j in jobs:
        ok, why = (verifies(j.output, tool=j.tool, options=j.options, input_path=j.input)
                   if resume else (False, "not resuming"))
        if ok:
            rows[j.key] = _row(j, outdir, "verified (kept)")
        else:
            todo.append(j)
    if resume and log is not None:
        log(f"pwt-batch: {len(jobs) - len(todo)} of {len(jobs)} outputs verified and kept, "
            f"{len(todo)} to run")
    n, limit = (None, None) if scheduler or not todo else _fit_local(todo, workers)
    t0 = time.perf_counter()
    cluster_name = "no cluster (nothing to run)"
    if todo:
        try:
            with connect(scheduler, workers=n or 1, memory_limit=limit, log=log) as client:
                cluster_name = (f"scheduler {scheduler}" if scheduler
                                else f"local cluster, {n} worker processes")
                if scheduler:
                    _fit_remote(client, todo, scheduler)
                _make_folder(outdir)
                by_key = {j.key: j for j in todo}
                count = [0]

                def line(key, out):
                    count[0] += 1
                    return f"[{count[0]}/{len(todo)}] " + describe(by_key[key], out)

                outcomes = run_tasks(client, [(j.key, j.function, j.job()) for j in todo],
                                     line, progress=not quiet and sys.stderr.isatty(), log=log,
                                     label=f"pwt-batch {tool}")
        finally:
            sweep_temporaries([j.output for j in todo])
        for j in todo:
            o = outcomes[j.key]
            rows[j.key] = (_row(j, outdir, "done", o.result) if o.ok
                           else _row(j, outdir, "failed", error=o.error))
    _make_folder(outdir)
    ordered = [rows[j.key] for j in jobs]
    doc = {"tool": tool, "command": command, "cluster": cluster_name,
           "seconds": time.perf_counter() - t0, "tasks": ordered}
    write_reports(outdir, doc, columns, inputs=[j.input for j in jobs], title=title)
    if index is not None:
        index(outdir, ordered)
    failed = [r for r in ordered if r["status"] == "failed"]
    if failed:
        print(f"error: {len(failed)} of {len(ordered)} tasks failed "
              f"(see {os.path.join(outdir, 'batch.md')})", file=sys.stderr)
        return 2
    if log is not None:
        log(f"wrote {os.path.join(outdir, 'batch.md')}")
    return 0


def command_line(prog, argv) -> str:
    return " ".join(shlex.quote(x) for x in [prog, *argv])
