"""Set-up of a local cluster's worker processes (a Dask ``preload``).

Ctrl-C in a terminal reaches the whole process group, worker processes included; the
client (``pwt-batch``) handles it and closes the cluster, so a worker ignores SIGINT
rather than dying with a traceback of its own.
"""

from __future__ import annotations

import signal


def dask_setup(worker=None) -> None:
    try:
        signal.signal(signal.SIGINT, signal.SIG_IGN)
    except ValueError:                  # not the main thread: nothing to do
        pass
