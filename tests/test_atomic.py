"""Safe outputs (pwt_mitsuba/atomic.py): no partial file, no input overwritten, contained or
written into, no folder deleted that pwt-mitsuba did not write, no temporary left by an
exception, Ctrl-C, SIGTERM or SIGHUP -- for the library and the command-line tools."""

from __future__ import annotations

import errno
import os
import re
import shutil
import signal
import subprocess
import sys
import threading

import pytest

from conftest import cli, interrupt_slow_writer, make_btf, subprocess_env
from test_rawbtf import _valid_file
from test_faults import listing, small, state
from pwt_mitsuba import atomic
from pwt_mitsuba import compute as C
from pwt_mitsuba.atomic import atomic_output, check_output_path, protect_input
from pwt_mitsuba.btf import FunctionBTF
from pwt_mitsuba.directions import Directions
from pwt_mitsuba.errors import BTFError
from pwt_mitsuba.formats import open_btf, write_btf


def tree(path):
    """Every file under ``path`` (relative name -> bytes), or the bytes of a file."""
    if os.path.isdir(path):
        return {os.path.relpath(os.path.join(d, f), path): open(os.path.join(d, f), "rb").read()
                for d, _, fs in os.walk(path) for f in fs}
    return open(path, "rb").read()


# -- the library ------------------------------------------------------------------------------
def test_no_partial_output_on_failure(tmp_path):
    d = Directions.from_rings(((0.0, 1, 0.0), (45.0, 2, 0.0)))

    def view(i):
        if i == 2:
            raise KeyboardInterrupt
        return C.full((3, 2, 2, 3), 0.5)

    with pytest.raises(KeyboardInterrupt):
        write_btf(FunctionBTF(view, d, d, 2, 2), str(tmp_path / "x.rbtf"))
    assert os.listdir(tmp_path) == []


def test_output_checks(tmp_path):
    p, data = _valid_file(tmp_path)
    with pytest.raises(BTFError, match="overwrite the input"):
        write_btf(open_btf(str(p)), str(p))
    assert p.read_bytes() == data
    with pytest.raises(BTFError, match="does not exist"):
        write_btf(make_btf(), str(tmp_path / "nope" / "x.rbtf"))
    with pytest.raises(BTFError, match="no writer for extension"):
        write_btf(make_btf(), str(tmp_path / "x.unknown"))
    with pytest.raises(BTFError, match="does not take"):
        write_btf(make_btf(), str(tmp_path / "x.rbtf"), quality=3)
    if os.geteuid() != 0:
        ro = tmp_path / "ro"
        ro.mkdir()
        ro.chmod(0o500)
        with pytest.raises(BTFError, match="not writable"):
            write_btf(make_btf(), str(ro / "x.rbtf"))


def test_is_contains_or_inside_an_input(tmp_path):
    d = tmp_path / "d"
    (d / "sub").mkdir(parents=True)
    inp = d / "sub" / "in.bin"
    inp.write_bytes(b"input")
    link = tmp_path / "link.bin"
    link.symlink_to(inp)
    hard = tmp_path / "hard.bin"
    os.link(inp, hard)
    dlink = tmp_path / "dlink"
    dlink.symlink_to(d)
    cases = {
        str(inp): f"output would overwrite the input {inp}",
        str(link): f"output would overwrite the input {inp}",          # a symlink to it
        str(hard): f"output would overwrite the input {inp}",          # a hard link to it
        str(dlink / "sub" / "in.bin"): "output would overwrite the input",
        str(d): f"output folder contains the input {inp}",
        str(d / "sub"): "output folder contains the input",
        str(dlink): "output folder contains the input",
        str(inp / "x"): f"output lies inside the input {inp};",
    }
    for out, msg in cases.items():
        with pytest.raises(BTFError, match=re.escape(msg)):
            check_output_path(out, inputs=[str(inp)])
    folder = d / "sub"
    with pytest.raises(BTFError, match=f"output lies inside the input folder {folder}"):
        check_output_path(str(folder / "new.bin"), inputs=[str(folder)])
    with pytest.raises(BTFError) as e:
        with atomic_output(str(d), inputs=[str(inp)], directory=True):
            raise AssertionError("not reached")
    assert str(e.value) == f"{d}: output folder contains the input {inp}; choose another output"
    assert inp.read_bytes() == b"input" and sorted(os.listdir(d)) == ["sub"]
    with pytest.raises(BTFError, match="sub: is a folder; choose another name"):
        with atomic_output(str(d / "sub")):        # a file output onto an existing folder
            raise AssertionError("not reached")
    assert check_output_path(str(tmp_path / "other.bin"), inputs=[str(inp)])


