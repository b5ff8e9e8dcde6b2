"""Faults: interrupted writes, full or unwritable outputs, NaN/Inf inputs, degenerate shapes.

* an exception at view ``k`` of any writer / encoder, or SIGINT in a real
  ``pwt-convert`` / ``pwt-encode`` process, leaves no output and no temporary
  file, keeps an older output as it was, and never touches the input (bytes
  and mtime compared);
* a full disk (``ENOSPC`` from the write, simulated) or a file-size limit
  (``RLIMIT_FSIZE`` on a real process) and unwritable locations give a clear
  :class:`BTFError` / exit status 2;
* NaN / Inf values are refused naming the file, view, light, texel and channel,
  or replaced by 0 and counted with ``--sanitize``;
* zero-size images, one view, one light and inconsistent direction tables.
"""

from __future__ import annotations

import builtins
import errno
import hashlib
import io
import json
import os
import resource
import signal
import struct
import subprocess
import sys

import numpy as np
import pytest

from conftest import (interrupt_slow_writer, join_container, make_btf, split_container,
                      subprocess_env)
from pwt_mitsuba import compute as C
from pwt_mitsuba.btf import FunctionBTF, TensorBTF
from pwt_mitsuba.directions import Directions
from pwt_mitsuba.errors import BTFError
from pwt_mitsuba.formats import open_btf, rawbtf, write_btf
from pwt_mitsuba.sanitize import SanitizedBTF

RINGS = ((0.0, 1, 0.0), (40.0, 6, 0.0))          # 7 directions: enough lights for a PTM


def small():
    return make_btf(8, 8, RINGS, name="faults")


def state(path):
    """What must not change about an input: its bytes and its mtime."""
    st = os.stat(path)
    return hashlib.sha256(open(path, "rb").read()).hexdigest(), st.st_mtime_ns, st.st_size


def listing(folder):
    return sorted(os.listdir(folder))


class Failing(FunctionBTF):
    """A BTF whose view ``k`` raises (the first time it is read)."""

    def __init__(self, src, k, exc=RuntimeError):
        super().__init__(src._read_view, src.view_dirs, src.light_dirs, src.width, src.height,
                         name=src.name)
        self.k, self.exc = k, exc

    def _read_view(self, i):
        if i == self.k:
            raise self.exc(f"injected failure at view {i}")
        return super()._read_view(i)


def _encode(kind):
    def run(btf, path):
        if kind == "pwt":
            from encoder.pwt import Target, encode_pwt
            encode_pwt(btf, path, target=Target("ratio", 0.5), depth=1, max_degree=2,
                       progress=False)
        elif kind == "pca":
            from encoder.pca import encode_pca
            encode_pca(btf, path, components=2, progress=False)
        else:
            from encoder.ptm import encode_ptm
            encode_ptm(btf, path, kind=kind, progress=False)
    return run


WRITERS = {
    "rbtf": ("out.rbtf", lambda b, p: write_btf(b, p)),
    "dfmf": ("out.btf", lambda b, p: write_btf(b, p, components=2, progress=False)),
    "zip": ("out.zip", lambda b, p: write_btf(b, p, image_format="png")),
    "folder": ("outdir", lambda b, p: write_btf(b, p)),
    "pwt": ("out.pwt", _encode("pwt")),
    "ptm-rgb": ("out.pwt", _encode("ptm-rgb")),
    "pca": ("out.pwt", _encode("pca")),
}


# ---------------------------------------------------------------------------
# interrupted writes
# ---------------------------------------------------------------------------
@pytest.mark.parametrize("k", [0, 3, 6])
@pytest.mark.parametrize("writer", sorted(WRITERS))
def test_exception_at_view_k_leaves_no_output(tmp_path, writer, k):
    name, write = WRITERS[writer]
    out = str(tmp_path / name)
    before = listing(tmp_path)
    with pytest.raises(RuntimeError, match=f"injected failure at view {k}"):
        write(Failing(small(), k), out)
    assert listing(tmp_path) == before          # no output, no temporary file


def _snapshot(path):
    if os.path.isdir(path):
        return {os.path.relpath(os.path.join(d, f), path): open(os.path.join(d, f), "rb").read()
                for d, _, fs in os.walk(path) for f in fs}
    return open(path, "rb").read()


