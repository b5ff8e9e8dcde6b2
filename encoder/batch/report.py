"""``OUTDIR/batch.json`` and ``OUTDIR/batch.md``: one row per task of a batch.

>>> rows = [{"input": "a.rbtf", "output": "a.pwt", "status": "done", "bytes": 1200,
...          "ratio_vs_ptm_rgb": 0.25, "psnr": 31.2, "rmse": 0.01, "seconds": 2.5,
...          "worker": "tcp://127.0.0.1:1", "peak_rss": 2 ** 30, "estimated_peak": 2 ** 31}]
>>> print(markdown_table(rows, ENCODE_COLUMNS).splitlines()[2])
| a.rbtf | [a.pwt](a.pwt) | done | 1200 | 0.250 | 0.01 | 31.20 | 2.5 | tcp://127.0.0.1:1 | 1.00 / 2.00 |
"""

from __future__ import annotations

import json
import os

from pwt_mitsuba.atomic import atomic_output

__all__ = ["write_reports", "markdown_table", "ENCODE_COLUMNS", "REPORT_COLUMNS"]


def _num(fmt):
    return lambda r, k: "" if r.get(k) is None else format(r[k], fmt)


def _link(r, k):
    rel = r.get(k)
    if not rel:
        return ""
    return f"[{rel}]({rel})"


def _peak(r, k):
    got, est = r.get("peak_rss"), r.get("estimated_peak")
    f = lambda v: "?" if v is None else f"{v / 2 ** 30:.2f}"  # noqa: E731
    return "" if got is None and est is None else f"{f(got)} / {f(est)}"


#: ``(heading, row key, formatter)`` of the encode table
ENCODE_COLUMNS = [
    ("input", "input", lambda r, k: str(r.get(k, ""))),
    ("output", "output", _link),
    ("status", "status", lambda r, k: str(r.get(k, ""))),
    ("bytes", "bytes", _num("d")),
    ("x PTM-RGB", "ratio_vs_ptm_rgb", _num(".3f")),
    ("RMSE", "rmse", _num(".4g")),
    ("PSNR dB", "psnr", _num(".2f")),
    ("seconds", "seconds", _num(".1f")),
    ("worker", "worker", lambda r, k: str(r.get(k) or "")),
    ("peak RSS / estimate GiB", "peak_rss", _peak),
]

#: the columns of an rd / compare index (each report a folder of its own)
REPORT_COLUMNS = [
    ("input", "input", lambda r, k: str(r.get(k, ""))),
    ("setting", "setting", lambda r, k: str(r.get(k, ""))),
    ("report", "report", _link),
    ("status", "status", lambda r, k: str(r.get(k, ""))),
    ("seconds", "seconds", _num(".1f")),
    ("worker", "worker", lambda r, k: str(r.get(k) or "")),
    ("peak RSS / estimate GiB", "peak_rss", _peak),
]


def _cell(text: str) -> str:
    return text.replace("|", "\\|").replace("\n", " ")


def markdown_table(rows, columns) -> str:
    head = "| " + " | ".join(h for h, _, _ in columns) + " |"
    rule = "|" + "|".join("---" for _ in columns) + "|"
    body = ["| " + " | ".join(_cell(f(r, k)) for _, k, f in columns) + " |" for r in rows]
    return "\n".join([head, rule, *body]) + "\n"


def write_reports(outdir, doc: dict, columns, inputs=(), title="pwt-batch",
                  stem="batch") -> tuple:
    """Write ``OUTDIR/<stem>.json`` (``doc``) and ``OUTDIR/<stem>.md`` (a summary line and
    the table of ``doc["tasks"]``), atomically; returns their paths."""
    js, md = os.path.join(outdir, f"{stem}.json"), os.path.join(outdir, f"{stem}.md")
    with atomic_output(js, inputs=inputs) as tmp:
        with open(tmp, "w", encoding="utf-8") as f:
            json.dump(doc, f, indent=2, sort_keys=True)
            f.write("\n")
    counts = {}
    for r in doc["tasks"]:
        counts[r["status"]] = counts.get(r["status"], 0) + 1
    summary = ", ".join(f"{n} {s}" for s, n in sorted(counts.items()))
    text = (f"# {title}\n\n`{doc.get('command', '')}`\n\n{len(doc['tasks'])} tasks: {summary}; "
            f"{doc.get('seconds', 0):.1f} s on {doc.get('cluster', '?')}.\n\n"
            + markdown_table(doc["tasks"], columns))
    errors = [r for r in doc["tasks"] if r.get("error")]
    if errors:
        text += "\nFailed:\n\n" + "".join(f"* {r['input']}: {r['error']}\n" for r in errors)
    with atomic_output(md, inputs=inputs) as tmp:
        with open(tmp, "w", encoding="utf-8") as f:
            f.write(text)
    return js, md