def test_registered_inputs(tmp_path):
    """What open_btf opened is protected without being passed along; the process's own
    outputs, read back, stay writable."""
    mine = str(tmp_path / "mine.rbtf")
    write_btf(small(), mine)
    theirs = str(tmp_path / "theirs.rbtf")
    shutil.copyfile(mine, theirs)                  # a file this process did not write
    st = state(theirs)
    open_btf(theirs)
    assert theirs in atomic.protected_inputs()
    for out in (theirs, str(tmp_path)):
        with pytest.raises(BTFError, match=f"the input {theirs}"):
            write_btf(make_btf(), out)             # FunctionBTF: no input of its own
    with pytest.raises(BTFError, match="overwrite the input"):
        with atomic_output(theirs):
            pass
    assert state(theirs) == st
    open_btf(mine)
    write_btf(make_btf(), mine)                    # its own output: replaced
    assert open_btf(mine).width == 6
    atomic.release_input(theirs)
    write_btf(make_btf(), theirs)
    assert open_btf(theirs).width == 6


# -- folders ----------------------------------------------------------------------------------
def test_folder_output_replaces_only_its_own_folders(tmp_path):
    out = str(tmp_path / "set")
    write_btf(small(), out)
    first = tree(out)
    write_btf(make_btf(8, 8, name="again"), out)          # a folder pwt-mitsuba wrote: replaced
    assert tree(out) != first and open_btf(out).width == 8
    empty = tmp_path / "empty"
    empty.mkdir()
    write_btf(small(), str(empty))                         # an empty folder: reused
    assert open_btf(str(empty)).format == "image-folder"
    foreign = tmp_path / "photos"
    foreign.mkdir()
    (foreign / "holiday.jpg").write_bytes(b"precious")
    with pytest.raises(BTFError, match="photos: exists and was not written by pwt-mitsuba; "
                                       "remove it or choose another name"):
        write_btf(small(), str(foreign))
    assert tree(str(foreign)) == {"holiday.jpg": b"precious"}
    notes = tmp_path / "notes"
    notes.write_bytes(b"text")
    with pytest.raises(BTFError, match="notes: exists and is not a folder"):
        write_btf(small(), str(notes))
    assert notes.read_bytes() == b"text"
    assert sorted(os.listdir(tmp_path)) == ["empty", "notes", "photos", "set"]


def test_folder_mark_without_extended_attributes(tmp_path, monkeypatch):
    """Where the file system has no extended attributes, the mark is a dotfile, which the
    image-folder reader ignores."""
    def nope(*args, **kw):
        raise OSError(errno.ENOTSUP, os.strerror(errno.ENOTSUP))
    monkeypatch.setattr(os, "setxattr", nope)
    monkeypatch.setattr(os, "listxattr", nope)
    out = str(tmp_path / "set")
    write_btf(small(), out)
    assert os.path.isfile(os.path.join(out, atomic.MARK_FILE))
    b = open_btf(out)
    assert b.format == "image-folder" and b.n_views == small().n_views
    write_btf(make_btf(8, 8), out)                   # recognised by the dotfile: replaced
    assert open_btf(out).width == 8


# -- the commands -----------------------------------------------------------------------------
def test_convert_into_the_folder_holding_its_input(tmp_path, capsys):
    d = tmp_path / "d"
    d.mkdir()
    src = str(d / "in.zip")
    write_btf(small(), src, image_format="png")
    st = state(src)
    rc, err = cli("convert", [src, "-o", str(d), "-q"], capsys)
    assert rc == 2
    assert err.strip() == f"error: {d}: output folder contains the input {src}; choose another output"
    assert state(src) == st and listing(d) == ["in.zip"]


def test_convert_into_an_unrelated_folder(tmp_path, capsys):
    src = str(tmp_path / "in.rbtf")
    write_btf(small(), src)
    keep = tmp_path / "work"
    (keep / "deep").mkdir(parents=True)
    (keep / "deep" / "thesis.tex").write_text("years of work")
    before = tree(str(keep))
    rc, err = cli("convert", [src, "-o", str(keep), "-q"], capsys)
    assert rc == 2 and "exists and was not written by pwt-mitsuba" in err
    assert tree(str(keep)) == before
    assert listing(tmp_path) == ["in.rbtf", "work"]