@pytest.mark.parametrize("writer", ["rbtf", "pwt", "folder"])
def test_failed_write_keeps_the_previous_output(tmp_path, writer):
    name, write = WRITERS[writer]
    out = str(tmp_path / name)
    write(small(), out)
    old = _snapshot(out)
    with pytest.raises(KeyboardInterrupt):
        write(Failing(small(), 2, KeyboardInterrupt), out)
    assert _snapshot(out) == old and listing(tmp_path) == [name]
    open_btf(out).view(6)


class _FlakyDisk:
    """A read-only file object that fails with EIO from byte ``bad`` on."""

    def __init__(self, f, bad):
        self._f, self._bad = f, bad

    def read(self, n=-1):
        if self._f.tell() + max(n, 1) > self._bad:
            raise OSError(errno.EIO, os.strerror(errno.EIO))
        return self._f.read(n)

    def __getattr__(self, name):
        return getattr(self._f, name)


@pytest.mark.parametrize("k", [0, 4])
def test_read_error_at_view_k_names_the_input_and_never_touches_it(tmp_path, k):
    src = str(tmp_path / "in.rbtf")
    write_btf(small(), src)
    st = state(src)
    for out in ("o.zip", "o.btf", "o.pwt"):
        r = open_btf(src)
        r._c.fh = _FlakyDisk(r._c.fh, r._c.table[k][0] + 10)   # the container reader's file
        with pytest.raises(BTFError) as e:
            if out.endswith(".pwt"):
                _encode("ptm-rgb")(r, str(tmp_path / out))
            else:
                write_btf(r, str(tmp_path / out), **({"progress": False} if out.endswith(".btf") else {}))
        assert str(e.value) == f"{src}: view {k} cannot be read (Input/output error)"
    assert listing(tmp_path) == ["in.rbtf"] and state(src) == st
    # a successful conversion reads the input only, and refuses to overwrite it
    write_btf(open_btf(src), str(tmp_path / "ok.zip"), image_format="png")
    with pytest.raises(BTFError, match="overwrite the input"):
        write_btf(open_btf(src), src)
    assert state(src) == st


@pytest.mark.parametrize("module,out,extra,k", [
    ("encoder.cli.convert", "o.zip", ["--image-format", "png"], 1),
    ("encoder.cli.convert", "o.btf", ["--components", "2"], 6),
    ("encoder.cli.encode", "o.pwt", ["--kind", "ptm-rgb"], 3),
    ("encoder.cli.encode", "o2.pwt", ["--depth", "1", "--max-degree", "2"], 6),
])
def test_sigint_in_a_real_process_leaves_no_output(tmp_path, module, out, extra, k):
    src = str(tmp_path / "in.rbtf")
    write_btf(small(), src)
    st = state(src)
    rc, err = interrupt_slow_writer(module, [src, "-o", tmp_path / out,
                                             "--quiet" if "encode" in module else "-q", *extra],
                                    signal.SIGINT, k, tmp_path)
    assert rc == 130, err
    assert "interrupted; no partial output was left" in err
    assert listing(tmp_path) == ["in.rbtf"] and state(src) == st


# ---------------------------------------------------------------------------
# full / unwritable output locations
# ---------------------------------------------------------------------------
class _FullFile:
    """A file object whose writes fail with ENOSPC once ``room`` bytes are used."""

    def __init__(self, f, room):
        self._f, self._room = f, room

    def write(self, b):
        if len(b) > self._room:
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        self._room -= len(b)
        return self._f.write(b)

    def __getattr__(self, name):
        return getattr(self._f, name)

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self._f.close()


@pytest.mark.parametrize("room", [0, 300])
@pytest.mark.parametrize("writer", sorted(WRITERS))
def test_disk_full_gives_a_clear_error_and_no_output(tmp_path, monkeypatch, writer, room):
    name, write = WRITERS[writer]
    out_dir = tmp_path / "out"
    out_dir.mkdir()
    real_open = builtins.open

    def full_open(file, mode="r", *a, **kw):
        f = real_open(file, mode, *a, **kw)
        inside = isinstance(file, (str, os.PathLike)) and \
            os.path.abspath(os.fspath(file)).startswith(str(out_dir))
        if inside and any(c in mode for c in "wax+"):
            return _FullFile(f, room)
        return f
    btf = small()
    btf.view(0)
    monkeypatch.setattr(builtins, "open", full_open)
    monkeypatch.setattr(io, "open", full_open)
    with pytest.raises(BTFError) as e:
        write(btf, str(out_dir / name))
    monkeypatch.undo()
    assert "No space left on device" in str(e.value) and name in str(e.value)
    assert listing(out_dir) == []


