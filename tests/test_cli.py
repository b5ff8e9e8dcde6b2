"""The format tools pwt-info and pwt-convert on every format (safe outputs: tests/test_atomic.py)."""

from __future__ import annotations

import json
import os

import pytest

from conftest import make_btf, max_abs_diff
from pwt_mitsuba.formats import open_btf, write_btf



# -- tools --------------------------------------------------------------------------------------
def test_info_and_convert_cli(tmp_path, capsys):
    from encoder.cli import convert, info
    src = tmp_path / "a.rbtf"
    write_btf(make_btf(width=5, height=3), str(src), dtype="float32")
    with pytest.raises(SystemExit) as e:
        info.main([str(src), "--json"])
    assert e.value.code == 0
    s = json.loads(capsys.readouterr().out)
    assert s["format"] == "rawbtf"
    assert (s["width"], s["height"], s["n_views"], s["n_lights"]) == (5, 3, 9, 9)
    assert s["bytes"] == os.path.getsize(src)
    lo, hi = s["value_range"]
    assert 0.15 - 1e-6 <= lo < 0.2 and 1.0 < hi <= 1.33 + 1e-6   # analytic bounds of make_btf
    dst = tmp_path / "b.rbtf"
    with pytest.raises(SystemExit) as e:
        convert.main([str(src), "-o", str(dst), "--dtype", "float16", "-q"])
    assert e.value.code == 0
    a, b = open_btf(str(src)), open_btf(str(dst))
    assert b.meta == a.meta and max_abs_diff(a.view(3), b.view(3)) < 1e-3
    # a bad input gives one clear line and exit status 2
    (tmp_path / "bad.rbtf").write_bytes(b"PWTRBTF\x00garbage")
    with pytest.raises(SystemExit) as e:
        info.main([str(tmp_path / "bad.rbtf")])
    assert e.value.code == 2
    err = capsys.readouterr().err
    assert "bad.rbtf" in err and "Traceback" not in err


@pytest.mark.parametrize("ext,opts", [(".rbtf", {}), (".zip", {"image_format": "png"}),
                                      ("", {}), (".btf", {"components": 4}), (".pwt", None)])
def test_info_on_every_format(tmp_path, capsys, ext, opts):
    """``pwt-info --json`` on each format reports the same sizes and its own format name."""
    from encoder.cli import info
    b = make_btf(width=4, height=4)
    path = str(tmp_path / f"x{ext}" if ext else tmp_path / "folder")
    if opts is None:
        from encoder.ptm import encode_ptm
        encode_ptm(b, path, progress=False)
    else:
        write_btf(b, path, **opts)
    with pytest.raises(SystemExit) as e:
        info.main([path, "--json"])
    assert e.value.code == 0
    s = json.loads(capsys.readouterr().out)
    want = {".rbtf": "rawbtf", ".zip": "ubo2003-zip", "": "image-folder", ".btf": "ubo2014-dfmf",
            ".pwt": "pwt"}[ext]
    assert s["format"] == want
    assert (s["width"], s["height"], s["n_views"], s["n_lights"]) == (4, 4, 9, 9)
    assert s["bytes"] > 0 and s["value_range"][1] > s["value_range"][0] >= -0.05


def test_encode_cli_choices_come_from_the_registries(tmp_path, capsys):
    """pwt-encode: --kind from pwt_mitsuba.kinds.KINDS (each with its encoder), --basis and
    each basis's size flag from encoder.pwt.bases."""
    from encoder.cli import encode
    from encoder.pwt.bases import BASES, BASIS_MODES
    from pwt_mitsuba.kinds import KINDS
    assert set(encode.ENCODERS) == set(KINDS)
    actions = {a.dest: a for a in encode._parser()._actions}
    assert tuple(actions["kind"].choices) == KINDS
    assert tuple(actions["basis"].choices) == BASIS_MODES
    assert all(cls.option in actions for cls in BASES.values())
    src = tmp_path / "a.rbtf"
    write_btf(make_btf(width=4, height=4), str(src), dtype="float32")
    for args, message in ((["--max-degree", "two"],
                           "--max-degree must be an integer or 'auto', got 'two'"),
                          (["--kind", "ptm-rgb", "--psnr", "30"],
                           "--psnr applies to --kind pwt only; ptm-rgb has a fixed size")):
        with pytest.raises(SystemExit) as e:
            encode.main([str(src), "-o", str(tmp_path / "a.pwt"), *args])
        assert e.value.code == 2 and message in capsys.readouterr().err
    assert not (tmp_path / "a.pwt").exists()
