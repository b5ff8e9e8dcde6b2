"""The built-in default job (``make demo``): a small synthetic BTF, encoded, rendered, compared.

1. Measure the default material (``leather``, 32 x 32 texels, the 81 UBO
   directions, 4 spp) with the synthetic generator -- or reuse it when the
   output folder already holds it with the same settings -- and write it as
   ``<out>/<material>-<size>.rbtf`` with a contact sheet;
2. read it back and print its summary (``pwt-info``);
3. run ``pwt-compare`` on ``scenes/preview.xml``: PWT at 25 % of PTM-RGB's
   bytes and PTM-RGB against the ground-truth ``btf`` render, same seed/spp;
4. print the report table and where the figure is.
"""

from __future__ import annotations

import json
import os

from pwt_mitsuba.atomic import atomic_output, check_output_path
from pwt_mitsuba.errors import BTFError
from pwt_mitsuba.formats import open_btf, write_btf
from pwt_mitsuba.limits import check_regular_file

__all__ = ["DEFAULTS", "scenes_dir", "default_btf", "run_demo"]

DEFAULTS = {"material": "leather", "size": 32, "directions": "ubo81", "spp": 4, "depth": 3,
            "seed": 0}


def scenes_dir() -> str:
    """The repository's ``scenes/`` folder."""
    d = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "scenes")
    if not os.path.isdir(d):
        raise BTFError(d, "scenes folder not found (run the demo from a checkout of the repository)")
    return d


def default_btf(out_dir: str, settings: dict | None = None, quiet: bool = False) -> str:
    """Path of the built-in BTF in ``out_dir``, generated unless already there."""
    from encoder.synth import generate
    from encoder.synth.contact import write_contact_sheet
    s = dict(DEFAULTS, **(settings or {}))
    path = os.path.join(out_dir, f"{s['material']}-{s['size']}.rbtf")
    stamp = path + ".json"
    if os.path.exists(path) and os.path.exists(stamp):
        try:
            check_regular_file(stamp)            # a FIFO would block the read
            with open(stamp) as f:
                if json.load(f) == s:
                    open_btf(path).close()       # still readable?
                    if not quiet:
                        print(f"reusing {path}")
                    return path
        except (OSError, ValueError, BTFError):
            pass
    if not quiet:
        print(f"measuring the built-in BTF: {s['material']}, {s['size']} x {s['size']} texels, "
              f"{s['directions']} directions, {s['spp']} spp")
    btf = generate(s["material"], size=s["size"], directions=s["directions"], spp=s["spp"],
                   depth=s["depth"], seed=s["seed"], progress=not quiet)
    write_btf(btf, path)
    write_contact_sheet(open_btf(path), os.path.splitext(path)[0] + ".contact.png")
    with atomic_output(stamp) as tmp, open(tmp, "w") as f:
        json.dump(s, f)
    return path


def run_demo(out_dir: str = "demo-out", *, scene: str = "preview", spp: int = 32,
             width: int = 320, height: int = 240, quiet: bool = False, settings=None) -> dict:
    """Run the whole demo; returns the comparison report."""
    from encoder.compare import compare
    from encoder.info import describe
    check_output_path(out_dir, directory=True)
    if os.path.lexists(out_dir) and not os.path.isdir(out_dir):
        raise BTFError(out_dir, "exists and is not a folder; choose another output folder")
    os.makedirs(out_dir, exist_ok=True)
    path = default_btf(out_dir, settings, quiet)
    info = describe(path)
    if not quiet:
        print(f"\n{info['format']} {info['path']}: {info['width']} x {info['height']} texels, "
              f"{info['n_views']} views x {info['n_lights']} lights, values "
              f"[{info['value_range'][0]:.4g}, {info['value_range'][1]:.4g}], "
              f"{info['bytes']} bytes\n")
    scene_path = os.path.join(scenes_dir(), f"{scene}.xml")
    report_dir = os.path.join(out_dir, f"compare-{scene}")
    return compare(path, scene_path, report_dir, spp=spp,
                   params={"width": width, "height": height}, quiet=quiet)