def test_file_size_limit_in_a_real_process(tmp_path):
    src = str(tmp_path / "in.rbtf")
    write_btf(small(), src)
    st = state(src)

    def limit():
        signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
        resource.setrlimit(resource.RLIMIT_FSIZE, (4096, 4096))
    r = subprocess.run([sys.executable, "-m", "encoder.cli.convert", src, "-o",
                        str(tmp_path / "big.zip"), "--image-format", "png", "-q"],
                       capture_output=True, text=True, env=subprocess_env(), preexec_fn=limit,
                       timeout=120)
    assert r.returncode == 2, r.stderr
    assert "big.zip: cannot write output: File too large" in r.stderr
    assert "Traceback" not in r.stderr
    assert listing(tmp_path) == ["in.rbtf"] and state(src) == st


def test_unwritable_locations(tmp_path, monkeypatch, capsys):
    from encoder.cli import convert
    b = small()
    with pytest.raises(BTFError, match="does not exist"):
        write_btf(b, str(tmp_path / "missing" / "x.rbtf"))
    (tmp_path / "afile").write_bytes(b"x")
    with pytest.raises(BTFError, match="does not exist"):
        write_btf(b, str(tmp_path / "afile" / "x.rbtf"))
    if os.geteuid() != 0:
        ro = tmp_path / "ro"
        ro.mkdir()
        ro.chmod(0o500)
        with pytest.raises(BTFError, match="not writable"):
            write_btf(b, str(ro / "x.rbtf"))
        ro.chmod(0o700)
    import tempfile

    def denied(*a, **kw):
        raise PermissionError(errno.EACCES, os.strerror(errno.EACCES))
    monkeypatch.setattr(tempfile, "mkstemp", denied)
    with pytest.raises(BTFError, match="cannot create output: Permission denied"):
        write_btf(b, str(tmp_path / "x.rbtf"))
    monkeypatch.undo()
    src = str(tmp_path / "in.rbtf")
    write_btf(b, src)
    with pytest.raises(SystemExit) as e:
        convert.main([src, "-o", str(tmp_path / "nope" / "o.rbtf"), "-q"])
    assert e.value.code == 2
    assert "error:" in capsys.readouterr().err


# ---------------------------------------------------------------------------
# NaN / Inf
# ---------------------------------------------------------------------------
BAD = {(1, 2, 3, 5, 0): float("nan"), (1, 6, 7, 0, 2): float("inf"),
       (4, 0, 0, 0, 1): -float("inf")}          # (view, light, y, x, channel)


class Unchecked(FunctionBTF):
    """Skips the finiteness check, to write files that hold NaN / Inf."""

    def view(self, i):
        return self._read_view(i)


def holes_btf():
    src = small()

    def fn(i):
        a = C.to_numpy(src.view(i)).copy()
        for (v, l, y, x, c), val in BAD.items():
            if v == i:
                a[l, y, x, c] = val
        return C.from_numpy(a)
    return Unchecked(fn, src.view_dirs, src.light_dirs, 8, 8, name="holes"), src


def test_nan_is_refused_with_its_location(tmp_path):
    b, _ = holes_btf()
    p = str(tmp_path / "holes.rbtf")
    rawbtf.write_rawbtf(b, p, dtype="float32")
    r = open_btf(p)
    r.view(0)
    with pytest.raises(BTFError) as e:
        r.view(1)
    msg = str(e.value)
    assert msg.startswith(p + ": view 1 (theta=40, phi=0) holds 2 NaN or Inf value(s)")
    assert "light 2 (theta=40, phi=60), texel x=5, y=3, channel 0" in msg
    with pytest.raises(BTFError, match=r"view 4 .* holds 1 NaN .* light 0 \(theta=0, phi=0\), "
                                       r"texel x=0, y=0, channel 1"):
        r.view(4)


