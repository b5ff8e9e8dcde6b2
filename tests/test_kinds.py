"""pwt_mitsuba.kinds: one class per .pwt kind (header and block writers, header fields,
plane layout, light basis); the container sizes of these files are in test_container."""

from __future__ import annotations

import math
import os

import pytest

from pwt_mitsuba import compute as C
from pwt_mitsuba import kinds
from pwt_mitsuba.container import write_container
from pwt_mitsuba.directions import Directions
from pwt_mitsuba.errors import BTFError
from pwt_mitsuba.planes import plane_layout, tabulated_functions, view_planes
from pwt_mitsuba.kinds import (
    pca_block,
    pca_header,
    ptm_block,
    ptm_header,
    pwt_block,
    pwt_header,
)
from pwt_mitsuba.pwtfile import MAGIC, VERSION, header_bytes, open_pwt, write_pwt

W, H = 4, 2
DIRS = Directions.from_rings(((0.0, 1, 0.0), (30.0, 4, 0.0), (60.0, 4, 45.0)))
NL = len(DIRS)
#: a non-trivial (invertible, mixing) degree-1 basis matrix T: 3 monomials x 3 functions
T = [[1.0, 0.5, 0.0], [0.0, 2.0, -1.0], [0.25, 0.0, 3.0]]


def _write(tmp_path, name, hdr, blocks):
    p = os.path.join(tmp_path, name)
    write_pwt(p, hdr, blocks)
    return p


def _files(tmp_path):
    """One small file of each kind, written with the kinds' writers."""
    hw = W * H
    common = dict(width=W, height=H, view_dirs=DIRS, light_dirs=DIRS)
    out = {}
    out["ptm-rgb"] = _write(tmp_path, "r.pwt", ptm_header(name="r", kind="ptm-rgb", **common),
                            [ptm_block([0.01] * 6, [3] * 6, bytes(range(18 * hw)))] * NL)
    out["ptm-lrgb"] = _write(tmp_path, "l.pwt", ptm_header(name="l", kind="ptm-lrgb", **common),
                             [ptm_block([0.01] * 6, [3] * 6, bytes(range(6 * hw)), rgb_scale=2.0,
                                        rgb_bytes=bytes(range(100, 100 + 3 * hw)))] * NL)
    k = 2
    out["pca"] = _write(tmp_path, "p.pwt", pca_header(name="p", components=k, **common),
                        [pca_block([0.01] * (k + 1), [0.1] * (k + 1),
                                   [0.5 * (j % 3) for j in range(NL * k)],
                                   bytes(range(3 * (k + 1) * hw)))] * NL)
    hdr = pwt_header(name="w", wavelet="haar", depth=0, max_degree=1, basis=T, shells=[1, 2],
                     step=0.5, subband_scale=[1.0], bits=8, pca_max=1, **common)
    func = [[(j * 1000) % 30000 + 1 for j in range(NL)]]
    # subband 0: channels 0, 1 polynomial up to degree 1 (3 functions), channel 2 tabulated
    planes = bytes((3 * 2 + 1) * hw)
    out["pwt"] = _write(tmp_path, "w.pwt", hdr,
                        [pwt_block([1, 1, -1], planes, pca=[0, 0, 1], functions=func)] * NL)
    return out


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    return _files(str(tmp_path_factory.mktemp("kinds")))


def test_kind_classes_and_names():
    assert kinds.KINDS == ("pwt", "ptm-rgb", "ptm-lrgb", "pca")
    for name, cls in kinds.KIND_CLASSES.items():
        assert cls.name == name and issubclass(cls, kinds.Kind)
        # every kind implements the methods the reader and the plugin call
        for meth in ("eval_view", "view_planes", "render_basis", "n_basis_planes"):
            assert getattr(cls, meth) is not getattr(kinds.Kind, meth), (name, meth)


@pytest.mark.parametrize("kind,n_basis,n_colour,n_planes",
                         [("pwt", 3 + 1, 3, 12), ("ptm-rgb", 6, 3, 18), ("ptm-lrgb", 6, 1, 9),
                          ("pca", 2 + 1, 3, 9)])
def test_plane_layout(files, kind, n_basis, n_colour, n_planes):
    f = open_pwt(files[kind])
    assert isinstance(f.kind, kinds.KIND_CLASSES[kind]) and f.kind.name == kind
    lay = plane_layout(f)
    assert lay == {"kind": kind, "n_basis": n_basis, "n_colour": n_colour, "n_planes": n_planes}
    assert view_planes(f, 1).shape == (n_planes, H, W)


def test_ptm_planes_decode_scale_bias(files):
    f = open_pwt(files["ptm-rgb"])
    t = C.to_numpy(view_planes(f, 0).array).reshape(6, 3, H * W)
    hw = H * W
    for k, ch, tx in ((0, 0, 0), (5, 2, hw - 1), (3, 1, 2)):
        byte = (ch * hw + tx) * 6 + k          # stored [channel][texel][6]
        assert t[k, ch, tx] == pytest.approx(0.01 * (byte - 3), rel=1e-5)
    f = open_pwt(files["ptm-lrgb"])
    t = C.to_numpy(view_planes(f, 0).array).reshape(9, hw)
    assert t[2, 1] == pytest.approx(0.01 * (1 * 6 + 2 - 3), rel=1e-5)
    assert t[6 + 1, 3] == pytest.approx((100 + 3 * 3 + 1) * 2.0 / 255, rel=1e-5)
    assert f.kind.always_stored == (6, 7, 8)