def test_convert_onto_its_input_a_link_or_a_folder_input(tmp_path, capsys):
    src = tmp_path / "in.rbtf"
    write_btf(small(), str(src))
    (tmp_path / "sym.rbtf").symlink_to(src)
    os.link(src, tmp_path / "hard.rbtf")
    st = state(str(src))
    for out in ("in.rbtf", "sym.rbtf", "hard.rbtf"):
        rc, err = cli("convert", [str(src), "-o", str(tmp_path / out), "-q"], capsys)
        assert rc == 2 and f"output would overwrite the input {src}" in err, (out, err)
        assert state(str(src)) == st
    rc, err = cli("encode", [str(src), "-o", str(tmp_path / "hard.rbtf"), "--kind", "ptm-rgb",
                             "--quiet"], capsys)
    assert rc == 2 and "overwrite the input" in err
    # an image-folder BTF as input: nothing may be written inside it
    folder = tmp_path / "set"
    write_btf(small(), str(folder))
    before = tree(str(folder))
    for out in (folder / "x.rbtf", folder / "tv000_pv000" / "x.zip"):
        rc, err = cli("convert", [str(folder), "-o", str(out), "-q"], capsys)
        assert rc == 2 and f"output lies inside the input folder {folder}" in err
    assert tree(str(folder)) == before
    assert listing(tmp_path) == ["hard.rbtf", "in.rbtf", "set", "sym.rbtf"]


_SCENE = """<scene version="3.0.0">
    <default name="btf" value="mat.pwt"/>
    <bsdf type="diffuse" id="ground">
        <texture type="bitmap" name="reflectance">
            <string name="filename" value="tex.png"/>
        </texture>
    </bsdf>
    <shape type="rectangle"><ref id="ground"/></shape>
    <emitter type="constant"/>
    <sensor type="perspective">
        <film type="hdrfilm"><integer name="width" value="4"/><integer name="height" value="4"/></film>
    </sensor>
</scene>
"""


def test_render_never_writes_over_its_inputs(tmp_path, capsys):
    from encoder.ptm import encode_ptm
    mat = tmp_path / "mat.pwt"
    encode_ptm(small(), str(mat), kind="ptm-rgb", progress=False)
    scene = tmp_path / "scene.xml"
    scene.write_text(_SCENE)
    (tmp_path / "tex.png").write_bytes(b"\x89PNG texture of the scene")
    before = tree(str(tmp_path))
    for out, msg in ((mat, f"output would overwrite the input {mat}"),
                     (scene, f"output would overwrite the input {scene}"),
                     # the PNG beside out.exr would be the scene's texture
                     (tmp_path / "tex.exr", "overwrite the input"),
                     (tmp_path / "x.png", "must not end in .png")):
        rc, err = cli("render", [str(scene), "-D", f"btf={mat}", "-o", str(out)], capsys)
        assert rc == 2 and msg in err, (out, err)
        assert tree(str(tmp_path)) == before
    from encoder.render import scene_inputs
    assert sorted(map(os.path.basename, scene_inputs(str(scene), {"btf": str(mat)}))) == \
        ["mat.pwt", "scene.xml", "tex.png"]


def test_compare_report_folder_holding_an_input(tmp_path):
    from encoder.compare import compare
    src = str(tmp_path / "in.rbtf")
    write_btf(small(), src)
    scene = tmp_path / "scene.xml"
    scene.write_text(_SCENE)
    before = tree(str(tmp_path))
    for out, msg in ((tmp_path, "output folder contains the input"),
                     (src, "output would overwrite the input"),
                     (tmp_path / "in.rbtf" / "r", "lies inside the input")):
        with pytest.raises(BTFError, match=msg):
            compare(src, str(scene), str(out), quiet=True)
    assert tree(str(tmp_path)) == before


# -- signals ----------------------------------------------------------------------------------
@pytest.mark.parametrize("sig,out", [(signal.SIGTERM, "o.rbtf"), (signal.SIGHUP, "outdir")],
                         ids=["SIGTERM-file", "SIGHUP-folder"])
def test_sigterm_sighup_in_a_real_process_leave_no_temporary(tmp_path, sig, out):
    src = str(tmp_path / "in.rbtf")
    write_btf(small(), src)
    st = state(src)

    def mid_write():
        assert any(".tmp-" in n for n in os.listdir(tmp_path))

    rc, err = interrupt_slow_writer("encoder.cli.convert", [src, "-o", tmp_path / out, "-q"],
                                    sig, 2, tmp_path, on_view=mid_write)
    assert rc == 128 + sig, err
    assert f"terminated by {signal.Signals(sig).name}; no partial output was left" in err
    assert listing(tmp_path) == ["in.rbtf"] and state(src) == st


