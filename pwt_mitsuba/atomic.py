"""Safe output files: write to a temporary name, then rename.

An interrupted or failed write never leaves a partial output file, and an
output path that is one of the inputs is refused before anything is written.

Example
-------
>>> import tempfile, os
>>> d = tempfile.mkdtemp()
>>> with atomic_output(os.path.join(d, "x.bin")) as tmp:
...     with open(tmp, "wb") as f:
...         _ = f.write(b"data")
>>> open(os.path.join(d, "x.bin"), "rb").read()
b'data'
"""

from __future__ import annotations

import contextlib
import os
import shutil
import tempfile

from .errors import BTFError

__all__ = ["atomic_output", "check_output_path"]


def check_output_path(path, inputs=()) -> str:
    """Validate an output location; returns the absolute path.

    Raises :class:`BTFError` when the parent folder is missing or not
    writable, or when ``path`` is one of ``inputs``.
    """
    path = os.path.abspath(os.fspath(path))
    parent = os.path.dirname(path) or "."
    for inp in inputs:
        if inp is None:
            continue
        inp = os.path.abspath(os.fspath(inp))
        if inp == path or (os.path.exists(path) and os.path.exists(inp)
                           and os.path.samefile(inp, path)):
            raise BTFError(path, "output would overwrite the input; choose another name")
    if not os.path.isdir(parent):
        raise BTFError(path, f"output folder {parent} does not exist")
    if not os.access(parent, os.W_OK):
        raise BTFError(path, f"output folder {parent} is not writable")
    return path


def _default_mode(path, directory: bool):
    """Give a finished temporary output the mode a plain ``open()`` would (umask applied);
    ``mkstemp`` / ``mkdtemp`` create them 0600 / 0700."""
    umask = os.umask(0)
    os.umask(umask)
    os.chmod(path, (0o777 if directory else 0o666) & ~umask)


@contextlib.contextmanager
def atomic_output(path, inputs=(), directory: bool = False):
    """Context manager yielding a temporary path next to ``path``.

    On normal exit the temporary file (or folder, with ``directory=True``) is
    renamed to ``path``; on any exception, KeyboardInterrupt included, it is
    removed and ``path`` is left as it was.
    """
    path = check_output_path(path, inputs)
    parent = os.path.dirname(path)
    base = os.path.basename(path)
    try:
        if directory:
            tmp = tempfile.mkdtemp(prefix=f".{base}.tmp-", dir=parent)
        else:
            fd, tmp = tempfile.mkstemp(prefix=f".{base}.tmp-", dir=parent)
            os.close(fd)
    except OSError as e:
        raise BTFError(path, f"cannot create output: {e.strerror or e}") from None
    ok = False
    try:
        yield tmp
        _default_mode(tmp, directory)
        if directory:
            if os.path.isdir(path):
                shutil.rmtree(path)
            elif os.path.exists(path):
                os.remove(path)
        os.replace(tmp, path)
        ok = True
    except OSError as e:
        raise BTFError(path, f"cannot write output: {e.strerror or e}") from None
    finally:
        if not ok:
            if directory:
                shutil.rmtree(tmp, ignore_errors=True)
            else:
                with contextlib.suppress(OSError):
                    os.remove(tmp)
