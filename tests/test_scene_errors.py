"""Scene-level mistakes as one line (encoder/scene_errors.py, encoder/render.py): every error
a user can cause through a scene file, an ``<include>``, ``-D`` values or the render itself
gives ``error: SCENE (place): cause`` and exit status 2 in ``pwt-render`` and
``pwt-compare``; ``--debug`` / ``PWT_DEBUG=1`` add the full text."""

from __future__ import annotations

import os

import pytest

from conftest import cli
from test_faults import small
from encoder.scene_errors import one_line
from pwt_mitsuba.formats import write_btf

# -- the messages Mitsuba 3.9 gives (captured), as one line --------------------------------
_TB = ('Traceback (most recent call last):\n  File "/x/pwt_mitsuba/plugins/__init__.py", '
       'line 45, in <lambda>\n  File "/x/pwt_mitsuba/limits.py", line 147, in check\n')


@pytest.mark.parametrize("message,want", [
    ('[parser.cpp:1087] Parsing of XML file "/s/a.xml" failed: Start-end tags mismatch '
     '(line 10, col 1)', '/s/a.xml (line 10, col 1): XML syntax error: Start-end tags mismatch'),
    ('[parser.cpp:1718] At /s/a.xml (line 5, col 6): failed to instantiate shape plugin of '
     'type "nope": [PluginManager] Plugin "nope" not found!',
     '/s/a.xml (line 5, col 6, shape "nope"): Plugin "nope" not found!'),
    ('[parser.cpp:451] Error while loading /s/a.xml (line 6, col 6): while processing '
     '<include>:\n[parser.cpp:451] Error while loading /s/a.xml (line 6, col 6): included '
     'file "inc.xml" not found', '/s/a.xml (line 6, col 6): included file "inc.xml" not found'),
    ('[parser.cpp:451] Error while loading /s/a.xml (line 4, col 30): undefined parameter: '
     '$nothere', '/s/a.xml (line 4, col 30): undefined parameter: $nothere'),
    ('[parser.cpp:444] While loading /s/a.xml (line 6, col 6): Found 1 unreferenced property '
     'in emitter plugin of type "constant":\n  - float "bogus": 1',
     '/s/a.xml (line 6, col 6): Found 1 unreferenced property in emitter plugin of type '
     '"constant": float "bogus": 1'),
    ('[parser.cpp:1718] At /s/inc.xml (line 1, col 25): failed to instantiate bsdf plugin of '
     'type "pwt": ' + _TB + 'BTFError: m/x.pwt: is not a regular file',
     '/s/a.xml (in /s/inc.xml, line 1, col 25, bsdf "pwt"): m/x.pwt: is not a regular file'),
    ('[parser.cpp:1718] At /s/a.xml (line 4, col 6): failed to instantiate bsdf plugin of '
     'type "pwt": ' + _TB + 'ZeroDivisionError: division by zero',
     '/s/a.xml (line 4, col 6, bsdf "pwt"): ZeroDivisionError: division by zero '
     '(an internal error: --debug shows the traceback)'),
    ('[parser.cpp:111] Found unused parameters:\n  - $bft=a.pwt\n  - $spp=4',
     '/s/a.xml: -D bft=a.pwt, -D spp=4: the scene has no parameters $bft, $spp'),
    ('No integrator specified! Add an integrator.', '/s/a.xml: No integrator specified! Add an '
     'integrator.'),
])
def test_one_line(message, want):
    assert one_line("/s/a.xml", message) == want
    assert "\n" not in one_line("/s/a.xml", message)


# -- through the command-line tools ---------------------------------------------------------
_SCENE = """<scene version="3.0.0">
    <default name="btf" value="mat.pwt"/>
    <default name="bsdf_type" value="pwt"/>
    INTEGRATOR
    <bsdf type="$bsdf_type" id="m"><string name="filename" value="$btf"/></bsdf>
    <shape type="rectangle"><ref id="m"/></shape>
    EXTRA
    <emitter type="constant"/>
    <sensor type="perspective">
        <transform name="to_world"><lookat origin="0,0,3" target="0,0,0" up="0,1,0"/></transform>
        <film type="hdrfilm"><integer name="width" value="4"/><integer name="height" value="4"/></film>
    </sensor>
</scene>
"""


def _scene(folder, name, integrator='<integrator type="path"/>', extra=""):
    p = folder / name
    p.write_text(_SCENE.replace("INTEGRATOR", integrator).replace("EXTRA", extra))
    return str(p)


