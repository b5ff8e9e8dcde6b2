"""UBO2003 / ATRIUM zips and image folders: names, readers, writers, bad input.

Data are generated here (small: 8 x 8 texels, 5 views x 5 lights; one test on
the full 81 x 81 set with 4 x 4 texels).  Reference images for the gamma and
row-orientation checks are PNG files built byte by byte (zlib + struct), not
with the writer under test.
"""

import math
import os
import struct
import zipfile
import zlib

import numpy as np
import pytest

from pwt_mitsuba import compute as C
from pwt_mitsuba.btf import FunctionBTF
from pwt_mitsuba.directions import Directions
from pwt_mitsuba.errors import BTFError
from pwt_mitsuba.formats import open_btf, write_btf
from pwt_mitsuba.formats.images import encode_images, image_info
from pwt_mitsuba.formats.ubo2003 import (UBO2003Zip, open_image_folder, open_ubo2003_zip,
                                         write_image_folder, write_ubo2003_zip)
from pwt_mitsuba.formats.ubo_names import format_ubo_name, parse_ubo_name

VIEWS = Directions.from_rings(((0.0, 1, 0.0), (45.0, 4, 0.0)))
LIGHTS = Directions.from_rings(((0.0, 1, 0.0), (30.0, 4, 45.0)))
W = H = 8


def pattern(i, n_lights=5, w=W, h=H, scale=1.0, chroma=0.8):
    """A smooth linear pattern in [0.2, 0.8] * scale, different per view, light, channel.

    ``chroma`` is the phase offset between the R, G and B waves (0: grey).
    """
    vals = [scale * (0.5 + 0.3 * math.sin(0.25 * x + 0.15 * y + chroma * c + 0.9 * l + 0.5 * i))
            for l in range(n_lights) for y in range(h) for x in range(w) for c in range(3)]
    return C.tensor(vals, (n_lights, h, w, 3))


def tinted(i, n_lights=5, w=W, h=H):
    """Photo-like data: a smooth shading times a fixed colour (albedo) per channel."""
    tint = (0.95, 0.7, 0.45)
    vals = [tint[c] * (0.5 + 0.35 * math.sin(0.25 * x + 0.15 * y + 0.9 * l + 0.5 * i))
            for l in range(n_lights) for y in range(h) for x in range(w) for c in range(3)]
    return C.tensor(vals, (n_lights, h, w, 3))


def small_btf(scale=1.0, fn=None, **kw):
    fn = fn or (lambda i: pattern(i, scale=scale, **kw))
    return FunctionBTF(fn, VIEWS, LIGHTS, W, H, name="pattern")


def npv(btf, i):
    return C.to_numpy(btf.view(i))


# -- hand-made PNG files (independent of the writer under test) -----------------
def png_bytes(pixels, bits=8):
    """PNG (RGB or grey, 8 or 16 bit) from an array [H, W, 3] or [H, W], filter 0 rows."""
    pixels = np.asarray(pixels, dtype=np.uint8 if bits == 8 else ">u2")
    h, w = pixels.shape[:2]
    ctype = 2 if pixels.ndim == 3 else 0

    def chunk(tag, data):
        return (struct.pack(">I", len(data)) + tag + data
                + struct.pack(">I", zlib.crc32(tag + data) & 0xFFFFFFFF))
    rows = b"".join(b"\0" + pixels[y].tobytes() for y in range(h))
    return (b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", struct.pack(">IIBBBBB", w, h, bits, ctype, 0, 0, 0))
            + chunk(b"IDAT", zlib.compress(rows)) + chunk(b"IEND", b""))


def make_zip(path, members):
    """Zip with members {name: bytes}, in the given order."""
    with zipfile.ZipFile(path, "w") as zf:
        for name, data in members.items():
            zf.writestr(name, data)
    return path


def ubo_members(views, lights, image, ext=".png", prefix=""):
    """{name: bytes} for every (view, light) of two Directions, same image each."""
    out = {}
    n = 0
    for tv, pv in zip(views.theta, views.phi):
        for tl, pl in zip(lights.theta, lights.phi):
            out[prefix + format_ubo_name(n, tl, pl, tv, pv, ext)] = image
            n += 1
    return out


