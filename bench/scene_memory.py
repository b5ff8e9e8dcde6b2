"""Peak memory of a scene with many real-size materials (issue 27, goal 4).

    python bench/scene_memory.py FILE.pwt [FILE.pwt ...] [--materials 8] [--store principal]
                                 [--width 160] [--height 120] [--spp 4]
                                 [--out bench/results/scene_memory.json]

Builds a scene of ``--materials`` spheres in a row on a floor, sphere ``i`` carrying its
own ``pwt`` BSDF instance loaded from ``FILE[i % len(FILES)]`` (each instance builds its
own render store: the plugin shares nothing between instances but the direction
tables' triangle map, so N instances of one file hold what N distinct files of its size
hold), loads and renders it in a fresh process and reports the process's peak resident
set size (``VmHWM``), the load and render seconds and the stores' ``texture_bytes``.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(HERE)

_RUN = r'''
import json, sys, time


def hwm():
    """Peak resident set size of this process image (VmHWM; ru_maxrss would carry the
    parent's peak across fork and exec)."""
    with open("/proc/self/status") as f:
        for line in f:
            if line.startswith("VmHWM:"):
                return int(line.split()[1]) * 1024
    return 0


a = json.loads(sys.argv[1])
import mitsuba as mi
mi.set_variant(a["variant"])
import drjit as dr
import pwt_mitsuba
pwt_mitsuba.register()
T = mi.ScalarTransform4f
n = a["materials"]
scene = {"type": "scene", "integrator": {"type": "path", "max_depth": 3},
         "sensor": {"type": "perspective", "fov": 40,
                    "to_world": T().look_at(origin=[0, -3.0 * n / 2, 2.5 * n / 4], target=[0, 0, 0.5],
                                            up=[0, 0, 1]),
                    "sampler": {"type": "independent", "sample_count": a["spp"]},
                    "film": {"type": "hdrfilm", "width": a["width"], "height": a["height"]}},
         "sky": {"type": "constant", "radiance": {"type": "rgb", "value": [0.35, 0.4, 0.5]}},
         "sun": {"type": "directional", "direction": [-0.45, 0.55, -0.7],
                 "irradiance": {"type": "rgb", "value": 2.5}}}
t0 = time.perf_counter()
bsdfs = []
for i in range(n):
    spec = {"type": "pwt", "filename": a["files"][i % len(a["files"])], "store": a["store"]}
    b = mi.load_dict(spec)
    bsdfs.append(b)
    scene[f"s{i}"] = {"type": "sphere", "center": [(i - (n - 1) / 2) * 1.1, 0, 0.5],
                      "radius": 0.5, "bsdf": b}
    print(f"loaded {i + 1}/{n}: peak RSS {hwm() / 2**30:.2f} GiB",
          file=sys.stderr, flush=True)
scene["floor"] = {"type": "rectangle", "to_world": T().scale(n), "bsdf": bsdfs[0]}
sc = mi.load_dict(scene)
t1 = time.perf_counter()
img = mi.render(sc, spp=a["spp"])
dr.eval(img)
dr.sync_thread()
t2 = time.perf_counter()
print(json.dumps({"load_seconds": t1 - t0, "render_seconds": t2 - t1,
                  "texture_bytes": [int(b.texture_bytes()) for b in bsdfs],
                  "peak_rss": hwm(),
                  "finite": bool(dr.all(dr.isfinite(img.array), axis=None))}))
'''


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("files", nargs="+")
    p.add_argument("--materials", type=int, default=8)
    p.add_argument("--store", default="auto")
    p.add_argument("--width", type=int, default=160)
    p.add_argument("--height", type=int, default=120)
    p.add_argument("--spp", type=int, default=4)
    p.add_argument("--variant", default="llvm_ad_rgb")
    p.add_argument("--out", default=os.path.join(HERE, "results", "scene_memory.json"))
    a = p.parse_args(argv)
    args = dict(vars(a), files=[os.path.abspath(f) for f in a.files])
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([ROOT, os.environ.get("PYTHONPATH", "")]),
               PWT_QUIET="1")
    r = subprocess.run([sys.executable, "-c", _RUN, json.dumps(args)], capture_output=True,
                       text=True, env=env)
    sys.stderr.write(r.stderr[-4000:])
    lines = [x[x.index("{"):] for x in r.stdout.splitlines() if '{"load_seconds"' in x]
    if r.returncode != 0 or not lines:
        print(f"scene_memory: the run failed (exit status {r.returncode})", file=sys.stderr)
        return 1
    res = dict(json.loads(lines[-1]), **{k: args[k] for k in ("files", "materials", "store",
                                                               "width", "height", "spp")})
    res["store_bytes_total"] = sum(res["texture_bytes"])
    os.makedirs(os.path.dirname(a.out), exist_ok=True)
    with open(a.out, "w") as f:
        json.dump(res, f, indent=1)
    print(f"{a.materials} materials ({', '.join(os.path.basename(x) for x in a.files)}, store "
          f"{a.store}): stores {res['store_bytes_total'] / 2**30:.2f} GiB, peak RSS "
          f"{res['peak_rss'] / 2**30:.2f} GiB, load {res['load_seconds']:.0f} s, render "
          f"{res['render_seconds']:.0f} s, image finite: {res['finite']}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
