"""Mitsuba's scene-loading and rendering errors as one line a user can act on.

Mitsuba reports a mistake in a scene as a chain of parser messages, and when one
of our plugins refuses its input, the whole Python traceback it embeds.  The
user needs the place (file, line, column, plugin) and the root cause:

>>> msg = ('[parser.cpp:1718] At /s/scene.xml (line 3, col 46): failed to instantiate '
...        'bsdf plugin of type "pwt": Traceback (most recent call last):\\n'
...        '  File "pwt_bsdf.py", line 186, in __init__\\n'
...        'BTFError: materials/x.pwt: is not a regular file')
>>> one_line("/s/scene.xml", msg)
'/s/scene.xml (line 3, col 46, bsdf "pwt"): materials/x.pwt: is not a regular file'
>>> one_line("/s/scene.xml", '[parser.cpp:451] Error while loading /s/scene.xml (line 6, '
...          'col 6): while processing <include>:\\n[parser.cpp:451] Error while loading '
...          '/s/scene.xml (line 6, col 6): included file "inc.xml" not found')
'/s/scene.xml (line 6, col 6): included file "inc.xml" not found'
>>> one_line("/s/scene.xml", "[parser.cpp:111] Found unused parameters:\\n  - $bft=a.pwt")
'/s/scene.xml: -D bft=a.pwt: the scene has no parameter $bft'
"""

from __future__ import annotations

import os
import re

__all__ = ["one_line", "DEBUG_ENV"]

#: environment variable that makes the command-line tools print full tracebacks
DEBUG_ENV = "PWT_DEBUG"

_TAG = re.compile(r"^\s*\[[\w.:+-]+\]\s*")                  # "[parser.cpp:451] "
_AT = re.compile(r"(?:At|Error while loading|While loading) (?P<file>.+?) "
                 r"\(line (?P<line>\d+), col (?P<col>\d+)\): (?P<rest>.*)", re.S)
_PLUGIN = re.compile(r'failed to instantiate (?P<kind>\w+) plugin of type "(?P<type>[^"]*)": '
                     r"(?P<rest>.*)", re.S)
_PARSE = re.compile(r'Parsing of XML file "(?P<file>.+?)" failed: (?P<msg>.*?)'
                    r"\s*\(line (?P<line>\d+), col (?P<col>\d+)\)\s*$", re.S)
_UNUSED = re.compile(r"Found unused parameters?:\s*(?P<items>.*)", re.S)
_TRACEBACK = "Traceback (most recent call last):"


def _python_error(text: str) -> str:
    """The exception line that ends an embedded Python traceback.  A BTFError's type is
    dropped (its message names the file and the problem); any other exception is a bug of
    ours, and says how to see the traceback."""
    lines = [ln for ln in text.splitlines() if ln.strip()]
    body = []
    for ln in reversed(lines):          # the exception may span lines; frames are indented
        if ln.startswith(" ") or ln.startswith(_TRACEBACK):
            break
        body.insert(0, ln.strip())
    msg = " ".join(body) or lines[-1].strip()
    for prefix in ("BTFError: ", "pwt_mitsuba.errors.BTFError: "):
        if msg.startswith(prefix):
            return msg[len(prefix):]
    return f"{msg} (an internal error: --debug shows the traceback)"


def _flatten(text: str) -> str:
    """A multi-line message as one line: ``"a:\\n  - b\\n  - c"`` -> ``"a: b; c"``."""
    lines = [_TAG.sub("", ln).strip() for ln in text.splitlines()]
    lines = [ln[2:] if ln.startswith("- ") else ln for ln in lines if ln]
    if not lines:
        return ""
    head, items = lines[0], lines[1:]
    return head + (" " + "; ".join(items) if items else "")


def _place(scene: str, file: str | None, line=None, col=None, kind=None, ptype=None) -> str:
    parts = []
    if file and os.path.abspath(file) != os.path.abspath(scene):
        parts.append(f"in {file}")
    if line is not None:
        parts.append(f"line {line}, col {col}")
    if kind:
        parts.append(f'{kind} "{ptype}"')
    return f"{scene} ({', '.join(parts)})" if parts else scene


def one_line(scene, message: str, when: str = "") -> str:
    """``scene (place): root cause`` from Mitsuba's error ``message`` about ``scene``.

    The place is the innermost ``file (line, col)`` Mitsuba names (an included file
    is named as ``in FILE``) and the plugin being built; the root cause is the
    innermost message, or the exception line of an embedded Python traceback;
    ``when`` (e.g. ``"cannot render: "``) goes before it.
    """
    scene = os.fspath(scene)
    text = _TAG.sub("", str(message).strip())
    file = line = col = kind = ptype = None
    while True:                                  # the chain, outermost first
        m = _AT.match(text)
        if not m:
            break
        file, line, col, text = m["file"], m["line"], m["col"], m["rest"].strip()
        p = _PLUGIN.match(text)
        if p:
            kind, ptype, text = p["kind"], p["type"], p["rest"].strip()
        nested = re.search(r"\n\s*\[[\w.:+-]+\]\s*", text)
        if text.startswith("while processing") and nested:
            text = text[nested.end():]           # the include's own message
        text = _TAG.sub("", text)
    m = _PARSE.match(text)
    if m:
        return (f"{_place(scene, m['file'], m['line'], m['col'])}: "
                f"{when}XML syntax error: {_flatten(m['msg'])}")
    m = _UNUSED.match(text)
    if m:
        items = [ln.strip().lstrip("-").strip() for ln in m["items"].splitlines() if ln.strip()]
        shown = ", ".join(f"-D {it.lstrip('$')}" for it in items)
        names = ", ".join("$" + it.lstrip("$").split("=", 1)[0] for it in items)
        have = "parameter" if len(items) == 1 else "parameters"
        return (f"{_place(scene, file, line, col, kind, ptype)}: {when}{shown}: the scene has "
                f"no {have} {names}")
    if _TRACEBACK in text:
        cause = _python_error(text)
    else:
        cause = _flatten(text)
    return f"{_place(scene, file, line, col, kind, ptype)}: {when}{cause or 'unknown error'}"


def debug_enabled() -> bool:
    """Whether full tracebacks were asked for (``--debug`` or ``PWT_DEBUG=1``)."""
    return os.environ.get(DEBUG_ENV, "") not in ("", "0")
