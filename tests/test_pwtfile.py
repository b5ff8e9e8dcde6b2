"""The .pwt file (pwt_mitsuba/pwtfile.py): round trip through open_btf, the kind it
hands the blocks to, and clear errors on bad files."""

import os
import struct

import pytest

from pwt_mitsuba.errors import BTFError
from pwt_mitsuba.formats import open_btf
from pwt_mitsuba.pwtfile import MAGIC, VERSION, open_pwt, sniff, write_pwt
from encoder.pwt import Target, encode_pwt
from conftest import glossy_btf


@pytest.fixture(scope="module")
def pwt_file(tmp_path_factory):
    p = tmp_path_factory.mktemp("pwt") / "g.pwt"
    encode_pwt(glossy_btf(size=16, n_views=2), p, target=Target("psnr", 28.0), depth=1,
               max_degree=4, progress=False)
    return p


def test_open_btf_detects_pwt(pwt_file):
    b = open_btf(pwt_file)
    assert b.format == "pwt" and b.kind.name == "pwt" and b.view(1).shape == (b.n_lights, 16, 16, 3)
    s = b.summary()
    assert s["bytes"] == pwt_file.stat().st_size and s["wavelet"] == "cdf97"
    assert s["kind"] == "pwt" and s["format_version"] == b.version == VERSION


def test_nonzero_planes_are_those_of_the_reconstruction(pwt_file):
    """The plugin finds its planes from the quantised bands (no reconstruction):
    they must be exactly the non-zero planes of the decoded coefficients."""
    import drjit as dr
    from pwt_mitsuba import compute as C
    with open_pwt(pwt_file) as f:
        some_zero = False
        for i in range(f.n_views):
            c = f.kind.coefficients(i)                        # [n_funcs, 3, H, W]
            n = c.shape[0] * 3
            m = dr.max(dr.abs(C.TensorXf(c.array, shape=(n, f.height * f.width))), axis=1)
            want = [k for k, x in enumerate(m.array) if float(x) > 0.0]
            assert f.kind.nonzero_planes(i) == want
            some_zero |= len(want) < n
        assert some_zero                                      # pruning left zero planes


def _write(tmp_path, data):
    p = tmp_path / "bad.pwt"
    p.write_bytes(data)
    return p


def test_truncated_files(tmp_path, pwt_file):
    data = pwt_file.read_bytes()
    for n in (4, 12, 40, len(data) // 2, len(data) - 1):
        with pytest.raises(BTFError, match="truncated"):
            open_pwt(_write(tmp_path, data[:n])).view(1)


def test_corrupt_bytes(tmp_path, pwt_file):
    data = bytearray(pwt_file.read_bytes())
    hlen = struct.unpack_from("<I", data, 12)[0]
    for pos, what in ((20, "header checksum"), (16 + hlen + 10, "view table checksum"),
                      (len(data) - 5, "view 1 checksum")):
        bad = bytearray(data)
        bad[pos] ^= 0x55
        with pytest.raises(BTFError, match=what):
            b = open_pwt(_write(tmp_path, bytes(bad)))
            b.view(1)


def test_future_version_and_wrong_magic(tmp_path, pwt_file):
    data = bytearray(pwt_file.read_bytes())
    struct.pack_into("<I", data, 8, VERSION + 1)
    with pytest.raises(BTFError, match="newer than this reader"):
        open_pwt(_write(tmp_path, bytes(data)))
    bad = _write(tmp_path, b"XXXXXXXX" + bytes(data[8:]))
    with pytest.raises(BTFError, match="not a .pwt") as e:
        open_pwt(bad)
    assert str(e.value) == f"{bad}: not a .pwt file (signature b'XXXXXXXX')"


def test_written_files_start_with_the_documented_signature(pwt_file):
    """docs/format.md: 8 bytes PWTFILE\\0, then the u32 format version; ``sniff`` (what
    open_btf detects .pwt files by) accepts exactly that signature."""
    data = pwt_file.read_bytes()
    assert data[:8] == b"PWTFILE\x00" == MAGIC
    assert struct.unpack_from("<I", data, 8) == (VERSION,) == (2,)
    assert sniff(str(pwt_file), data[:64])
    for head in (b"PWTRBTF\x00" + data[8:64], b"PWTFILE\x01" + data[8:64], b"", None):
        assert not sniff("x", head)


def test_write_pwt_refuses_an_unknown_kind_and_writes_nothing(tmp_path):
    from pwt_mitsuba.directions import Directions
    from pwt_mitsuba.kinds import ptm_header
    d = Directions((0.0,), (0.0,))
    hdr = ptm_header(name="x", width=1, height=1, view_dirs=d, light_dirs=d)
    hdr["kind"] = "brdf"
    p = tmp_path / "x.pwt"
    with pytest.raises(BTFError, match="unknown .pwt kind 'brdf'") as e:
        write_pwt(p, hdr, [b""])
    assert str(p) in str(e.value) and not p.exists()


def test_huge_texels_all_pruned_is_refused_by_open_pwt_and_pwt_info(tmp_path):
    """Issue 15: 32768 x 32768 texels, every subband pruned (301 bytes) used to segfault.
    Under 2 GiB of address space (RLIMIT_AS, in a child: a crash fails the test) open_pwt
    raises BTFError naming the file and pwt-info prints one line and exits 2."""
    from test_fuzz import ATTACKS, run_capped
    gen, match = ATTACKS["pwt-huge-texels"]
    p = gen(None, str(tmp_path))
    assert os.path.getsize(p) < 1024
    r = run_capped("try:\n"
                   "    open_pwt(sys.argv[1])\n"
                   "    print('OPENED')\n"
                   "except BTFError as e:\n"
                   "    print('BTFError', e)\n", p,
                   imports="from pwt_mitsuba.pwtfile import open_pwt\n"
                           "from pwt_mitsuba.errors import BTFError\n")
    assert r.returncode == 0, r.stderr[-2000:]
    assert r.stdout.startswith(f"BTFError {p}: ") and match in r.stdout, r.stdout
    r = run_capped("sys.exit(main(sys.argv[1:]))\n", p,
                   imports="from encoder.cli.info import main\n")
    assert r.returncode == 2, r.stderr[-2000:]
    assert r.stderr.count("\n") == 1 and r.stderr.startswith(f"error: {p}: "), r.stderr
    assert match in r.stderr
