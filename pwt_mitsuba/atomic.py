"""Safe output files: write to a temporary name, then rename; never touch an input.

* An interrupted or failed write never leaves a partial output file: the data
  goes to a hidden ``.NAME.tmp-XXXX`` next to the output and is renamed when
  complete.  The temporary is removed on any exception (Ctrl-C included), on
  SIGTERM / SIGHUP (where the signal's handler is the default one, a handler
  on the main thread raises :class:`Terminated` while a temporary exists or a
  command runs, see :func:`raising_signals`) and, for whatever is still left,
  at interpreter exit.
* An output path that is, contains or lies inside an input (after resolving
  symlinks; hard links to an input count as the input) is refused before
  anything is written.  Inputs are the explicit ``inputs`` of a call plus the
  process-wide registry of :func:`protect_input`, which
  :func:`pwt_mitsuba.formats.open_btf` and the command-line tools fill.
* A folder output (``directory=True``) replaces an existing folder only if it
  is empty or was written by this project (a mark: the extended attribute
  ``user.pwt-mitsuba``, or a ``.pwt-mitsuba`` file where the file system has
  no extended attributes); anything else is refused.
* An output that exists and is not a regular file, a folder or a symlink is
  never renamed over or removed.  A character device or a FIFO is *written
  through*, the way ``cp`` and ``tar`` treat them: the complete output is
  built in a temporary file of the system's temporary folder and then copied
  into the node (``-o /dev/null`` discards it; a FIFO's open waits for a
  reader).  Block devices, sockets and other special files are refused.
  Files that would go beside a streamed output (a render's PNG, a contact
  sheet) are skipped: see :func:`is_stream_output`.  A symlink is replaced by
  the output, whatever it points to.

Example
-------
>>> import tempfile, os
>>> d = tempfile.mkdtemp()
>>> with atomic_output(os.path.join(d, "x.bin")) as tmp:
...     with open(tmp, "wb") as f:
...         _ = f.write(b"data")
>>> open(os.path.join(d, "x.bin"), "rb").read()
b'data'
>>> try:
...     check_output_path(d, inputs=[os.path.join(d, "x.bin")])
... except BTFError as e:
...     print(e.problem.replace(d, "D"))
output folder contains the input D/x.bin; choose another output
"""

from __future__ import annotations

import atexit
import contextlib
import errno
import os
import shutil
import signal
import stat
import sys
import tempfile
import threading

from .errors import BTFError

__all__ = ["atomic_output", "check_output_path", "protect_input", "release_input",
           "protected_inputs", "Terminated", "install_signal_handlers", "raising_signals",
           "MARK_XATTR", "MARK_FILE", "special_output", "is_stream_output"]

#: extended attribute that marks a folder written by this project
MARK_XATTR = "user.pwt-mitsuba"
#: the mark file, where the file system has no extended attributes (readers skip dotfiles)
MARK_FILE = ".pwt-mitsuba"

_LOCK = threading.RLock()
_PROTECTED: dict = {}    # realpath -> (path as given, (st_dev, st_ino) or None)
_CREATED: set = set()    # (st_dev, st_ino) of outputs this process wrote
_LIVE: dict = {}         # temporary path -> (is_dir, pid)


# -- inputs ----------------------------------------------------------------------------------
def _real(path) -> str:
    return os.path.realpath(os.path.abspath(os.fspath(path)))


def _ident(path):
    try:
        st = os.stat(path)
    except (OSError, ValueError):
        return None
    return st.st_dev, st.st_ino


def protect_input(path) -> None:
    """Register ``path`` (file or folder) as an input of this process: no output may be,
    contain or lie inside it.  Files this process wrote itself stay writable."""
    if path is None:
        return
    try:
        path = os.fspath(path)
    except TypeError:
        return
    ident = _ident(path)
    with _LOCK:
        _PROTECTED[_real(path)] = (path, ident)


def release_input(path) -> None:
    """Remove ``path`` from the registry of :func:`protect_input`."""
    with _LOCK:
        _PROTECTED.pop(_real(path), None)


def protected_inputs() -> list:
    """The registered inputs (as given)."""
    with _LOCK:
        return [shown for shown, _ in _PROTECTED.values()]


def _conflict(out_real, out_ident, in_real, in_ident):
    """How an output relates to an input: 'same', 'contains', 'inside' or None."""
    if out_real == in_real:
        return "same"
    if out_ident is not None and in_ident is not None and out_ident == in_ident:
        return "same"
    if in_real.startswith(out_real.rstrip(os.sep) + os.sep):
        return "contains"
    if out_real.startswith(in_real.rstrip(os.sep) + os.sep):
        return "inside"
    return None


