"""What a finished batch output came from, and whether it still is that.

Each output ``OUTDIR/NAME`` of a batch task gets a record beside it,
``OUTDIR/NAME.record.json`` (written atomically, after the output): the tool and
its options, the input (path, bytes, modification time, SHA-256 of its content) and the
output (bytes, SHA-256).  ``pwt-batch ... --resume`` reruns a task unless its record
:func:`verifies`: the same options, an input of the same content (by size and time, or,
where those changed, by hash) and an output whose bytes hash to the recorded ones.  A
task killed between writing its output and its record leaves an output without one,
which is rerun.

>>> import tempfile, os
>>> d = tempfile.mkdtemp()
>>> src, out = os.path.join(d, "in.bin"), os.path.join(d, "out.bin")
>>> _ = open(src, "wb").write(b"input"); _ = open(out, "wb").write(b"output")
>>> rec = write_record(out, tool="encode", options={"bits": 16}, input_path=src)
>>> verifies(out, tool="encode", options={"bits": 16}, input_path=src)
(True, 'verified')
>>> verifies(out, tool="encode", options={"bits": 12}, input_path=src)
(False, 'made with other options')
"""

from __future__ import annotations

import hashlib
import json
import os

from pwt_mitsuba.atomic import atomic_output

__all__ = ["RECORD_SUFFIX", "record_path", "content_hash", "input_identity", "write_record",
           "read_record", "verifies", "canonical_options"]

#: the record of ``OUTDIR/NAME`` is ``OUTDIR/NAME`` + this
RECORD_SUFFIX = ".record.json"
_CHUNK = 1 << 22


def record_path(output) -> str:
    return os.fspath(output) + RECORD_SUFFIX


def _files(path):
    """The files of an input: itself, or a folder's regular files (sorted, relative)."""
    if not os.path.isdir(path):
        return [(os.path.basename(path), path)]
    out = []
    for root, dirs, files in os.walk(path):
        dirs.sort()
        for f in sorted(files):
            full = os.path.join(root, f)
            out.append((os.path.relpath(full, path), full))
    return out


def content_hash(path) -> str:
    """SHA-256 of a file's bytes, or of a folder's files (names and bytes, sorted; a
    report folder is an output too)."""
    h = hashlib.sha256()
    folder = os.path.isdir(path)
    for rel, full in _files(path):
        if folder:
            h.update(rel.encode("utf-8", "surrogateescape") + b"\0")
        with open(full, "rb") as f:
            while True:
                b = f.read(_CHUNK)
                if not b:
                    break
                h.update(b)
    return h.hexdigest()


def input_identity(path) -> dict:
    """Bytes and latest modification time of an input (a folder: over its files)."""
    size, mtime = 0, 0
    for _, full in _files(path):
        st = os.stat(full)
        size += st.st_size
        mtime = max(mtime, st.st_mtime_ns)
    return {"bytes": size, "mtime_ns": mtime}


def canonical_options(options: dict) -> str:
    """Options as the canonical JSON records compare."""
    return json.dumps(options, sort_keys=True, separators=(",", ":"))


def write_record(output, *, tool: str, options: dict, input_path, extra=None) -> dict:
    """Write the record of the finished ``output`` (see the module docstring); returns it."""
    rec = {
        "tool": tool, "options": json.loads(canonical_options(options)),
        "input": {"path": os.path.abspath(input_path), **input_identity(input_path),
                  "sha256": content_hash(input_path)},
        "output": {"path": os.path.abspath(output), "bytes": input_identity(output)["bytes"],
                   "sha256": content_hash(output)},
        **(extra or {}),
    }
    with atomic_output(record_path(output), inputs=[input_path]) as tmp:
        with open(tmp, "w", encoding="utf-8") as f:
            json.dump(rec, f, indent=2, sort_keys=True)
            f.write("\n")
    return rec


def read_record(output):
    """The record of ``output`` (``None``: none, or unreadable)."""
    try:
        with open(record_path(output), encoding="utf-8") as f:
            rec = json.load(f)
    except (OSError, ValueError):
        return None
    return rec if isinstance(rec, dict) else None


def verifies(output, *, tool: str, options: dict, input_path) -> tuple:
    """``(ok, why)``: whether ``output`` is the finished result of ``tool`` with
    ``options`` on the input at ``input_path`` as it is now."""
    if not os.path.exists(output):
        return False, "missing"
    rec = read_record(output)
    if rec is None:
        return False, "no record"
    try:
        if rec["tool"] != tool or canonical_options(rec["options"]) != canonical_options(options):
            return False, "made with other options"
        if os.path.abspath(input_path) != rec["input"]["path"]:
            return False, "made from another input"
        now = input_identity(input_path)
        if (now["bytes"], now["mtime_ns"]) != (rec["input"]["bytes"], rec["input"]["mtime_ns"]):
            if now["bytes"] != rec["input"]["bytes"] or \
                    content_hash(input_path) != rec["input"]["sha256"]:
                return False, "input changed"
        if input_identity(output)["bytes"] != rec["output"]["bytes"] or \
                content_hash(output) != rec["output"]["sha256"]:
            return False, "output changed"
    except (KeyError, TypeError, OSError):
        return False, "unreadable record"
    return True, "verified"
