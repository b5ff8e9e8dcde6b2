"""The functions a ``pwt-batch`` task runs on a worker.

Each takes a plain dict (paths and options, never array data: workers read their input
from the shared file system) and returns a plain dict: the tool's report entries the
batch table shows, the seconds, the worker and the peak RSS of the worker process while
the task ran (sampled every 50 ms; it includes what the process held before).  The
output is written atomically by the tool itself, then its record
(:mod:`encoder.batch.records`).  A bad input raises :class:`~pwt_mitsuba.errors.BTFError`,
which reaches the client as itself.
"""

from __future__ import annotations

import argparse
import os
import socket
import threading
import time

__all__ = ["encode_task", "rd_task", "compare_task", "tool_argv", "PeakRSS", "worker_name"]


class PeakRSS:
    """Largest RSS of this process while the ``with`` block runs (``peak``: bytes, or
    ``None`` without psutil)."""

    def __init__(self, interval: float = 0.05):
        self.interval = interval
        self.peak = None
        self._stop = threading.Event()

    def _sample(self, proc):
        while True:
            try:
                self.peak = max(self.peak or 0, proc.memory_info().rss)
            except Exception:                 # noqa: BLE001 -- sampling is best effort
                return
            if self._stop.wait(self.interval):
                return

    def __enter__(self):
        try:
            import psutil
        except ImportError:
            return self
        self._thread = threading.Thread(target=self._sample, args=(psutil.Process(),),
                                        daemon=True, name="pwt-batch-rss")
        self._thread.start()
        return self

    def __exit__(self, *exc):
        self._stop.set()
        t = getattr(self, "_thread", None)
        if t is not None:
            t.join()
        return False


def worker_name() -> str:
    """The Dask worker running this task (its address), or ``host:pid`` outside one."""
    try:
        from distributed import get_worker
        return get_worker().address
    except (ImportError, ValueError):
        return f"{socket.gethostname()}:{os.getpid()}"


def _run(job: dict, body) -> dict:
    t0 = time.perf_counter()
    with PeakRSS() as rss:
        out = body()
    out.update(seconds=time.perf_counter() - t0, worker=worker_name(), peak_rss=rss.peak)
    return out


def encode_task(job: dict) -> dict:
    """``pwt-encode job["input"] -o job["output"]`` with ``job["options"]`` (the
    destinations of :func:`encoder.cli.encode.add_encoding_options`): the same code path
    as the command (:func:`encoder.cli.encode.encode`), so the same bytes."""
    from encoder.cli.encode import encode
    from .records import write_record

    def body():
        a = argparse.Namespace(**job["options"], input=job["input"], output=job["output"],
                               export_ptm=None, json=False, quiet=True)
        rep = encode(a, progress=False)
        write_record(job["output"], tool="encode", options=job["options"],
                     input_path=job["input"])
        out = {"bytes": rep["bytes"], "ptm_rgb_bytes": rep["ptm_rgb_bytes"],
               "ratio_vs_ptm_rgb": rep["bytes"] / rep["ptm_rgb_bytes"]}
        for k in ("rmse", "psnr", "planes", "sanitized_values"):
            if k in rep:
                out[k] = rep[k]
        return out
    return _run(job, body)


def tool_argv(tool: str, inp, folder, argv) -> list:
    """The command line of ``pwt-rd`` / ``pwt-compare`` on ``inp`` with its report in
    ``folder`` (rd: ``rd.png``, ``rd.json``, ``rd.md``; compare: its own report folder)."""
    if tool == "rd":
        return [inp, "-o", os.path.join(folder, "rd.png"), "--json",
                os.path.join(folder, "rd.json"), "--md", os.path.join(folder, "rd.md"),
                "--quiet", *argv]
    return ["--btf", inp, "-o", folder, "--quiet", *argv]


def _call(module: str, argv) -> None:
    """``encoder.cli.<module>.main(argv)`` in this process, its output captured; a failure
    raises its one-line message (what the command printed as ``error: ...``) as a
    BTFError."""
    import contextlib
    import importlib
    import io
    from pwt_mitsuba.errors import BTFError
    m = importlib.import_module(f"encoder.cli.{module}")
    err, out = io.StringIO(), io.StringIO()
    with contextlib.redirect_stderr(err), contextlib.redirect_stdout(out):
        try:
            rc = m.main(argv)
        except SystemExit as e:
            rc = e.code
    if rc:
        lines = [x for x in err.getvalue().splitlines() if x.startswith("error: ")]
        msg = lines[-1][len("error: "):] if lines else f"pwt-{module} exited with status {rc}"
        raise BTFError(None, msg)


def _cli_task(tool: str, job: dict) -> dict:
    """``pwt-<tool>`` of ``job["input"]`` with the setting's options ``job["argv"]``, its
    report in the folder ``job["output"]`` (written whole or not at all), then the
    folder's record."""
    from pwt_mitsuba.atomic import atomic_output
    from pwt_mitsuba.errors import BTFError
    from .records import write_record

    def body():
        folder, inp = job["output"], job["input"]
        # the tool writes into a temporary folder that becomes the report folder when the
        # tool succeeds (pwt-rd writes files; pwt-compare fills its folder as it goes)
        with atomic_output(folder, inputs=[inp], directory=True) as tmp:
            try:
                _call(tool, tool_argv(tool, inp, tmp, job["argv"]))
            except BTFError as e:         # name the report folder, not its temporary
                raise BTFError(None, str(e).replace(tmp, folder)) from None
        write_record(folder, tool=tool, options=job["options"], input_path=inp)
        return {"bytes": _tree_bytes(folder)}
    return _run(job, body)


def _tree_bytes(path) -> int:
    from .records import input_identity
    return input_identity(path)["bytes"]


def rd_task(job: dict) -> dict:
    """``pwt-rd`` of one input and setting into its own report folder."""
    return _cli_task("rd", job)


def compare_task(job: dict) -> dict:
    """``pwt-compare`` of one input and setting into its own report folder."""
    return _cli_task("compare", job)