_HOLD = r"""
import signal, sys, time
from pwt_mitsuba.atomic import atomic_output
if sys.argv[2] == "ignore":
    signal.signal(signal.SIGTERM, signal.SIG_IGN)      # as under nohup: left alone
with atomic_output(sys.argv[1]) as tmp:
    open(tmp, "w").write("partial")
    print("IN", flush=True)
    time.sleep(float(sys.argv[3]))
    open(tmp, "w").write("done")
"""


def test_sigterm_inside_the_with_block(tmp_path):
    out = str(tmp_path / "x.txt")
    proc = subprocess.Popen([sys.executable, "-c", _HOLD, out, "default", "30"],
                            stdout=subprocess.PIPE, text=True, env=subprocess_env())
    try:
        assert proc.stdout.readline().strip() == "IN"
        proc.send_signal(signal.SIGTERM)
        proc.wait(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 128 + signal.SIGTERM
    assert os.listdir(tmp_path) == []
    # an ignored SIGTERM stays ignored: the write completes
    proc = subprocess.Popen([sys.executable, "-c", _HOLD, out, "ignore", "1"],
                            stdout=subprocess.PIPE, text=True, env=subprocess_env())
    assert proc.stdout.readline().strip() == "IN"
    proc.send_signal(signal.SIGTERM)
    assert proc.wait(timeout=30) == 0
    assert os.listdir(tmp_path) == ["x.txt"] and open(out).read() == "done"


def test_exit_sweeps_abandoned_temporaries(tmp_path):
    """A with block never finished (a kept generator) is swept at interpreter exit; a
    SIGTERM outside any write keeps its default action."""
    code = ("import sys; from pwt_mitsuba.atomic import atomic_output\n"
            "cm = atomic_output(sys.argv[1]); tmp = cm.__enter__(); print(tmp, flush=True)\n")
    r = subprocess.run([sys.executable, "-c", code, str(tmp_path / "y.bin")],
                       capture_output=True, text=True, env=subprocess_env(), timeout=60)
    assert r.returncode == 0 and ".y.bin.tmp-" in r.stdout, r.stderr
    assert os.listdir(tmp_path) == []
    code = ("import os, signal; from pwt_mitsuba.atomic import install_signal_handlers\n"
            "install_signal_handlers(); os.kill(os.getpid(), signal.SIGTERM)\n")
    r = subprocess.run([sys.executable, "-c", code], env=subprocess_env(), timeout=60)
    assert r.returncode == -signal.SIGTERM


def test_atomic_output_on_a_worker_thread(tmp_path):
    """Signals reach the main thread only: a worker thread writes without handlers, and
    the registered inputs hold for every thread."""
    inp = tmp_path / "in.bin"
    inp.write_bytes(b"input")
    protect_input(str(inp))
    errors = []

    def work(out):
        try:
            with atomic_output(out) as tmp:
                open(tmp, "wb").write(b"thread")
        except BaseException as e:   # noqa: BLE001 -- reported below
            errors.append(e)

    for out in (str(tmp_path / "t.bin"), str(inp)):
        t = threading.Thread(target=work, args=(out,))
        t.start()
        t.join()
    assert open(tmp_path / "t.bin", "rb").read() == b"thread"
    assert len(errors) == 1 and "overwrite the input" in str(errors[0])
    assert inp.read_bytes() == b"input" and listing(tmp_path) == ["in.bin", "t.bin"]


# -- outputs that are not regular files (issue 25) ---------------------------------------------
def _null_device(folder):
    """A character device node like /dev/null (major 1, minor 3) made in ``folder``; skips
    where mknod is not permitted.  Never the real /dev/null."""
    import stat
    p = str(folder / "null")
    try:
        os.mknod(p, stat.S_IFCHR | 0o666, os.makedev(1, 3))
    except (PermissionError, OSError) as e:
        pytest.skip(f"cannot make a device node here: {e}")
    return p


def _node_ident(path):
    st = os.lstat(path)
    return st.st_ino, st.st_mode, st.st_rdev


class _FifoReader:
    """A FIFO in ``folder`` and a thread that reads all of it (what a pipeline's reader does)."""

    def __init__(self, folder, name="fifo"):
        self.path = str(folder / name)
        os.mkfifo(self.path)
        self.data = None
        self.thread = threading.Thread(target=self._read, daemon=True)
        self.thread.start()

    def _read(self):
        with open(self.path, "rb") as f:
            self.data = f.read()

    def join(self):
        self.thread.join(60)
        assert not self.thread.is_alive(), "the FIFO's reader never saw the end of the output"
        return self.data


@pytest.mark.parametrize("kind", ["pwt", "ptm-rgb", "pca"])
def test_encode_onto_a_device_or_fifo_writes_through(tmp_path, capsys, kind):
    src = str(tmp_path / "in.rbtf")
    write_btf(small(), src)
    ref = str(tmp_path / "ref.pwt")
    args = ["--kind", kind, "--quiet"]
    assert cli("encode", [src, "-o", ref, *args], capsys)[0] == 0
    capsys.readouterr()
    null = _null_device(tmp_path)
    before = _node_ident(null)
    rc, err = cli("encode", [src, "-o", null, *args], capsys)
    assert rc == 0, err
    assert _node_ident(null) == before                        # still the same device node
    fifo = _FifoReader(tmp_path)
    rc, err = cli("encode", [src, "-o", fifo.path, *args], capsys)
    assert rc == 0, err
    assert fifo.join() == open(ref, "rb").read()              # the same bytes as a file
    assert os.path.exists(fifo.path) and not os.path.isfile(fifo.path)
    assert listing(tmp_path) == ["fifo", "in.rbtf", "null", "ref.pwt"]


def test_encode_reports_the_bytes_written_to_a_device(tmp_path, capsys):
    src = str(tmp_path / "in.rbtf")
    write_btf(small(), src)
    null = _null_device(tmp_path)
    from encoder.cli.encode import main
    assert main([src, "-o", str(tmp_path / "a.pwt"), "--quiet", "--kind", "ptm-rgb"]) == 0
    want = capsys.readouterr().out.split(":")[1]
    assert main([src, "-o", null, "--quiet", "--kind", "ptm-rgb"]) == 0
    got = capsys.readouterr().out.split(":")[1]
    assert got == want and " 0 bytes" not in got


def test_convert_and_synth_onto_a_device_or_fifo(tmp_path, capsys):
    src = str(tmp_path / "in.rbtf")
    write_btf(small(), src)
    null = _null_device(tmp_path)
    before = _node_ident(null)
    rc, err = cli("convert", [src, "-o", null, "-q"], capsys)     # no extension, no --format
    assert rc == 2 and err.strip() == (
        f"error: {null}: is a device or FIFO without an extension: name the output format "
        f"with --format (a folder format cannot be streamed)")
    assert cli("convert", [src, "-o", null, "--format", "rawbtf", "-q"], capsys)[0] == 0
    fifo = _FifoReader(tmp_path)
    assert cli("convert", [src, "-o", fifo.path, "--format", "rawbtf", "-q"], capsys)[0] == 0
    assert fifo.join() == open(src, "rb").read()
    # synth: the default format is .rbtf; no contact sheet beside a device, no ".rbtf" added
    rc, err = cli("synth", ["leather", "--size", "4", "--directions", "ubo81", "--spp", "1",
                            "-o", null, "-q"], capsys)
    assert rc == 0, err
    assert _node_ident(null) == before
    assert listing(tmp_path) == ["fifo", "in.rbtf", "null"]


_PWT_SCENE = """<scene version="3.0.0">
    <default name="btf" value="mat.pwt"/>
    <integrator type="path"/>
    <bsdf type="pwt" id="m"><string name="filename" value="$btf"/></bsdf>
    <shape type="rectangle"><ref id="m"/></shape>
    <emitter type="constant"/>
    <sensor type="perspective">
        <transform name="to_world"><lookat origin="0,0,3" target="0,0,0" up="0,1,0"/></transform>
        <film type="hdrfilm"><integer name="width" value="4"/><integer name="height" value="4"/></film>
    </sensor>
</scene>
"""


def test_render_onto_a_device_writes_the_exr_only(tmp_path, capsys):
    from encoder.ptm import encode_ptm
    mat = tmp_path / "mat.pwt"
    encode_ptm(small(), str(mat), kind="ptm-rgb", progress=False)
    scene = tmp_path / "scene.xml"
    scene.write_text(_PWT_SCENE)
    null = _null_device(tmp_path)
    rc, err = cli("render", [str(scene), "-D", f"btf={mat}", "--variant", "scalar_rgb",
                             "-o", null], capsys)
    assert rc == 0, err
    assert listing(tmp_path) == ["mat.pwt", "null", "scene.xml"]   # no null.png beside it
    fifo = _FifoReader(tmp_path, "img.exr")
    assert cli("render", [str(scene), "-D", f"btf={mat}", "--variant", "scalar_rgb",
                          "-o", fifo.path], capsys)[0] == 0
    assert fifo.join()[:4] == b"\x76\x2f\x31\x01"                 # an OpenEXR stream
    assert listing(tmp_path) == ["img.exr", "mat.pwt", "null", "scene.xml"]


def test_report_outputs_onto_a_device_and_folder_outputs_refused(tmp_path, capsys):
    from encoder.compare import compare
    from encoder.demo import run_demo
    from encoder.rd import rate_distortion
    src = str(tmp_path / "in.rbtf")
    write_btf(small(), src)
    null = _null_device(tmp_path)
    before = _node_ident(null)
    scene = tmp_path / "scene.xml"
    scene.write_text(_SCENE)
    msg = f"{null}: is a character device, not a folder; choose another name for the output folder"
    with pytest.raises(BTFError) as e:
        compare(src, str(scene), null, quiet=True)
    assert str(e.value) == msg
    with pytest.raises(BTFError) as e:
        run_demo(null, quiet=True)
    assert str(e.value) == msg
    with pytest.raises(BTFError) as e:
        rate_distortion(open_btf(src), ratios=[0.25], workdir=null)
    assert str(e.value) == msg
    # pwt-rd: the plot to a file, both reports discarded into the same device
    rc, err = cli("rd", [src, "-o", str(tmp_path / "rd.png"), "--json", null, "--md", null,
                         "--ratios", "0.5", "--no-dfmf", "--components", "2", "-q"], capsys)
    assert rc == 0, err
    assert _node_ident(null) == before
    assert listing(tmp_path) == ["in.rbtf", "null", "rd.png", "scene.xml"]


def test_block_devices_sockets_and_vanished_nodes_are_refused(tmp_path, monkeypatch):
    import socket
    import stat
    import tempfile
    tmpdir = tmp_path / "tmpdir"             # where a streamed output's temporary goes
    tmpdir.mkdir()
    monkeypatch.setattr(tempfile, "tempdir", str(tmpdir))
    blk = str(tmp_path / "disk")
    try:      # a local-use major number: no driver behind it, so nothing could be written
        os.mknod(blk, stat.S_IFBLK | 0o600, os.makedev(240, 0))
    except (PermissionError, OSError):
        blk = None
    sock = str(tmp_path / "sock")
    s = socket.socket(socket.AF_UNIX)
    s.bind(sock)
    try:
        for p, kind in ((blk, "block device"), (sock, "socket")):
            if p is None:
                continue
            before = _node_ident(p)
            with pytest.raises(BTFError) as e:
                with atomic_output(p) as tmp:
                    open(tmp, "wb").write(b"x")
            assert str(e.value) == (f"{p}: is a {kind}; outputs go to a regular file, a "
                                    f"character device (e.g. /dev/null) or a FIFO; choose "
                                    f"another name")
            assert _node_ident(p) == before
            with pytest.raises(BTFError, match=f"is a {kind}, not a folder"):
                with atomic_output(p, directory=True):
                    pass
    finally:
        s.close()
    # a device replaced by a regular file while the output was written: nothing written
    null = _null_device(tmp_path)
    with pytest.raises(BTFError, match="was a character device and was replaced"):
        with atomic_output(null) as tmp:
            open(tmp, "wb").write(b"new")
            os.remove(null)
            open(null, "wb").write(b"user data")
    assert open(null, "rb").read() == b"user data"
    # a symlink to a device is replaced by the output, as any symlink (the device stays)
    (tmp_path / "sub").mkdir()
    null2 = _null_device(tmp_path / "sub")
    link = tmp_path / "link"
    link.symlink_to(null2)
    with atomic_output(str(link)) as tmp:
        open(tmp, "wb").write(b"out")
    assert not os.path.islink(link) and open(link, "rb").read() == b"out"
    assert atomic.special_output(null2) == "character device"
    with atomic_output(null2) as tmp:
        assert os.path.dirname(tmp) == str(tmpdir)
        open(tmp, "wb").write(b"discarded")
    assert os.listdir(tmpdir) == []          # no temporary left, written through or refused