@pytest.mark.parametrize("tool", ["convert", "encode"])
def test_cli_refuses_nan_or_sanitizes_with_a_count(tmp_path, capsys, tool):
    from encoder.cli import convert, encode
    b, clean = holes_btf()
    p = str(tmp_path / "holes.rbtf")
    rawbtf.write_rawbtf(b, p, dtype="float32")
    st = state(p)
    out = str(tmp_path / ("o.rbtf" if tool == "convert" else "o.pwt"))
    args = [p, "-o", out] + (["-q", "--dtype", "float32"] if tool == "convert"
                             else ["--quiet", "--kind", "pca", "--components", "7"])

    def call(argv):
        if tool == "convert":
            with pytest.raises(SystemExit) as e:
                convert.main(argv)
            return e.value.code
        return encode.main(argv)
    assert call(args) == 2
    err = capsys.readouterr().err
    assert f"error: {p}: view 1 (theta=40, phi=0) holds 2 NaN or Inf value(s)" in err
    assert "texel x=5, y=3" in err and not os.path.exists(out)
    assert call(args + ["--sanitize"]) == 0
    err = capsys.readouterr().err
    assert "--sanitize: replaced 3 NaN or Inf value(s) by 0 in 2 of 7 view(s)" in err
    r = open_btf(out)
    for v in (1, 4):
        got = C.to_numpy(r.view(v))
        want = C.to_numpy(clean.view(v)).copy()
        for (vv, l, y, x, c) in BAD:
            if vv == v:
                want[l, y, x, c] = 0.0
        tol = 0.0 if tool == "convert" else 0.02     # PCA with all 7 components, 8-bit images
        assert np.abs(got - want).max() <= tol + 1e-6
        for (vv, l, y, x, c) in BAD:
            if vv == v:
                assert abs(got[l, y, x, c]) <= tol + 1e-6
    assert state(p) == st


def test_sanitized_wrapper_counts_each_view_once():
    b, _ = holes_btf()
    s = SanitizedBTF(b)
    for _ in range(2):
        for i in range(s.n_views):
            s.view(i)
    assert s.replaced == {0: 0, 1: 2, 2: 0, 3: 0, 4: 1, 5: 0, 6: 0} and s.total_replaced == 3
    assert s.path is None and s.n_lights == 7


# ---------------------------------------------------------------------------
# degenerate shapes and inconsistent tables
# ---------------------------------------------------------------------------
def _rbtf_with_header(path, mutate):
    """Write a valid .rbtf, then rewrite its header through ``mutate(dict)`` (CRCs and view
    table recomputed: conftest.split_container / join_container)."""
    write_btf(small(), path)
    magic, version, header, blocks = split_container(open(path, "rb").read(), 7)
    h = json.loads(header)
    mutate(h)
    open(path, "wb").write(join_container(magic, version, json.dumps(h).encode(), blocks))
    return path


def test_zero_size_images(tmp_path):
    d = Directions((0.0,), (0.0,))
    for w, h in ((0, 4), (4, 0), (0, 0)):
        with pytest.raises(BTFError, match="is empty"):
            FunctionBTF(lambda i: C.zeros((1, h, w, 3)), d, d, w, h)
    p = _rbtf_with_header(str(tmp_path / "z.rbtf"), lambda h: h.update(width=0))
    with pytest.raises(BTFError, match="z.rbtf: invalid image size 0 x 8"):
        open_btf(p)
    from pwt_mitsuba.formats.images import image_info
    png0 = b"\x89PNG\r\n\x1a\n\0\0\0\rIHDR" + struct.pack(">II", 0, 3) + b"\x08\x02\0\0\0"
    with pytest.raises(BTFError, match="invalid size 0 x 3"):
        image_info(png0, path="set.zip", member="a tl000 pl000 tv000 pv000.png")


def _one(n_views, n_lights, w=8, h=8):
    v = Directions((0.0,), (0.0,)) if n_views == 1 else Directions.from_rings(
        ((0.0, 1, 0.0), (40.0, n_views - 1, 0.0)))
    lt = Directions((0.0,), (0.0,)) if n_lights == 1 else Directions.from_rings(
        ((0.0, 1, 0.0), (40.0, n_lights - 1, 0.0)))
    x = np.arange(n_lights * h * w * 3, dtype=np.float32).reshape(n_lights, h, w, 3)
    views = [C.from_numpy(0.2 + 0.5 * np.sin(x * 0.37 + i) ** 2) for i in range(n_views)]
    return TensorBTF(views, v, lt, name="one")