# -- names ----------------------------------------------------------------------
def test_parse_names_with_prefixes_and_any_key_order():
    k = parse_ubo_name("UBO_WOOL/tv030_pv030/00008 tl000 pl000 tv030 pv030.jpg")
    assert (k.tl, k.pl, k.tv, k.pv, k.ext) == (0.0, 0.0, 30.0, 30.0, ".jpg")
    k = parse_ubo_name(r"C:\data\img_tv075_pv345_tl060_pl018.EXR")
    assert (k.tl, k.pl, k.tv, k.pv, k.ext) == (60.0, 18.0, 75.0, 345.0, ".exr")
    assert parse_ubo_name("x/00001 tl023.5 pl000 tv011 pv015.hdr").tl == 23.5
    # not UBO names: a key missing, a key twice, a foreign extension, glued letters
    assert parse_ubo_name("tl000 pl000 tv030.jpg") is None
    assert parse_ubo_name("tl000 tl015 pl000 tv030 pv030.jpg") is None
    assert parse_ubo_name("tl000 pl000 tv030 pv030.txt") is None
    assert parse_ubo_name("xtl000 pl000 tv030 pv030.jpg") is None
    assert parse_ubo_name("tl0000 pl000 tv030 pv030.jpg") is None
    assert format_ubo_name(8, 0, 0, 30, 30, "jpg") == "tv030_pv030/00008 tl000 pl000 tv030 pv030.jpg"


# -- round trips ----------------------------------------------------------------
def test_png_zip_round_trip_within_8bit_quantisation(tmp_path):
    src = small_btf()
    p = str(tmp_path / "p.zip")
    write_ubo2003_zip(src, p, image_format="png")
    r = open_btf(p)
    assert r.format == "ubo2003-zip" and isinstance(r, UBO2003Zip)
    assert (r.width, r.height, r.n_views, r.n_lights) == (W, H, 5, 5)
    assert r.view_dirs.same_as(VIEWS) and r.light_dirs.same_as(LIGHTS)
    assert r.meta["image_kinds"] == ["png"]
    assert open_ubo2003_zip(p).view_dirs == r.view_dirs
    for i in range(5):
        got, want = npv(r, i), npv(src, i)
        # quantisation to 8 bits in gamma space: at most half a step (+ float32 slack)
        err = np.abs(got ** (1 / 2.2) - want ** (1 / 2.2)).max()
        assert err <= 0.5 / 255 + 2e-6, (i, err)
        assert err > 1e-4          # it really went through 8 bits


def jpeg_errors(src, path, **opts):
    """(max, mean) |error| in gamma space (levels of 255) and (max, mean) linear."""
    write_ubo2003_zip(src, path, **opts)
    r = open_btf(path)
    g = np.stack([np.abs(npv(r, i) ** (1 / 2.2) - npv(src, i) ** (1 / 2.2)) * 255
                  for i in range(5)])
    lin = np.stack([np.abs(npv(r, i) - npv(src, i)) for i in range(5)])
    return g.max(), g.mean(), lin.max(), lin.mean()


def test_jpeg_zip_round_trip_measured_tolerance(tmp_path):
    src = small_btf(fn=tinted)
    p = str(tmp_path / "j.zip")
    gmax, gmean, lmax, lmean = jpeg_errors(src, p)         # jpg, quality 95 (defaults)
    with zipfile.ZipFile(p) as zf:
        names = zf.namelist()
    assert len(names) == 25 and all(n.endswith(".jpg") for n in names)
    # measured (8 x 8 images, quality 95, libjpeg 4:2:0 chroma): gamma-space max 9.6
    # and mean 1.09 levels of 255; linear max 0.034, mean 0.0044
    assert gmax <= 12.0 and gmean <= 1.4, (gmax, gmean)
    assert lmax <= 0.045 and lmean <= 0.006, (lmax, lmean)
    # grey data has no chroma subsampling loss: measured max 2.1, mean 0.48 levels
    gmax, gmean, _, _ = jpeg_errors(small_btf(chroma=0.0), str(tmp_path / "g.zip"))
    assert gmax <= 3.0 and gmean <= 0.65, (gmax, gmean)
    # quality reaches the encoder: at 50 the mean error is measured 2.8 levels
    _, g50, _, _ = jpeg_errors(src, str(tmp_path / "j50.zip"), quality=50)
    assert g50 > 2.0 * gmean