def test_header_fields_are_the_kinds(files):
    f = open_pwt(files["pwt"])
    k = f.kind
    assert (k.depth, k.max_degree, k.pca_max, k.n_funcs, k.cum) == (0, 1, 1, 4, [0, 1, 3])
    assert k.basis == T and k.render_wavelet == "haar"
    assert f.summary()["pca_max"] == 1
    p = open_pwt(files["pca"])
    assert p.kind.components == 2
    assert p.kind.fixed_size == kinds.PCAKind.block_bytes(2, NL, W * H)
    with pytest.raises(AttributeError):
        _ = p.kind.depth
    assert "depth" not in p.summary()
    for name in ("depth", "components", "spec", "coefficients"):   # nothing forwarded
        assert not hasattr(f, name) and not hasattr(p, name)


def test_tabulated_functions(files):
    K, w = tabulated_functions(open_pwt(files["pca"]), 0)
    assert K == 2 and w == pytest.approx([0.5 * (j % 3) for j in range(NL * 2)])
    assert tabulated_functions(open_pwt(files["ptm-rgb"]), 0) == (0, [])
    f = open_pwt(files["pwt"])
    K, w = tabulated_functions(f, 0)
    assert K == 1 and len(w) == NL
    assert math.fsum(x * x for x in w) == pytest.approx(1.0)   # orthonormal over the lights


def test_file_side_basis_matches_the_formulas(files):
    dirs = Directions([0.0, 20.0, 47.0, 75.0], [0.0, 30.0, 200.0, 310.0])
    ptm = open_pwt(files["ptm-rgb"]).kind.poly_rows(dirs)
    for (x, y, _), row in zip(dirs.xyz(), ptm):
        assert row == pytest.approx([x * x, y * y, x * y, x, y, 1.0])
    pwt = open_pwt(files["pwt"]).kind.poly_rows(dirs)
    for (u, v), row in zip(dirs.paraboloid(), pwt):
        mono = [1.0, u, v]
        assert row == pytest.approx([sum(mono[t] * T[t][k] for t in range(3)) for k in range(3)])


def test_render_basis_matches_the_formulas(files):
    import mitsuba as mi
    mi.set_variant("scalar_rgb")
    dirs = Directions([0.0, 20.0, 47.0, 75.0], [0.0, 30.0, 200.0, 310.0])
    specs = {k: open_pwt(p).kind for k, p in files.items()}
    for (u, v), (x, y, _) in zip(dirs.paraboloid(), dirs.xyz()):
        b = [float(c) for c in specs["ptm-rgb"].render_basis(mi.Float(u), mi.Float(v))]
        assert b == pytest.approx([x * x, y * y, x * y, x, y, 1.0], abs=1e-6)
        b = [float(c) for c in specs["ptm-lrgb"].render_basis(mi.Float(u), mi.Float(v))]
        assert b == pytest.approx([x * x, y * y, x * y, x, y, 1.0], abs=1e-6)
        b = [float(c) for c in specs["pwt"].render_basis(mi.Float(u), mi.Float(v))]
        mono = [1.0, u, v]
        assert b == pytest.approx([sum(mono[t] * T[t][k] for t in range(3)) for k in range(3)],
                                  abs=1e-6)
        assert [float(c) for c in specs["pca"].render_basis(mi.Float(u), mi.Float(v))] == [1.0]


def test_plane_factors_and_texel_value(files):
    import mitsuba as mi
    mi.set_variant("scalar_rgb")
    specs = {k: open_pwt(p).kind for k, p in files.items()}
    b = [10.0, 20.0, 30.0, 40.0, 50.0, 60.0]
    assert specs["ptm-rgb"].plane_factors([0, 4, 17], b) == [(0, 10.0), (1, 20.0), (2, 60.0)]
    assert specs["ptm-lrgb"].plane_factors([0, 5, 6, 8], b) == \
        [(0, 10.0), (0, 60.0), (1, 1.0), (3, 1.0)]
    assert specs["pca"].plane_factors([3, 8], b) == [(0, 20.0), (2, 30.0)]

    def accumulate(acc, vi, wv, bv):                 # fake lookup: channel j of view vi
        for j in range(len(acc)):
            acc[j] += wv * (vi + 1) * (j + 1)
    views = ((0, 0.5), (1, 0.25), (2, 0.25))
    v = specs["ptm-rgb"].texel_value(views, b, accumulate, None)
    s = 0.5 * 1 + 0.25 * 2 + 0.25 * 3
    assert [v[c] for c in range(3)] == pytest.approx([s, 2 * s, 3 * s])
    v = specs["pwt"].texel_value(views, b, accumulate, lambda vi: [0.0])
    opp = [s, 2 * s, 3 * s]
    want = [sum(kinds.OPPONENT[j][c] * opp[j] for j in range(3)) for c in range(3)]
    assert [v[c] for c in range(3)] == pytest.approx(want)
    v = specs["ptm-lrgb"].texel_value(views, b, accumulate, None)   # per view: L * rgb
    want = [sum(w * (vi + 1) * (vi + 1) * (c + 2) for vi, w in views) for c in range(3)]
    assert [v[c] for c in range(3)] == pytest.approx(want)


def test_unknown_kind_names_the_file(tmp_path):
    p = str(tmp_path / "odd.pwt")
    hdr = ptm_header(name="x", width=W, height=H, view_dirs=DIRS, light_dirs=DIRS)
    hdr["kind"] = "brdf"
    write_container(p, MAGIC, VERSION, header_bytes(hdr), [b""] * NL, NL)
    with pytest.raises(BTFError, match="unknown .pwt kind 'brdf'") as e:
        open_pwt(p)
    assert p in str(e.value)
    with pytest.raises(BTFError, match="unknown .pwt kind"):
        write_pwt(p, hdr, [])
    with pytest.raises(BTFError, match="x.pwt.*unknown .pwt kind \\['pwt'\\]"):
        kinds.kind_class("x.pwt", ["pwt"])