def _check_inputs(shown_out, path, inputs):
    out_real = _real(path)
    out_ident = _ident(path)
    candidates = []
    for inp in inputs or ():
        if inp is None:
            continue
        try:
            inp = os.fspath(inp)
        except TypeError:
            continue
        candidates.append((inp, _real(inp), _ident(inp)))
    with _LOCK:
        registered = list(_PROTECTED.items())
        created = set(_CREATED)
    for real, (shown, ident) in registered:
        if ident is not None and ident in created:
            continue              # an output of this process, read back: not a user's input
        now = _ident(real)
        if ident is not None and now != ident:
            ident = None          # replaced or removed since it was opened: compare by name
        candidates.append((shown, real, ident))
    for shown, real, ident in candidates:
        kind = _conflict(out_real, out_ident, real, ident)
        if kind == "same":
            raise BTFError(shown_out, f"output would overwrite the input {shown}; "
                                      f"choose another name")
        if kind == "contains":
            raise BTFError(shown_out, f"output folder contains the input {shown}; "
                                      f"choose another output")
        if kind == "inside":
            what = "input folder" if os.path.isdir(real) else "input"
            raise BTFError(shown_out, f"output lies inside the {what} {shown}; "
                                      f"choose another output")


# -- outputs that are not regular files ------------------------------------------------------
_NODE_KINDS = {stat.S_IFCHR: "character device", stat.S_IFIFO: "FIFO",
               stat.S_IFBLK: "block device", stat.S_IFSOCK: "socket"}
#: the special files an output is written through to
STREAM_KINDS = ("character device", "FIFO")


def special_output(path):
    """What ``path`` is when it exists and is neither a regular file, a folder nor a symlink
    (symlinks are not followed): ``"character device"``, ``"FIFO"``, ``"block device"``,
    ``"socket"`` or ``"special file"``; ``None`` otherwise."""
    try:
        st = os.lstat(os.fspath(path))
    except (OSError, ValueError, TypeError):
        return None
    fmt = stat.S_IFMT(st.st_mode)
    if fmt in (stat.S_IFREG, stat.S_IFDIR, stat.S_IFLNK):
        return None
    return _NODE_KINDS.get(fmt, "special file")


def is_stream_output(path) -> bool:
    """Whether an output at ``path`` is written through to a character device or FIFO (so
    there is no folder to put a file *beside* it: a render's PNG, a contact sheet)."""
    return special_output(path) in STREAM_KINDS


def _check_special(shown, path, directory: bool):
    kind = special_output(path)
    if kind is None:
        return None
    if directory:
        raise BTFError(shown, f"is a {kind}, not a folder; choose another name for the "
                              f"output folder")
    if kind not in STREAM_KINDS:
        raise BTFError(shown, f"is a {kind}; outputs go to a regular file, a character "
                              f"device (e.g. /dev/null) or a FIFO; choose another name")
    if not os.access(path, os.W_OK):
        raise BTFError(shown, f"{kind} is not writable")
    return kind


def check_output_path(path, inputs=(), directory: bool = False) -> str:
    """Validate an output location; returns the absolute path.

    Raises :class:`BTFError` when the parent folder is missing or not
    writable, or when ``path`` is, contains or lies inside one of ``inputs``
    or of the inputs registered with :func:`protect_input` (symlinks resolved,
    hard links to an input refused too), or is a special file other than a
    writable character device or FIFO (a folder output: any special file).
    """
    shown = os.fspath(path)
    path = os.path.abspath(shown)
    _check_inputs(shown, path, inputs)
    if _check_special(shown, path, directory) is not None:
        return path                 # written through: its folder is not written
    parent = os.path.dirname(path) or "."
    if not os.path.isdir(parent):
        raise BTFError(shown, f"output folder {parent} does not exist")
    if not os.access(parent, os.W_OK):
        raise BTFError(shown, f"output folder {parent} is not writable")
    return path


# -- folder marks ----------------------------------------------------------------------------
def _mark(folder) -> None:
    """Mark ``folder`` as written by this project."""
    try:
        os.setxattr(folder, MARK_XATTR, b"1")
        return
    except (AttributeError, OSError):
        pass
    with open(os.path.join(folder, MARK_FILE), "w") as f:
        f.write("written by pwt-mitsuba; this folder may be replaced by the next write\n")


