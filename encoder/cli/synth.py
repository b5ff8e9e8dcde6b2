"""``pwt-synth MATERIAL -o OUT``: measure a synthetic BTF of a micro-geometry material.

Renders a periodic height-field tile in Mitsuba the way a gonioreflectometer
measures a sample (see ``docs/synthetic.md``) and writes the BTF in the
format OUT's extension names (``.rbtf`` raw-BTF container by default, or any
other writer), plus a contact sheet ``OUT.contact.png`` (views x lights).

Examples::

    pwt-synth corduroy -o corduroy.rbtf --size 32 --directions fast13 --spp 8
    pwt-synth pebbles -o pebbles.rbtf --size 64 --directions ubo81 --param cells=6
    pwt-synth mytile -o mytile.rbtf --height h.png --albedo a.png --height-scale 0.04 \\
        --layer roughplastic --alpha 0.2
    pwt-synth --list
"""

from __future__ import annotations

import argparse
import os
import sys
import time

from encoder.cli.common import protect_inputs, run
from pwt_mitsuba.atomic import check_output_path, is_stream_output, special_output
from pwt_mitsuba.btf import FunctionBTF
from pwt_mitsuba.errors import BTFError
from pwt_mitsuba.formats import registry, write_btf


def _parser():
    from encoder.synth import MATERIALS, REDUCED_SETS
    p = argparse.ArgumentParser(
        prog="pwt-synth",
        description="Measure a synthetic BTF of a micro-geometry material in Mitsuba.",
        epilog=f"built-in materials: {', '.join(MATERIALS)} (details: --list); "
               f"direction sets: ubo81, ubo151, {', '.join(REDUCED_SETS)}, or a JSON file")
    p.add_argument("material", nargs="?",
                   help="built-in material name; with --height/--albedo, the name of yours")
    p.add_argument("-o", "--output",
                   help="output BTF; its extension picks the writer (none: .rbtf is appended)")
    p.add_argument("--size", type=int, default=32, help="texels per side (default 32)")
    p.add_argument("--directions", default="ubo81",
                   help="view (and light) directions: ubo81, ubo151, fast13, fast25, FILE.json")
    p.add_argument("--light-directions", help="light directions, when they differ from the views")
    p.add_argument("--spp", type=int, default=16, help="paths per texel (default 16)")
    p.add_argument("--depth", type=int, default=3,
                   help="scattering events per path; 1 = direct light only (default 3)")
    p.add_argument("--seed", type=int, default=0, help="random seed (default 0)")
    p.add_argument("--height", help="your height map image (grey, values 0..1 raw)")
    p.add_argument("--albedo", help="your albedo image (RGB in [0, 1])")
    p.add_argument("--height-scale", type=float,
                   help="height multiplier (with --height: height of white, in tile widths)")
    p.add_argument("--layer", choices=("diffuse", "roughplastic", "roughconductor"),
                   help="surface BSDF (default: the material's)")
    p.add_argument("--alpha", type=float, help="GGX roughness of the layer")
    p.add_argument("--alpha-u", type=float, help="roughconductor: roughness along +x")
    p.add_argument("--alpha-v", type=float, help="roughconductor: roughness along +y")
    p.add_argument("--ior", type=float, help="roughplastic: coating index of refraction")
    p.add_argument("--conductor", help="roughconductor: Mitsuba metal name (Al, Cu, Au, ...)")
    p.add_argument("--param", action="append", default=[], metavar="KEY=VALUE",
                   help="a built-in material parameter (repeatable; see --list)")
    p.add_argument("--mesh-res", type=int, help="height lattice points per tile side")
    p.add_argument("--format", help="output format name (default: from the extension)")
    p.add_argument("--dtype", choices=("float16", "float32"), help="sample type of the output")
    p.add_argument("--no-contact", action="store_true", help="do not write the contact sheet")
    p.add_argument("--list", action="store_true", help="list the built-in materials and exit")
    p.add_argument("-q", "--quiet", action="store_true", help="no progress output")
    return p


