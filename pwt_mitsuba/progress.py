"""A small progress line with ETA for long work (per-view loops).

Example
-------
>>> p = Progress(3, "views", enabled=False)
>>> for _ in range(3):
...     p.update()
>>> p.done
3
"""

from __future__ import annotations

import sys
import time

__all__ = ["Progress"]


class Progress:
    """Prints ``label  k/n  pct  elapsed  ETA`` to stderr, at most 10 times a second.

    Disabled when ``enabled=False`` or when the environment sets
    ``PWT_QUIET=1``.
    """

    def __init__(self, total: int, label: str = "", *, enabled: bool = True, stream=None):
        import os
        self.total = max(int(total), 0)
        self.label = label
        self.done = 0
        self.stream = stream or sys.stderr
        self.enabled = enabled and os.environ.get("PWT_QUIET", "") != "1"
        self.t0 = time.perf_counter()
        self._last = 0.0

    def update(self, n: int = 1, note: str = ""):
        self.done += n
        if not self.enabled:
            return
        now = time.perf_counter()
        if self.done < self.total and now - self._last < 0.1:
            return
        self._last = now
        el = now - self.t0
        eta = el / self.done * (self.total - self.done) if self.done else float("nan")
        pct = 100.0 * self.done / self.total if self.total else 100.0
        msg = (f"\r{self.label} {self.done}/{self.total} {pct:5.1f}%  "
               f"{el:6.1f}s elapsed  ETA {eta:6.1f}s {note}")
        self.stream.write(msg)
        if self.done >= self.total:
            self.stream.write("\n")
        self.stream.flush()

    def __call__(self, n: int = 1, note: str = ""):
        self.update(n, note)