def test_exr_half_folder_round_trip_keeps_hdr(tmp_path):
    src = small_btf(scale=40.0)                     # HDR values up to 32
    p = str(tmp_path / "folder")
    write_btf(src, p)                               # no extension -> EXR folder
    r = open_btf(p)
    assert r.format == "image-folder"
    assert open_image_folder(p).light_dirs == r.light_dirs
    with pytest.raises(BTFError, match="not a folder"):
        open_image_folder(os.path.join(p, "tv000_pv000", os.listdir(os.path.join(p, "tv000_pv000"))[0]))
    assert sorted(os.listdir(p))[0] == "tv000_pv000"
    for i in range(5):
        got, want = npv(r, i), npv(src, i)
        assert got.max() > 20.0                     # not clamped
        np.testing.assert_allclose(got, want, rtol=2.0 ** -11, atol=0)
        np.testing.assert_array_equal(got, want.astype(np.float16).astype(np.float32))


def test_exr_float32_zip_is_exact_and_hdr_is_rgbe_precise(tmp_path):
    src = small_btf(scale=7.0)
    p = str(tmp_path / "f.zip")
    write_ubo2003_zip(src, p, image_format="exr", dtype="float32")
    r = open_btf(p)
    for i in range(5):
        np.testing.assert_array_equal(npv(r, i), npv(src, i))
    p = str(tmp_path / "h.zip")
    write_ubo2003_zip(src, p, image_format="hdr")
    r = open_btf(p)
    assert r.meta["image_kinds"] == ["hdr"]
    for i in range(5):
        got, want = npv(r, i), npv(src, i)
        # RGBE: 8-bit mantissa shared per pixel -> error <= 2^-7 of the largest channel
        bound = want.max(axis=-1, keepdims=True) * 2.0 ** -7
        assert (np.abs(got - want) <= bound + 1e-7).all()


def test_eight_bit_writers_clamp_to_unit_range(tmp_path):
    def fn(i):
        return C.tensor([-0.5, 0.25, 3.0] * (5 * H * W), (5, H, W, 3))
    b = FunctionBTF(fn, VIEWS, LIGHTS, W, H)
    p = str(tmp_path / "c.zip")
    write_ubo2003_zip(b, p, image_format="png")
    got = npv(open_btf(p), 2)
    np.testing.assert_array_equal(got[..., 0], 0.0)
    np.testing.assert_array_equal(got[..., 2], 1.0)
    assert abs(got[0, 0, 0, 1] - 0.25) < 0.004


def test_full_ubo81_set(tmp_path):
    d = Directions.ubo81()
    b = FunctionBTF(lambda i: pattern(i, n_lights=81, w=4, h=4), d, d, 4, 4)
    p = str(tmp_path / "full.zip")
    calls = []
    write_ubo2003_zip(b, p, image_format="png", progress=lambda: calls.append(1))
    assert len(calls) == 81
    with zipfile.ZipFile(p) as zf:
        assert len(zf.namelist()) == 6561
    r = open_btf(p)
    # the set equals ubo81, so the tables are ubo81 in its own index order
    assert r.view_dirs == d and r.light_dirs == d
    for i in (0, 37, 80):
        err = np.abs(npv(r, i) ** (1 / 2.2) - npv(b, i) ** (1 / 2.2)).max()
        assert err <= 0.5 / 255 + 2e-6