@pytest.fixture(scope="module")
def material(tmp_path_factory):
    d = tmp_path_factory.mktemp("scene-errors")
    from encoder.ptm import encode_ptm
    src = str(d / "in.rbtf")
    write_btf(small(), src)
    encode_ptm(small(), str(d / "mat.pwt"), kind="ptm-rgb", progress=False)
    (d / "folder.pwt").mkdir()
    (d / "inc.xml").write_text('<scene version="3.0.0"><bsdf type="pwt" id="q">'
                               '<string name="filename" value="folder.pwt"/></bsdf></scene>')
    return d


def _cases(d):
    """(scene, -D values, the one line expected after 'error: ')."""
    ok = _scene(d, "ok.xml")
    dot = "folder.pwt"
    return [
        (ok, [f"btf={d / dot}"], f'{ok} (line 5, col 6, bsdf "pwt"): {d / dot}: is not a '
         f'regular file (a FIFO, device, socket or folder); refusing to read it'),
        (ok, [f"btf={d / 'missing.pwt'}"],
         f'{ok} (line 5, col 6, bsdf "pwt"): {d / "missing.pwt"}: pwt: file not found'),
        (ok, ["bft=x.pwt"], f"{ok}: -D bft=x.pwt: the scene has no parameter $bft"),
        (ok, ["bsdf_type=nope"], f'{ok} (line 5, col 6, bsdf "nope"): Plugin "nope" not found!'),
        (_scene(d, "noint.xml", integrator=""), [], f"{d / 'noint.xml'}: cannot render: No "
         f"integrator specified! Add an integrator in the scene description or provide an "
         f"integrator directly as argument."),
        (_scene(d, "inc.xml.scene.xml", extra='<include filename="inc.xml"/>'), [],
         f'{d / "inc.xml.scene.xml"} (in {d / "inc.xml"}, line 1, col 25, bsdf "pwt"): '
         f'{d / dot}: is not a regular file (a FIFO, device, socket or folder); refusing to '
         f'read it'),
        (_scene(d, "noinc.xml", extra='<include filename="gone.xml"/>'), [],
         f'{d / "noinc.xml"} (line 7, col 6): included file "gone.xml" not found'),
        (_scene(d, "syntax.xml", extra="<shape>"), [],
         f"{d / 'syntax.xml'} (line 13, col 3): XML syntax error: Start-end tags mismatch"),
    ]


def _error_lines(err):
    """stderr without Mitsuba's log lines (warnings carry colour codes)."""
    return [ln for ln in err.splitlines()
            if ln.strip() and "WARN" not in ln and ln.strip() != "\x1b[0m"]


def test_render_reports_each_scene_mistake_in_one_line(material, capsys):
    d = material
    for scene, defines, want in _cases(d):
        args = [scene, "--variant", "scalar_rgb", "--spp", "1", "-o", str(d / "o.exr")]
        for kv in defines:
            args += ["-D", kv]
        rc, err = cli("render", args, capsys)
        lines = _error_lines(err)
        assert rc == 2 and lines == [f"error: {want}"], (scene, defines, err)
        assert not os.path.exists(d / "o.exr")


def test_compare_reports_a_scene_mistake_before_encoding(material, capsys):
    d = material
    cases = _cases(d)
    for scene, defines, want in [cases[i] for i in (2, 4, 5, 6, 7)]:   # compare sets $btf
        out = d / "report"
        args = ["--btf", str(d / "in.rbtf"), "--scene", scene, "--variant", "scalar_rgb",
                "--spp", "1", "--no-dfmf", "-o", str(out), "-q"]
        for kv in defines:
            args += ["-D", kv]
        rc, err = cli("compare", args, capsys)
        assert rc == 2 and _error_lines(err) == [f"error: {want}"], (scene, err)
        assert not os.path.exists(out)        # nothing encoded, the new folder removed


def test_debug_shows_the_traceback(material, capsys, monkeypatch):
    d = material
    monkeypatch.setenv("PWT_DEBUG", "0")      # restored after the test (--debug sets it)
    scene = _scene(d, "ok.xml")
    args = [scene, "--variant", "scalar_rgb", "-D", f"btf={d / 'folder.pwt'}", "-o",
            str(d / "o.exr")]
    rc, err = cli("render", args + ["--debug"], capsys)
    assert rc == 2 and "Traceback" in err and "check_regular_file" in err
    assert _error_lines(err)[-1].startswith(f'error: {scene} (line 5, col 6, bsdf "pwt")')
    monkeypatch.setenv("PWT_DEBUG", "0")
    rc, err = cli("render", args, capsys)
    assert rc == 2 and "Traceback" not in err
    monkeypatch.setenv("PWT_DEBUG", "1")
    rc, err = cli("render", args, capsys)
    assert rc == 2 and "Traceback" in err