@pytest.mark.parametrize("shape", [(1, 1), (1, 7), (3, 1)])
def test_one_view_or_one_light_round_trips(tmp_path, shape):
    b = _one(*shape)
    tol = {"o.rbtf": 4e-4, "o.btf": 2e-3, "o.zip": 6e-3, "odir": 4e-4}   # half: 2**-11 relative
    for name, opts in (("o.rbtf", {}), ("o.btf", {"components": 3, "dtype": "float32",
                                                  "progress": False}),
                       ("o.zip", {"image_format": "png"}), ("odir", {})):
        p = str(tmp_path / name)
        write_btf(b, p, **opts)
        r = open_btf(p)
        assert (r.n_views, r.n_lights, r.width, r.height) == (*shape, 8, 8)
        for i in range(r.n_views):
            err = np.abs(C.to_numpy(r.view(i)) - C.to_numpy(b.view(i))).max()
            assert err <= tol[name], (name, i, err)


def test_one_view_or_one_light_encodes(tmp_path):
    from encoder.pca import encode_pca
    from encoder.ptm import encode_ptm
    from encoder.pwt import Target, encode_pwt
    one_light = _one(3, 1)
    with pytest.raises(BTFError, match="a PTM needs at least 6 lights, the table has 1"):
        encode_ptm(one_light, str(tmp_path / "p.pwt"), progress=False)
    rep = encode_pca(one_light, str(tmp_path / "c.pwt"), components=1, progress=False)
    r = open_btf(rep["path"])
    assert np.abs(C.to_numpy(r.view(2)) - C.to_numpy(one_light.view(2))).max() < 5e-3
    one_view = _one(1, 7)
    rep = encode_pwt(one_view, str(tmp_path / "w.pwt"), target=Target("ratio", 1.0), depth=1,
                     max_degree=2, progress=False)
    r = open_btf(rep["path"])
    assert r.n_views == 1 and abs(rep["rmse"] - float(np.sqrt(np.mean(
        (C.to_numpy(r.view(0)) - C.to_numpy(one_view.view(0))) ** 2)))) < 1e-4
    rep = encode_ptm(one_view, str(tmp_path / "p1.pwt"), progress=False)
    assert open_btf(rep["path"]).n_views == 1


def test_inconsistent_direction_tables(tmp_path):
    with pytest.raises(BTFError, match="3 thetas but 2 phis"):
        Directions((0.0, 10.0, 20.0), (0.0, 0.0))
    with pytest.raises(BTFError, match="theta=95.0 deg outside"):
        Directions((0.0, 95.0), (0.0, 0.0))
    d7, d5 = Directions.from_rings(RINGS), Directions.from_rings(((0.0, 1, 0.0), (30.0, 4, 0.0)))
    b = FunctionBTF(lambda i: C.zeros((5, 8, 8, 3)), d7, d7, 8, 8)   # 5 lights, table has 7
    with pytest.raises(BTFError, match=r"view 0 decodes to shape \(5, 8, 8, 3\), "
                                       r"expected \(7, 8, 8, 3\)"):
        b.view(0)
    with pytest.raises(BTFError, match="2 view tensors for 5 view directions"):
        TensorBTF([C.zeros((7, 8, 8, 3))] * 2, d5, d7)
    p = _rbtf_with_header(str(tmp_path / "t.rbtf"),
                          lambda h: h["light_dirs"]["phi"].pop())
    with pytest.raises(BTFError, match="t.rbtf: direction table has 7 thetas but 6 phis"):
        open_btf(p)
    p = _rbtf_with_header(str(tmp_path / "v.rbtf"),
                          lambda h: h["view_dirs"].update(theta=[0.0] * 3, phi=[0.0] * 3))
    with pytest.raises(BTFError, match="v.rbtf: .*(view|truncated|outside)"):
        open_btf(p).view(2)
    # image sets: a missing (view, light) image is named
    p = str(tmp_path / "set")
    write_btf(small(), p)
    victim = sorted(os.path.join(dp, f) for dp, _, fs in os.walk(p) for f in fs)[9]
    os.remove(victim)
    with pytest.raises(BTFError, match=r"1 image\(s\) missing of the 7 views x 7 lights"):
        open_btf(p)
