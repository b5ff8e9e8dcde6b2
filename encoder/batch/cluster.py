"""The Dask cluster a batch runs on, and running its tasks there.

* :func:`connect` -- a :class:`distributed.Client` of the scheduler at ``--scheduler
  ADDRESS``, or of a :class:`distributed.LocalCluster` on this machine (worker processes
  with one task each, bound to 127.0.0.1, no dashboard), closed on exit.
* :func:`worker_memory` -- each worker's memory limit, for the fit check before submission.
* :func:`run_tasks` -- submit tasks, report each as it finishes (one line, and an
  overall progress bar with ETA on a terminal), return their outcomes.  A worker that dies
  mid-task (killed, out of memory) is Dask's to handle: the task reruns on another
  worker, up to ``distributed.scheduler.allowed-failures`` times; after that it is one
  failed task.  A lost scheduler is one :class:`~pwt_mitsuba.errors.BTFError`.
* :func:`gather_all` -- the results of futures that must all succeed (the tasks of one
  distributed encode, :mod:`encoder.batch.single`): the first failure or a lost
  scheduler is one :class:`~pwt_mitsuba.errors.BTFError`.

Every output a task writes is atomic (:mod:`pwt_mitsuba.atomic`); a worker killed
mid-write leaves a hidden temporary that :func:`sweep_temporaries` removes when the batch
ends, however it ends.
"""

from __future__ import annotations

import contextlib
import glob
import logging
import os
import sys
import time

from pwt_mitsuba.errors import BTFError
from pwt_mitsuba.progress import Progress

__all__ = ["require_distributed", "default_workers", "local_cluster", "connect", "worker_memory",
           "run_tasks", "gather_all", "check_alive", "Outcome", "sweep_temporaries",
           "LOST_AFTER_S", "CONNECT_TIMEOUT"]

#: seconds without a scheduler connection after which a batch gives up
LOST_AFTER_S = 20.0
#: how long :func:`connect` tries to reach a ``--scheduler``
CONNECT_TIMEOUT = "10s"


def require_distributed():
    """The ``distributed`` module, or a one-line error saying how to install it."""
    try:
        import distributed
    except ImportError:
        raise BTFError(None, "pwt-batch needs Dask distributed: pip install "
                             "'pwt-mitsuba[batch]' (or: pip install distributed)") from None
    return distributed