# -- decoding conventions -------------------------------------------------------
def test_gamma_is_a_pure_2_2_power_not_srgb(tmp_path):
    levels = np.array([0, 1, 10, 64, 128, 200, 254, 255], dtype=np.uint8)
    img = np.repeat(np.tile(levels, (2, 1))[..., None], 3, axis=2)      # 2 x 8, RGB
    grey = np.tile(levels, (2, 1))                                      # 2 x 8, grey PNG
    m = ubo_members(Directions((0.0,), (0.0,)), Directions((0.0, 15.0), (0.0, 0.0)),
                    png_bytes(img))
    names = list(m)
    m[names[1]] = png_bytes(grey)
    p = make_zip(str(tmp_path / "g.zip"), m)
    t = npv(open_btf(p), 0)
    want = (levels.astype(np.float64) / 255.0) ** 2.2
    for l in range(2):
        for c in range(3):
            np.testing.assert_allclose(t[l, 0, :, c], want, rtol=2e-6, atol=1e-9)
    # not the sRGB curve: level 10 is 0.00304 in sRGB, 0.00082 with gamma 2.2
    assert abs(t[0, 0, 2, 0] - (10 / 255) / 12.92) > 0.002
    # 16-bit PNG: (v / 65535) ** 2.2
    lv16 = np.array([0, 1000, 32768, 65535])
    m = ubo_members(Directions((0.0,), (0.0,)), Directions((0.0,), (0.0,)),
                    png_bytes(np.repeat(lv16[None, :, None], 3, axis=2), bits=16))
    t = npv(open_btf(make_zip(str(tmp_path / "p16.zip"), m)), 0)
    np.testing.assert_allclose(t[0, 0, :, 1], (lv16 / 65535.0) ** 2.2, rtol=2e-6)
    # a flat JPEG of level 128 decodes to (128/255)^2.2 (flat blocks are exact)
    flat = C.full((1, 8, 8, 3), (128 / 255) ** 2.2)
    m = ubo_members(Directions((0.0,), (0.0,)), Directions((0.0,), (0.0,)),
                    encode_images(flat, "jpg")[0], ext=".jpg")
    t = npv(open_btf(make_zip(str(tmp_path / "j.zip"), m)), 0)
    np.testing.assert_allclose(t, (128 / 255) ** 2.2, rtol=1e-5)


def test_row_zero_is_the_top_image_row(tmp_path):
    img = np.zeros((6, 5, 3), np.uint8)
    img[0, 0] = (255, 0, 0)           # top-left: red
    img[5, 4] = (0, 0, 255)           # bottom-right: blue
    m = ubo_members(Directions((0.0,), (0.0,)), Directions((0.0,), (0.0,)), png_bytes(img),
                    prefix="UBO_MARK/")
    r = open_btf(make_zip(str(tmp_path / "m.zip"), m))
    assert (r.width, r.height) == (5, 6)
    t = npv(r, 0)
    np.testing.assert_array_equal(t[0, 0, 0], [1.0, 0.0, 0.0])
    np.testing.assert_array_equal(t[0, 5, 4], [0.0, 0.0, 1.0])
    assert t.sum() == 2.0
    # the writer keeps it: tensor row 0 is stored as the EXR's first row,
    # checked with the OpenEXR package (not with the reader under test)
    import OpenEXR
    out = str(tmp_path / "mark")
    write_image_folder(r, out, dtype="float32")
    (member,) = [os.path.join(dp, f) for dp, _, fs in os.walk(out) for f in fs]
    with OpenEXR.File(member) as f:
        ch = f.channels()
        red = np.asarray(ch["R"].pixels if "R" in ch else ch["RGB"].pixels[..., 0])
    assert red.shape == (6, 5) and red[0, 0] == 1.0 and red.sum() == 1.0


def test_members_in_any_order_sorted_by_theta_then_phi(tmp_path):
    src = small_btf()
    pz = str(tmp_path / "src.zip")
    write_ubo2003_zip(src, pz, image_format="png")
    with zipfile.ZipFile(pz) as zf:
        members = {n: zf.read(n) for n in zf.namelist()}
    names = sorted(members, key=lambda n: zlib.crc32(n.encode()))     # scrambled order
    renamed = {f"deep/prefix/img{k:03d}_" + n.split("/")[-1].split(" ", 1)[1]: members[n]
               for k, n in enumerate(names)}
    r = open_btf(make_zip(str(tmp_path / "shuffled.zip"), renamed))
    assert r.view_dirs == VIEWS and r.light_dirs == LIGHTS
    ref = open_btf(pz)
    for i in range(5):
        np.testing.assert_array_equal(npv(r, i), npv(ref, i))