def _is_marked(folder) -> bool:
    try:
        if MARK_XATTR in os.listxattr(folder):
            return True
    except (AttributeError, OSError):
        pass
    return os.path.isfile(os.path.join(folder, MARK_FILE))


def _check_replaceable(shown, path) -> None:
    """A folder output may replace nothing, an empty folder or a folder this project wrote."""
    _check_special(shown, path, directory=True)
    if os.path.islink(path) or (os.path.lexists(path) and not os.path.isdir(path)):
        raise BTFError(shown, "exists and is not a folder; remove it or choose another name")
    if os.path.isdir(path):
        try:
            empty = not os.listdir(path)
        except OSError as e:
            raise BTFError(shown, f"cannot read the existing folder: {e.strerror or e}") from None
        if not empty and not _is_marked(path):
            raise BTFError(shown, "exists and was not written by pwt-mitsuba; remove it or "
                                  "choose another name")


# -- temporaries and signals -----------------------------------------------------------------
class Terminated(SystemExit):
    """Raised in the main thread by SIGTERM / SIGHUP, so that ``finally`` blocks remove the
    temporaries; exits with status ``128 + signum`` when not caught."""

    def __init__(self, signum: int):
        super().__init__(128 + signum)
        self.signum = signum

    @property
    def signal_name(self) -> str:
        try:
            return signal.Signals(self.signum).name
        except ValueError:
            return f"signal {self.signum}"


_INSTALLED: set = set()
_RAISING = [0]           # > 0 while a command runs (see raising_signals)


def _on_signal(signum, frame):
    """SIGTERM / SIGHUP: raise :class:`Terminated` while a command runs or a temporary of
    this process exists (its ``finally`` blocks then remove it); otherwise take the
    signal's default action, as if no handler had been installed."""
    with _LOCK:
        live = any(pid == os.getpid() for _, pid in _LIVE.values())
    if _RAISING[0] or live:
        raise Terminated(signum)
    signal.signal(signum, signal.SIG_DFL)
    os.kill(os.getpid(), signum)


def install_signal_handlers() -> None:
    """On the main thread, route SIGTERM and SIGHUP through :func:`_on_signal` where their
    handler is the default one (an ignored or custom handler is left alone).  Installed
    once; elsewhere than on the main thread this does nothing (signals reach the main
    thread only, whose ``finally`` blocks clean up)."""
    if threading.current_thread() is not threading.main_thread():
        return
    for name in ("SIGTERM", "SIGHUP"):
        sig = getattr(signal, name, None)
        if sig is None or sig in _INSTALLED:
            continue
        try:
            if signal.getsignal(sig) == signal.SIG_DFL:
                signal.signal(sig, _on_signal)
            _INSTALLED.add(sig)
        except (ValueError, OSError):
            pass


@contextlib.contextmanager
def raising_signals():
    """While a command runs: SIGTERM / SIGHUP always raise :class:`Terminated` (so every
    ``finally`` and temporary folder of the command is cleaned up), where their handler
    was the default one."""
    install_signal_handlers()
    _RAISING[0] += 1
    try:
        yield
    finally:
        _RAISING[0] -= 1


@contextlib.contextmanager
def _signals_held():
    """Hold SIGTERM / SIGHUP / SIGINT back (delivered at the end of the block)."""
    sigs = {getattr(signal, n) for n in ("SIGTERM", "SIGHUP", "SIGINT") if hasattr(signal, n)}
    try:
        old = signal.pthread_sigmask(signal.SIG_BLOCK, sigs)
    except (AttributeError, OSError, ValueError):
        yield
        return
    try:
        yield
    finally:
        signal.pthread_sigmask(signal.SIG_SETMASK, old)


def _remove(tmp, is_dir) -> bool:
    try:
        if is_dir:
            shutil.rmtree(tmp)
        else:
            os.remove(tmp)
    except FileNotFoundError:
        pass
    except OSError:
        return False
    return True


def _discard(tmp, is_dir) -> None:
    if _remove(tmp, is_dir):
        with _LOCK:
            _LIVE.pop(tmp, None)


@atexit.register
def _sweep() -> None:
    """Remove the temporaries of this process still registered at exit."""
    with _LOCK:
        live = [(t, d) for t, (d, pid) in _LIVE.items() if pid == os.getpid()]
    for tmp, is_dir in live:
        _discard(tmp, is_dir)