def default_workers(task_bytes: int, available: int | None, cores: int | None = None) -> int:
    """Workers of a local cluster: one per core, no more than the memory holds at
    ``task_bytes`` each (at least one).

    >>> default_workers(2 << 30, 16 << 30, cores=16), default_workers(2 << 30, 3 << 30, cores=16)
    (8, 1)
    """
    cores = cores or os.cpu_count() or 1
    n = cores
    if available:
        n = min(n, available // max(task_bytes, 1))
    return max(1, int(n))


def local_cluster(workers: int, memory_limit: int | None = None):
    """A :class:`distributed.LocalCluster` of ``workers`` processes, one task each, every
    socket on 127.0.0.1 (the scheduler's HTTP routes too: no dashboard), quiet workers
    that ignore Ctrl-C (:mod:`encoder.batch.worker`)."""
    distributed = require_distributed()
    return distributed.LocalCluster(
        n_workers=workers, threads_per_worker=1, processes=True, host="127.0.0.1",
        dashboard_address=None, memory_limit=memory_limit or "auto",
        scheduler_kwargs={"dashboard": False, "dashboard_address": "127.0.0.1:0"},
        silence_logs=logging.CRITICAL, preload=["encoder.batch.worker"])


@contextlib.contextmanager
def connect(scheduler=None, workers: int = 1, memory_limit: int | None = None,
            log=None, label="pwt-batch"):
    """A :class:`distributed.Client` (see the module docstring); ``log(text)`` gets one
    line naming the cluster, after ``label``."""
    distributed = require_distributed()
    cluster = None
    try:
        if scheduler:
            try:
                client = distributed.Client(scheduler, timeout=CONNECT_TIMEOUT)
            except (OSError, TimeoutError, ValueError) as e:
                why = (str(e).strip().splitlines() or [type(e).__name__])[0]
                raise BTFError(scheduler, f"cannot reach the Dask scheduler: {why}") from None
            what = f"scheduler {scheduler}"
        else:
            cluster = local_cluster(workers, memory_limit)
            client = distributed.Client(cluster)
            what = f"local cluster of {workers} worker process{'es' if workers > 1 else ''}"
        link = getattr(client, "dashboard_link", None) if scheduler else None
        if log is not None:
            log(f"{label}: {what}" + (f", dashboard {link}" if link else ""))
        try:
            yield client
        finally:
            with contextlib.suppress(Exception):
                client.close(timeout=5)
    finally:
        if cluster is not None:
            with contextlib.suppress(Exception):
                cluster.close(timeout=10)


def worker_memory(client) -> dict:
    """``{worker address: memory limit in bytes or None}`` (``None``: no limit)."""
    info = client.scheduler_info(n_workers=-1) if _takes_n_workers(client) \
        else client.scheduler_info()
    return {addr: (w.get("memory_limit") or None) for addr, w in info["workers"].items()}


def _takes_n_workers(client) -> bool:
    import inspect
    try:
        return "n_workers" in inspect.signature(client.scheduler_info).parameters
    except (TypeError, ValueError):
        return False


class Outcome:
    """One task's end: ``result`` (the task's dict) or ``error`` (one line)."""

    def __init__(self, key, result=None, error=None):
        self.key, self.result, self.error = key, result, error

    @property
    def ok(self) -> bool:
        return self.error is None


def _error_line(exc) -> str:
    distributed = require_distributed()
    if isinstance(exc, BTFError):
        return str(exc)
    if isinstance(exc, distributed.KilledWorker):
        return ("its worker died every time it ran it (killed, or out of memory?); "
                "see the workers' logs")
    return f"{type(exc).__name__}: {exc}"


def run_tasks(client, tasks, describe, *, progress: bool, log, label="pwt-batch") -> dict:
    """Run ``tasks`` (``[(key, function, job dict)]``) on ``client``; returns
    ``{key: Outcome}``.  ``describe(key, outcome)`` is the line printed when a task ends
    (through ``log``); ``progress`` draws the overall bar.  Raises :class:`BTFError` when
    the scheduler is lost."""
    distributed = require_distributed()
    futures = {}
    for key, fn, job in tasks:
        futures[client.submit(fn, job, key=f"{label}-{key}-{time.time_ns()}", pure=False)] = key
    bar = Progress(len(futures), label, enabled=progress)
    outcomes, pending, lost_since = {}, set(futures), None
    try:
        while pending:
            try:
                done, pending = distributed.wait(pending, timeout=1.0,
                                                 return_when="FIRST_COMPLETED")
            except (TimeoutError, distributed.TimeoutError):
                done = ()                  # nothing finished within the second
            for fut in done:
                key = futures[fut]
                if fut.status == "finished":
                    out = Outcome(key, result=fut.result())
                elif fut.status == "cancelled":
                    raise _lost(client)
                else:
                    out = Outcome(key, error=_error_line(fut.exception()))
                outcomes[key] = out
                if log is not None:
                    if bar.enabled:
                        bar.stream.write("\r\033[K")
                    log(describe(key, out))
                bar.update()
            lost_since = check_alive(client, lost_since)
    except (OSError, distributed.CancelledError) as e:
        if isinstance(e, BTFError):
            raise
        raise _lost(client) from None
    finally:
        left = [f for f in futures if f.status not in ("finished", "error")]
        if left:
            with contextlib.suppress(Exception):
                client.cancel(left, force=True)
    return outcomes


def check_alive(client, lost_since, what=None):
    """Raise the lost-scheduler error once ``client`` has been disconnected for
    :data:`LOST_AFTER_S` (or is closed); returns the new ``lost_since`` (``None`` while
    connected).  ``what``: the error's text (default: a batch's)."""
    if client.status != "running":
        lost_since = lost_since or time.monotonic()
        if time.monotonic() - lost_since > LOST_AFTER_S or client.status == "closed":
            raise _lost(client, what)
        return lost_since
    return None


def _lost(client, what=None) -> BTFError:
    addr = getattr(getattr(client, "scheduler", None), "address", None)
    return BTFError(addr, what or "lost the Dask scheduler; the finished outputs are kept, "
                                  "rerun with --resume for the rest")


def gather_all(client, futures, *, source=None, lost="lost the Dask scheduler") -> list:
    """Wait for every future of ``futures`` and return their results in order; the first
    that fails raises: a :class:`BTFError` as itself, anything else (a worker that died
    every time it ran the task, ...) as a :class:`BTFError` naming ``source``.  A lost
    scheduler raises one naming the scheduler, with the text ``lost``.  Unfinished
    futures are cancelled when it raises."""
    distributed = require_distributed()
    futures = list(futures)
    pending, lost_since = set(futures), None
    try:
        while pending:
            try:
                done, pending = distributed.wait(pending, timeout=1.0,
                                                 return_when="FIRST_COMPLETED")
            except (TimeoutError, distributed.TimeoutError):
                done = ()
            for fut in done:
                if fut.status == "cancelled":
                    raise _lost(client, lost)
                if fut.status != "finished":
                    exc = fut.exception()
                    if isinstance(exc, BTFError):
                        raise exc
                    raise BTFError(source, _error_line(exc))
            lost_since = check_alive(client, lost_since, lost)
        return client.gather(futures)
    except (OSError, distributed.CancelledError) as e:
        if isinstance(e, BTFError):
            raise
        raise _lost(client, lost) from None
    except BaseException:
        left = [f for f in futures if f.status not in ("finished", "error")]
        if left:
            with contextlib.suppress(Exception):
                client.cancel(left, force=True)
        raise


def sweep_temporaries(outputs) -> None:
    """Remove the hidden temporaries (``.NAME.tmp-*``, see :mod:`pwt_mitsuba.atomic`) that
    a worker killed mid-write left beside ``outputs`` and their records."""
    import shutil
    from .records import RECORD_SUFFIX
    for out in outputs:
        folder, name = os.path.split(os.path.abspath(out))
        for base in (name, name + RECORD_SUFFIX):
            for tmp in glob.glob(os.path.join(glob.escape(folder), f".{glob.escape(base)}.tmp-*")):
                with contextlib.suppress(OSError):
                    if os.path.isdir(tmp) and not os.path.islink(tmp):
                        shutil.rmtree(tmp)
                    else:
                        os.remove(tmp)


def stderr_log(text: str) -> None:
    print(text, file=sys.stderr, flush=True)