def _material(a):
    from dataclasses import replace

    from encoder.synth import Layer, from_images, material
    params = {}
    for kv in a.param:
        if "=" not in kv:
            raise BTFError(None, f"--param {kv!r}: expected KEY=VALUE")
        k, v = kv.split("=", 1)
        params[k.strip()] = v.strip()
    if a.height or a.albedo:
        if params:
            raise BTFError(None, "--param applies to built-in materials, not to --height/--albedo")
        mat = from_images(a.height, a.albedo,
                          height_scale=0.05 if a.height_scale is None else a.height_scale,
                          name=a.material)
    else:
        if not a.material:
            raise BTFError(None, "name a material (see --list) or pass --height/--albedo")
        mat = material(a.material, height_scale=a.height_scale)
        if params:
            mat = mat.with_options(**params)
    layer = mat.layer
    changes = {}
    if a.layer:
        changes["kind"] = a.layer
    for attr, key in (("alpha", "alpha"), ("alpha_u", "alpha_u"), ("alpha_v", "alpha_v"),
                      ("ior", "int_ior"), ("conductor", "conductor")):
        if getattr(a, attr) is not None:
            changes[key] = getattr(a, attr)
    if changes:
        if "alpha" in changes and "alpha_u" not in changes and "alpha_v" not in changes:
            changes.update(alpha_u=None, alpha_v=None)
        layer = Layer(**{**layer.to_json(), **changes})
        mat = replace(mat, layer=layer)
    return mat


def _main(argv):
    a = _parser().parse_args(argv)
    from encoder.synth import MATERIALS, describe, generate
    from encoder.synth.contact import ContactSheet
    if a.list:
        for name in MATERIALS:
            print(describe(name))
        return 0
    if not a.output:
        raise BTFError(None, "-o/--output is required")
    stream = is_stream_output(a.output)       # -o /dev/null or a FIFO: written through
    if not a.format and not os.path.splitext(a.output)[1]:
        if special_output(a.output) is None:
            a.output += ".rbtf"  # the raw-BTF container is the default output
        else:
            a.format = "rawbtf"
    fmt = registry.for_output(a.output, a.format)
    contact = f"{a.output}.contact.png"
    if stream:
        a.no_contact = True                    # nothing lies beside a device or FIFO
    inputs = [p for p in (a.height, a.albedo, a.directions, a.light_directions)
              if p and os.path.exists(p)]     # the files read (a direction set may be a name)
    protect_inputs(*inputs)
    check_output_path(a.output, inputs)
    if not a.no_contact:
        check_output_path(contact, inputs)
    mat = _material(a)
    t0 = time.perf_counter()
    btf = generate(mat, size=a.size, directions=a.directions,
                   light_directions=a.light_directions, spp=a.spp, depth=a.depth, seed=a.seed,
                   mesh_res=a.mesh_res, progress=not a.quiet)
    out = btf
    sheet = None
    if not a.no_contact:
        sheet = ContactSheet(btf.n_views, btf.n_lights, btf.height, btf.width)
        out = FunctionBTF(lambda i: sheet.add(i, btf.view(i)), btf.view_dirs, btf.light_dirs,
                          btf.width, btf.height, name=btf.name, meta=btf.meta)
    opts = {"dtype": a.dtype} if a.dtype else {}
    write_btf(out, a.output, format=a.format, **opts)
    if sheet is not None:
        sheet.write(contact, inputs=(a.output,))
    dt = time.perf_counter() - t0
    if not a.quiet:
        print(f"wrote {a.output} ({fmt.name}, {btf.n_views} views x {btf.n_lights} lights, "
              f"{btf.width} x {btf.height}, spp {a.spp}, depth {a.depth}) in {dt:.1f} s")
        if sheet is not None:
            print(f"wrote {contact}")
    return 0


def main(argv=None):
    sys.exit(run(_main, argv))


if __name__ == "__main__":
    main()
