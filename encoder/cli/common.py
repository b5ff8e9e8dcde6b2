"""What every command-line tool shares: error reporting and exit codes.

``run(main)`` calls ``main()`` and turns a :class:`BTFError` into a one-line
message on stderr with exit status 2, and Ctrl-C into status 130 (outputs are
written atomically, so nothing partial is left behind).
"""

from __future__ import annotations

import argparse
import sys

from pwt_mitsuba.errors import BTFError

__all__ = ["run", "fail"]


def fail(message: str, code: int = 2):
    print(f"error: {message}", file=sys.stderr)
    raise SystemExit(code)


def run(main, argv=None) -> int:
    try:
        rc = main(argv)
    except BTFError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("\ninterrupted; no partial output was left", file=sys.stderr)
        return 130
    return int(rc or 0)


def planes_arg(text):
    """argparse type of ``--max-planes``: a positive count or ``auto``."""
    if text == "auto":
        return text
    try:
        return int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number or 'auto', got {text!r}") from None
