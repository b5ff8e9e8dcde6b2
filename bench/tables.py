"""The result files of the benchmarks: the result as JSON and a Markdown summary beside it.

A benchmark writes its whole result dict to ``--out`` (JSON, indented by 2), the
Markdown summary to the same path with ``.md`` in place of the suffix
(:func:`markdown_path`), and prints the Markdown.  :func:`write_table` does that for
the usual summary, one title paragraph and one table (``bench/scale.py``; the shape of
``bench/render_bench.py``'s too); :func:`write_report` takes any Markdown lines, built
with :func:`table_lines` when there are several tables (``bench/filtering.py``).

Cells are written with ``str()``: format numbers before passing them (``f"{x:.2f}"``).
Import it as the scripts import each other, with ``bench/`` on ``sys.path``
(``from tables import write_table``).

Example
-------
>>> print("\\n".join(table_lines(["size", "seconds"], [[64, "1.5"], ["128^2", 3]])))
| size | seconds |
|---|---|
| 64 | 1.5 |
| 128^2 | 3 |
>>> markdown_path("bench/results/scale.json")
'bench/results/scale.md'
"""

from __future__ import annotations

import json
import os

__all__ = ["table_lines", "markdown_path", "write_report", "write_table"]


def table_lines(columns, rows) -> list:
    """The lines of a Markdown table: the header of ``columns``, the ``|---|`` rule, and one
    line per row of ``rows`` (each a sequence of as many cells, written with ``str()``)."""
    def line(cells):
        return "| " + " | ".join(str(c) for c in cells) + " |"
    return [line(columns), "|" + "---|" * len(columns)] + [line(r) for r in rows]


def markdown_path(out) -> str:
    """Where the Markdown beside the JSON result ``out`` goes: ``out`` with ``.md`` in place
    of its suffix."""
    return os.path.splitext(os.fspath(out))[0] + ".md"


def write_report(out, result, lines, *, echo: bool = True) -> str:
    """Write ``result`` as JSON to ``out`` (``indent=2``, its folder made if missing) and
    ``lines`` (Markdown, joined by newlines, one after the last) to :func:`markdown_path`;
    print the Markdown unless ``echo`` is false.  Returns the Markdown's path."""
    out = os.fspath(out)
    os.makedirs(os.path.dirname(os.path.abspath(out)), exist_ok=True)
    with open(out, "w") as f:
        json.dump(result, f, indent=2)
    md = markdown_path(out)
    with open(md, "w") as f:
        f.write("\n".join(lines) + "\n")
    if echo:
        print("\n".join(lines))
    return md


def write_table(out, result, title: str, columns, rows, notes=(), *, echo: bool = True) -> str:
    """:func:`write_report` of the Markdown ``title``, a blank line, the table of ``columns``
    and ``rows`` (:func:`table_lines`), and each of ``notes`` after a blank line.  Returns
    the Markdown's path."""
    lines = [title, ""] + table_lines(columns, rows)
    for n in notes:
        lines += ["", n]
    return write_report(out, result, lines, echo=echo)