def test_view_decodes_only_its_own_members(tmp_path, monkeypatch):
    p = str(tmp_path / "p.zip")
    write_ubo2003_zip(small_btf(), p, image_format="png")
    r = open_btf(p)
    read = []
    orig = UBO2003Zip._read_member
    monkeypatch.setattr(UBO2003Zip, "_read_member",
                        lambda self, m, n=None, **kw: (read.append(m), orig(self, m, n, **kw))[1])
    r.view(3)
    assert sorted(read) == sorted(r.member(3, l) for l in range(5))
    assert all(parse_ubo_name(m).view == (VIEWS.theta[3], VIEWS.phi[3]) for m in read)


def test_detected_by_content_not_extension(tmp_path):
    p = str(tmp_path / "data.bin")
    write_ubo2003_zip(small_btf(), str(tmp_path / "a.zip"), image_format="png")
    os.rename(str(tmp_path / "a.zip"), p)
    assert open_btf(p).format == "ubo2003-zip"


# -- bad input ------------------------------------------------------------------
@pytest.fixture()
def png_set(tmp_path):
    pz = str(tmp_path / "ok.zip")
    write_ubo2003_zip(small_btf(), pz, image_format="png")
    with zipfile.ZipFile(pz) as zf:
        return {n: zf.read(n) for n in zf.namelist()}


def test_missing_image_is_named(tmp_path, png_set):
    gone = [n for n in png_set if "tl030 pl135 tv045 pv090" in n]
    assert len(gone) == 1
    del png_set[gone[0]]
    p = make_zip(str(tmp_path / "miss.zip"), png_set)
    with pytest.raises(BTFError, match=r"1 image\(s\) missing.*tl030 pl135 tv045 pv090") as e:
        open_btf(p)
    assert e.value.path == p
    # same for a folder
    folder = tmp_path / "missfolder"
    for n, data in png_set.items():
        (folder / os.path.dirname(n)).mkdir(parents=True, exist_ok=True)
        (folder / n).write_bytes(data)
    with pytest.raises(BTFError, match=r"missing.*tl030 pl135 tv045 pv090"):
        open_btf(str(folder))


def test_duplicate_image_is_named(tmp_path, png_set):
    png_set["copy/99999 tl000 pl000 tv045 pv180.png"] = next(iter(png_set.values()))
    p = make_zip(str(tmp_path / "dup.zip"), png_set)
    with pytest.raises(BTFError, match=r"duplicate.*tl000 pl000 tv045 pv180.*99999"):
        open_btf(p)


def test_mismatched_sizes_name_the_member(tmp_path, png_set):
    odd = [n for n in png_set if "tl030 pl045 tv000 pv000" in n][0]
    png_set[odd] = png_bytes(np.zeros((8, 4, 3), np.uint8))
    p = make_zip(str(tmp_path / "sizes.zip"), png_set)
    with pytest.raises(BTFError, match=r"member '" + odd + r"' is 4 x 8 pixels, but .* 8 x 8"):
        open_btf(p)


