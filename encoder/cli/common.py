"""What every command-line tool shares: error reporting and exit codes.

``run(main)`` calls ``main()`` and turns a :class:`BTFError` into a one-line
message on stderr with exit status 2 (preceded by its full text and traceback, where it
has one, with ``--debug`` or ``PWT_DEBUG=1``), Ctrl-C into status 130 and SIGTERM /
SIGHUP into status 128 + signal number (outputs are written atomically and
their temporaries removed, so nothing partial is left behind).
"""

from __future__ import annotations

import argparse
import os
import sys

from pwt_mitsuba.atomic import Terminated, protect_input, raising_signals
from pwt_mitsuba.errors import BTFError

from encoder.scene_errors import DEBUG_ENV, debug_enabled

__all__ = ["run", "fail", "protect_inputs", "add_debug", "apply_debug"]


def add_debug(parser) -> None:
    """The ``--debug`` option: print the full error text (Mitsuba's message, the Python
    traceback a plugin raised) before the one-line message; ``PWT_DEBUG=1`` does the same."""
    parser.add_argument("--debug", action="store_true",
                        help=f"on an error, print its full text and traceback too "
                             f"(or set {DEBUG_ENV}=1)")


def apply_debug(args) -> None:
    if getattr(args, "debug", False):
        os.environ[DEBUG_ENV] = "1"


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
        detail = getattr(e, "detail", None)
        if detail and debug_enabled():
            print(detail, file=sys.stderr, end="" if detail.endswith("\n") else "\n")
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