def _default_mode(path, directory: bool):
    """Give a finished temporary output the mode a plain ``open()`` would (umask applied);
    ``mkstemp`` / ``mkdtemp`` create them 0600 / 0700."""
    umask = os.umask(0)
    os.umask(umask)
    os.chmod(path, (0o777 if directory else 0o666) & ~umask)


def _install_folder(tmp, path, parent, base):
    """Rename the finished folder ``tmp`` to ``path``, replacing an empty or marked one."""
    if not os.path.isdir(path):
        os.replace(tmp, path)
        return
    if not os.listdir(path):
        os.rmdir(path)
        os.replace(tmp, path)
        return
    old = tempfile.mkdtemp(prefix=f".{base}.old-", dir=parent)
    os.rmdir(old)
    with _signals_held():
        os.rename(path, old)        # the previous output, set aside ...
        try:
            os.replace(tmp, path)
        except BaseException:
            os.rename(old, path)    # ... and put back if the new one cannot take its place
            raise
        with _LOCK:                 # from here on a temporary like the others
            _LIVE[old] = (True, os.getpid())
    _discard(old, True)


def _open_stream(path, kind):
    """Open a character device or FIFO for writing; a FIFO without a reader waits for one
    (and says so on stderr)."""
    if kind == "FIFO":
        try:
            fd = os.open(path, os.O_WRONLY | os.O_NONBLOCK)
        except OSError as e:
            if e.errno != errno.ENXIO:
                raise
            print(f"{path}: waiting for a reader on the FIFO", file=sys.stderr, flush=True)
            fd = os.open(path, os.O_WRONLY)
        os.set_blocking(fd, True)
        return os.fdopen(fd, "wb")
    return open(path, "wb")


def _write_through(tmp, path, kind) -> None:
    """Copy the finished output ``tmp`` into the character device or FIFO ``path``."""
    with open(tmp, "rb") as src, _open_stream(path, kind) as dst:
        shutil.copyfileobj(src, dst, 1 << 20)


@contextlib.contextmanager
def atomic_output(path, inputs=(), directory: bool = False):
    """Context manager yielding a temporary path next to ``path``.

    On normal exit the temporary file (or folder, with ``directory=True``) is
    renamed to ``path``; on any exception, KeyboardInterrupt and
    :class:`Terminated` included, it is removed and ``path`` is left as it was.
    ``path`` is checked first with :func:`check_output_path`; a folder output
    may replace only an empty folder or one this project wrote.  When ``path``
    is a character device or FIFO, the temporary lies in the system's temporary
    folder and the finished output is copied into the node, which stays.
    """
    shown = os.fspath(path)
    path = check_output_path(path, inputs, directory)
    if directory:
        _check_replaceable(shown, path)
    elif os.path.isdir(path):
        raise BTFError(shown, "is a folder; choose another name for the output file")
    stream = None if directory else special_output(path)
    install_signal_handlers()
    parent = tempfile.gettempdir() if stream else os.path.dirname(path)
    base = "pwt-mitsuba-stream" if stream else os.path.basename(path)
    try:
        with _signals_held(), _LOCK:   # no signal between creating and recording it
            if directory:
                tmp = tempfile.mkdtemp(prefix=f".{base}.tmp-", dir=parent)
            else:
                fd, tmp = tempfile.mkstemp(prefix=f".{base}.tmp-", dir=parent)
                os.close(fd)
            _LIVE[tmp] = (directory, os.getpid())
    except OSError as e:
        raise BTFError(shown, f"cannot create output: {e.strerror or e}") from None
    ok = False
    try:
        yield tmp
        check_output_path(path, inputs, directory)   # nothing became an input meanwhile
        if stream:
            if special_output(path) != stream:
                raise BTFError(shown, f"was a {stream} and was replaced while the output "
                                      f"was written; nothing was written to it")
            try:
                _write_through(tmp, path, stream)
            finally:
                _discard(tmp, False)
            ok = True
            return
        _default_mode(tmp, directory)
        if directory:
            _check_replaceable(shown, path)
            _mark(tmp)
            _install_folder(tmp, path, parent, base)
        else:
            os.replace(tmp, path)
        ok = True
        with _LOCK:
            _LIVE.pop(tmp, None)
            ident = _ident(path)
            if ident is not None:
                _CREATED.add(ident)
    except OSError as e:
        raise BTFError(shown, f"cannot write output: {e.strerror or e}") from None
    finally:
        if not ok:
            _discard(tmp, directory)