def test_corrupt_jpeg_member_is_named(tmp_path):
    pz = str(tmp_path / "j.zip")
    write_ubo2003_zip(small_btf(), pz)
    with zipfile.ZipFile(pz) as zf:
        members = {n: zf.read(n) for n in zf.namelist()}
    bad = sorted(members)[7]
    data = members[bad]
    members[bad] = data[:len(data) // 2]                       # truncated scan
    p = make_zip(str(tmp_path / "trunc.zip"), members)
    r = open_btf(p)                                           # headers are fine
    view = [i for i in range(5) if bad in (r.member(i, l) for l in range(5))][0]
    with pytest.raises(BTFError, match=r"member '" + bad + r"'.*truncated"):
        r.view(view)
    sos = data.find(b"\xff\xda")
    members[bad] = data[:sos] + b"\xff\xd8" + data[sos:]      # a second SOI: invalid
    r = open_btf(make_zip(str(tmp_path / "garbled.zip"), members))
    with pytest.raises(BTFError, match=r"member '" + bad + r"': cannot decode JPEG"):
        r.view(view)
    members[bad] = b"\xff\xd8\xff" + b"\x00" * 40                # no frame header
    with pytest.raises(BTFError, match=r"member '" + bad + r"': JPEG header"):
        open_btf(make_zip(str(tmp_path / "hdr.zip"), members))


def test_empty_zip_foreign_zip_and_broken_zip(tmp_path):
    p = make_zip(str(tmp_path / "empty.zip"), {})
    with pytest.raises(BTFError, match=r"empty.zip: zip archive holds no images named "
                                       r"with the UBO pattern.*members: none"):
        open_btf(p)
    p = make_zip(str(tmp_path / "other.zip"), {"readme.txt": b"hi", "a/b.png": b"x"})
    with pytest.raises(BTFError, match=r"holds no images named with the UBO pattern.*readme"):
        open_btf(p)
    good = str(tmp_path / "good.zip")
    write_ubo2003_zip(small_btf(), good, image_format="png")
    raw = open(good, "rb").read()
    p = str(tmp_path / "cut.zip")
    with open(p, "wb") as f:
        f.write(raw[:len(raw) - 100])                          # central directory cut
    with pytest.raises(BTFError, match=r"cut.zip: not a readable zip archive"):
        open_btf(p)
    with pytest.raises(BTFError, match=r"holds no BTF images"):
        open_btf(str(tmp_path))                                # folder without UBO names


# -- writer checks --------------------------------------------------------------
def test_writer_refuses_directions_that_collide_after_rounding(tmp_path):
    d = Directions((0.0, 30.2, 29.8), (0.0, 10.0, 10.4))
    b = FunctionBTF(lambda i: C.full((3, 2, 2, 3), 0.5), d, d, 2, 2)
    p = str(tmp_path / "c.zip")
    with pytest.raises(BTFError, match=r"view directions 1 .* and 2 .* both round to "
                                       r"theta=30, phi=10"):
        write_ubo2003_zip(b, p)
    assert os.listdir(tmp_path) == []
    # rounding without collisions is accepted (integer degrees in the names)
    d = Directions((0.0, 23.5), (0.0, 359.7))
    b = FunctionBTF(lambda i: C.full((2, 2, 2, 3), 0.5), d, d, 2, 2)
    write_ubo2003_zip(b, p, image_format="png")
    r = open_btf(p)
    assert r.view_dirs.theta == (0.0, 24.0) and r.view_dirs.phi == (0.0, 0.0)


def test_writer_options_and_failures_leave_no_output(tmp_path):
    src = small_btf()
    p = str(tmp_path / "o.zip")
    with pytest.raises(BTFError, match="quality applies to JPEG only"):
        write_ubo2003_zip(src, p, image_format="png", quality=80)
    with pytest.raises(BTFError, match="unknown image format 'tiff'"):
        write_btf(src, p, image_format="tiff")
    with pytest.raises(BTFError, match="does not take option"):
        write_btf(src, p, level=3)
    with pytest.raises(BTFError, match="exceed float16 range"):
        write_ubo2003_zip(small_btf(scale=1e5), p, image_format="exr")
    assert os.listdir(tmp_path) == []
    # folder writer: a failure leaves neither the folder nor its temporary
    with pytest.raises(BTFError, match="exceed float16 range"):
        write_image_folder(small_btf(scale=1e5), str(tmp_path / "dir"))
    assert os.listdir(tmp_path) == []
    # an input is never overwritten
    write_ubo2003_zip(src, p, image_format="png")
    with pytest.raises(BTFError, match="overwrite the input"):
        write_ubo2003_zip(open_btf(p), p, image_format="png")
    assert open_btf(p).n_views == 5


def test_image_info_reads_sizes_from_headers():
    t = C.full((1, 3, 7, 3), 0.5)
    for fmt in ("jpg", "png", "exr", "hdr"):
        data = encode_images(t, fmt)[0]
        info = image_info(data)
        assert (info.width, info.height) == (7, 3), fmt
        assert image_info(data[:6], complete=False) is None
    with pytest.raises(BTFError, match="not a JPEG, PNG, OpenEXR or Radiance HDR"):
        image_info(b"GIF89a........", path="x.zip", member="m.gif")
