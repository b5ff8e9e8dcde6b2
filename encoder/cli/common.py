"""What every command-line tool shares: error reporting and exit codes.

``run(main)`` calls ``main()`` and turns a :class:`BTFError` into a one-line
message on stderr with exit status 2, Ctrl-C into status 130 and SIGTERM /
SIGHUP into status 128 + signal number (outputs are written atomically and
their temporaries removed, so nothing partial is left behind).
"""

from __future__ import annotations

import argparse
import sys

from pwt_mitsuba.atomic import Terminated, protect_input, raising_signals
from pwt_mitsuba.errors import BTFError

__all__ = ["run", "fail", "protect_inputs"]


def fail(message: str, code: int = 2):
    print(f"error: {message}", file=sys.stderr)
    raise SystemExit(code)


def protect_inputs(*paths):
    """Register the files a command reads (``None`` skipped): no output may overwrite,
    contain or lie inside them (see :func:`pwt_mitsuba.atomic.check_output_path`)."""
    for p in paths:
        if p:
            protect_input(p)


def run(main, argv=None) -> int:
    try:
        with raising_signals():
            rc = main(argv)
    except BTFError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("\ninterrupted; no partial output was left", file=sys.stderr)
        return 130
    except Terminated as e:
        print(f"\nterminated by {e.signal_name}; no partial output was left", file=sys.stderr)
        return 128 + e.signum
    return int(rc or 0)


def planes_arg(text):
    """argparse type of ``--max-planes``: a positive count or ``auto``."""
    if text == "auto":
        return text
    try:
        return int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number or 'auto', got {text!r}") from None
