"""Format detection (pwt_mitsuba/formats/registry.py): missing, empty and non-regular inputs."""

from __future__ import annotations

import os

import pytest

from pwt_mitsuba.errors import BTFError
from pwt_mitsuba.formats import open_btf



def test_open_missing_and_empty(tmp_path):
    with pytest.raises(BTFError, match="no such file"):
        open_btf(str(tmp_path / "missing.rbtf"))
    (tmp_path / "empty.btf").write_bytes(b"")
    with pytest.raises(BTFError, match="empty"):
        open_btf(str(tmp_path / "empty.btf"))


def test_fifo_given_as_the_btf_is_refused_without_blocking(tmp_path):
    """A FIFO named as the input (``open_btf`` and ``pwt-info``): refused from its file
    type, never opened (opening it would wait for a writer forever).  Run in a child
    with a timeout, so a regression fails instead of hanging the suite."""
    import subprocess
    import sys
    import time
    fifo = str(tmp_path / "pipe.rbtf")
    os.mkfifo(fifo)
    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([root, os.environ.get("PYTHONPATH", "")]))
    msg = f"{fifo}: is not a regular file (a FIFO, device, socket or folder); refusing to read it"
    for code, rc, stream in (
            ("from pwt_mitsuba.formats import open_btf\n"
             "from pwt_mitsuba.errors import BTFError\n"
             "try:\n    open_btf(sys.argv[1])\nexcept BTFError as e:\n    print(e)\n", 0, "out"),
            ("from encoder.cli.info import main\nsys.exit(main(sys.argv[1:]))\n", 2, "err")):
        t = time.perf_counter()
        r = subprocess.run([sys.executable, "-c", "import sys\n" + code, fifo], env=env,
                           capture_output=True, text=True, timeout=60)
        assert time.perf_counter() - t < 30
        assert r.returncode == rc, r.stderr[-2000:]
        text = r.stdout if stream == "out" else r.stderr
        assert text == (msg if stream == "out" else f"error: {msg}") + "\n", text
