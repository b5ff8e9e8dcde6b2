"""Byte-identity check of the PWT encoder's files, for refactors.

Encodes the five built-in materials (16 x 16 texels, UBO 81 x 81, cached as
.rbtf under /tmp/hash-inputs) with ten option sets and
bench-data/leather64-ubo151.btf at --ratio 0.25, through ``pwt-encode``, and
records or compares the sha256 of every file (or the error message where
encoding refuses).  Record with the code before a change, check after it:

    .venv/bin/python bench/encoder_hashes.py record     # -> /tmp/hashes-baseline.json
    .venv/bin/python bench/encoder_hashes.py check      # prints N/N identical

``HASH_ONLY=name,name`` restricts to some jobs; ``HASH_OUT`` and ``HASH_BASELINE`` move
the output folder and the baseline file (for several checkouts checked side by side).  The hashes hold for one
machine and Dr.Jit build; they are not meant to be committed.
"""
import hashlib, json, os, sys, time, contextlib, io
ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, ROOT)
os.chdir(ROOT)
from encoder.cli.encode import main as encode_main

IN = "/tmp/hash-inputs"
OUT = os.environ.get("HASH_OUT", "/tmp/hash-outputs")
REF = os.environ.get("HASH_BASELINE", "/tmp/hashes-baseline.json")
MATS = ["corduroy", "leather", "brushed_metal", "pebbles", "glazed_tiles"]
CONFIGS = {
    "ratio0.25": [],
    "ratio0.5": ["--ratio", "0.5"],
    "psnr40": ["--psnr", "40"],
    "poly": ["--basis", "poly"],
    "planes16": ["--max-planes", "16"],
    "planesauto": ["--max-planes", "auto"],
    "pca": ["--basis", "pca"],
    "psnr20": ["--psnr", "20"],
    "psnr20planes16": ["--psnr", "20", "--max-planes", "16"],
    "energy0.99": ["--energy", "0.99"],
}


def inputs():
    from encoder.synth import generate
    from pwt_mitsuba.formats import write_btf
    os.makedirs(IN, exist_ok=True)
    out = {}
    for m in MATS:
        p = os.path.join(IN, f"{m}16.rbtf")
        if not os.path.exists(p):
            write_btf(generate(m, size=16, directions="ubo81", spp=1), p)
        out[m] = p
    return out


def jobs():
    for m, p in inputs().items():
        for c, args in CONFIGS.items():
            yield f"{m}-{c}", p, args
    leather = "bench-data/leather64-ubo151.btf"
    if os.path.exists(leather):
        yield "leather64-ubo151-ratio0.25", leather, []
    else:
        print(f"({leather} absent: its job skipped)", flush=True)


def main():
    mode = sys.argv[1]
    os.makedirs(OUT, exist_ok=True)
    got = {}
    only = os.environ.get("HASH_ONLY")
    for name, src, args in jobs():
        if only and name not in only.split(","):
            continue
        dst = os.path.join(OUT, name + ".pwt")
        if os.path.exists(dst):
            os.remove(dst)
        t = time.perf_counter()
        err = io.StringIO()
        with contextlib.redirect_stdout(io.StringIO()), contextlib.redirect_stderr(err):
            try:
                rc = encode_main([src, "-o", dst, "--quiet", *args])
            except SystemExit as e:
                rc = e.code
        h = (hashlib.sha256(open(dst, "rb").read()).hexdigest() if os.path.exists(dst)
             else f"rc={rc}: {err.getvalue().strip()}")
        got[name] = h
        print(f"{name:34s} {h[:16]} {time.perf_counter() - t:6.1f}s", flush=True)
    if mode == "record":
        if only:
            got = dict(json.load(open(REF)), **got)
        json.dump(got, open(REF, "w"), indent=1)
        print(f"recorded {len(got)}")
    else:
        ref = json.load(open(REF))
        if only:
            ref = {k: v for k, v in ref.items() if k in got}
        diff = [k for k in ref if ref[k] != got.get(k)]
        print(f"{len(ref) - len(diff)}/{len(ref)} identical" + ("" if not diff else "; DIFFER: " + str([(k, got.get(k, "")[:16]) for k in diff])))
        sys.exit(1 if diff else 0)


if __name__ == "__main__":
    main()
