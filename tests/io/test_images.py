"""Tests of img2prog.io.images: reading photos and masks, square boxes, crops, paste-back.

Every picture is made here with cv2 / Pillow, except one test that reads a Pix3D photo
and mask from shared/data/pix3d (Pix3D: Sun et al., CVPR 2018, licensed CC BY 4.0); it is
skipped when they are missing.
"""
from __future__ import annotations

import math
import struct
import time
import zlib
from pathlib import Path

import cv2
import numpy as np
import pytest
from PIL import Image, ImageFile

from img2prog.core.errors import Img2ProgError, InputError, ShapeError
from img2prog.io.images import (
    MAX_IMAGE_PIXELS,
    box_to_image,
    crop_square,
    fit_square,
    mask_bbox,
    paste_back,
    read_image,
    read_mask,
    square_box,
)

PIX3D = Path(__file__).resolve().parents[2] / ".." / "shared" / "data" / "pix3d"
PIX3D_IMG = PIX3D / "img" / "chair" / "0044.png"
PIX3D_MASK = PIX3D / "mask" / "chair" / "0044.png"


def _rgb(h=30, w=40, seed=0):
    return np.random.default_rng(seed).integers(0, 256, (h, w, 3), dtype=np.uint8)


def _png_header(path: Path, w: int, h: int) -> Path:
    """A PNG whose IHDR says w x h, with a token IDAT (Pillow reads sizes from the header)."""
    def chunk(kind: bytes, data: bytes) -> bytes:
        return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data))
    ihdr = struct.pack(">IIBBBBB", w, h, 8, 0, 0, 0, 0)
    path.write_bytes(b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", ihdr)
                     + chunk(b"IDAT", zlib.compress(b"\x00" * 16)) + chunk(b"IEND", b""))
    return path


def _disk(h, w, cx, cy, r):
    yy, xx = np.mgrid[0:h, 0:w]
    return (xx + 0.5 - cx) ** 2 + (yy + 0.5 - cy) ** 2 < r * r


# --------------------------------------------------------------------------- read_image

def test_read_rgb_png(tmp_path):
    rgb = _rgb()
    cv2.imwrite(str(tmp_path / "a.png"), rgb[:, :, ::-1])
    got, alpha = read_image(tmp_path / "a.png")
    assert alpha is None and got.dtype == np.uint8 and got.shape == (30, 40, 3)
    assert got.flags.writeable and got.flags.c_contiguous
    np.testing.assert_array_equal(got, rgb)


def test_read_rgba_png_composites_over_white(tmp_path):
    rgb = _rgb()
    a = np.random.default_rng(1).integers(0, 256, (30, 40), dtype=np.uint8)
    a[0, :] = 0
    a[1, :] = 255
    Image.fromarray(np.dstack([rgb, a]), "RGBA").save(tmp_path / "a.png")
    got, alpha = read_image(tmp_path / "a.png")
    np.testing.assert_array_equal(alpha, a)
    want = rgb * (a[..., None] / 255.0) + 255.0 * (1 - a[..., None] / 255.0)
    assert np.abs(got.astype(float) - want).max() <= 0.5 + 1e-9  # correctly rounded
    assert (got[0] == 255).all()  # transparent -> white
    np.testing.assert_array_equal(got[1], rgb[1])  # opaque -> the colour


def test_read_grayscale_and_grey_alpha(tmp_path):
    g = _rgb()[:, :, 0]
    Image.fromarray(g, "L").save(tmp_path / "g.png")
    got, alpha = read_image(tmp_path / "g.png")
    assert alpha is None and got.shape == (30, 40, 3)
    for c in range(3):
        np.testing.assert_array_equal(got[:, :, c], g)
    a = np.full_like(g, 255)
    a[:, :20] = 0
    Image.fromarray(np.dstack([g, a]), "LA").save(tmp_path / "la.png")
    got, alpha = read_image(tmp_path / "la.png")
    np.testing.assert_array_equal(alpha, a)
    assert (got[:, :20] == 255).all()
    np.testing.assert_array_equal(got[:, 20:, 1], g[:, 20:])


def test_read_palette_png(tmp_path):
    idx = (np.arange(30 * 40).reshape(30, 40) % 3).astype(np.uint8)
    palette = [255, 0, 0, 0, 255, 0, 0, 0, 255]
    im = Image.fromarray(idx, "P")
    im.putpalette(palette)
    im.save(tmp_path / "p.png")
    got, alpha = read_image(tmp_path / "p.png")
    assert alpha is None
    np.testing.assert_array_equal(got, np.array(palette, np.uint8).reshape(3, 3)[idx])
    im.save(tmp_path / "pt.png", transparency=1)  # green is transparent
    got, alpha = read_image(tmp_path / "pt.png")
    np.testing.assert_array_equal(alpha, np.where(idx == 1, 0, 255))
    assert (got[idx == 1] == 255).all() and (got[idx == 0] == [255, 0, 0]).all()


def test_read_16bit_png(tmp_path):
    k = np.random.default_rng(2).integers(0, 256, (30, 40, 3)).astype(np.uint16)
    v = k * 257  # 16-bit values whose 8-bit equivalent is exactly k
    cv2.imwrite(str(tmp_path / "g16.png"), v[:, :, 0])
    cv2.imwrite(str(tmp_path / "c16.png"), v[:, :, ::-1])
    assert Image.open(tmp_path / "g16.png").mode.startswith("I")
    got, alpha = read_image(tmp_path / "g16.png")
    assert alpha is None and got.dtype == np.uint8
    np.testing.assert_array_equal(got, np.repeat(k[:, :, :1], 3, axis=2))
    got, alpha = read_image(tmp_path / "c16.png")
    np.testing.assert_array_equal(got, k)


def test_read_jpeg_applies_exif_orientation(tmp_path):
    stored = np.full((40, 60, 3), 255, np.uint8)  # stored 60 wide, 40 high
    stored[:16, :16] = (255, 0, 0)  # red block at the stored top-left
    exif = Image.Exif()
    exif[0x0112] = 6  # "rotate 90 degrees clockwise to display"
    Image.fromarray(stored).save(tmp_path / "phone.jpg", exif=exif, quality=95)
    got, alpha = read_image(tmp_path / "phone.jpg")
    assert alpha is None and got.shape == (60, 40, 3)  # displayed upright: 40 wide, 60 high
    # Turning clockwise takes the top-left corner to the top-right.
    assert (np.abs(got[2:14, -14:-2].astype(int) - (255, 0, 0)) < 40).all()
    assert (got[-14:-2, 2:14] > 215).all()


def test_read_large_phone_jpeg(tmp_path):
    h, w = 3024, 4032
    grad = (np.arange(w, dtype=np.uint16) * 255 // (w - 1)).astype(np.uint8)
    photo = np.empty((h, w, 3), np.uint8)
    photo[:] = grad[None, :, None]
    photo[1000:2000, 1500:2500] = (20, 200, 60)
    ok, buf = cv2.imencode(".jpg", photo[:, :, ::-1], [cv2.IMWRITE_JPEG_QUALITY, 90])
    assert ok
    (tmp_path / "big.jpg").write_bytes(buf.tobytes())
    got, alpha = read_image(tmp_path / "big.jpg")
    assert alpha is None and got.shape == (h, w, 3) and got.dtype == np.uint8
    assert np.abs(got[1500, 2000].astype(int) - (20, 200, 60)).max() < 8
    crop = crop_square(got, square_box((1500, 1000, 2500, 2000)), 128)
    assert crop.shape == (128, 128, 3)
    assert np.abs(crop[64, 64].astype(int) - (20, 200, 60)).max() < 8


def test_read_image_errors(tmp_path):
    with pytest.raises(InputError, match=r"nope\.png: expected an existing image file, got no such file"):
        read_image(tmp_path / "nope.png")
    with pytest.raises(InputError, match=r"got a folder"):
        read_image(tmp_path)
    (tmp_path / "empty.png").write_bytes(b"")
    with pytest.raises(InputError, match=r"empty\.png: .*got an empty file"):
        read_image(tmp_path / "empty.png")
    (tmp_path / "notes.png").write_bytes(b"these are not the pixels you are looking for\n" * 10)
    with pytest.raises(InputError, match=r"notes\.png: expected an image \(PNG or JPEG\), got a file "
                                         r"that is not a readable image$"):
        read_image(tmp_path / "notes.png")


@pytest.mark.parametrize("ext", [".png", ".jpg"])
def test_read_truncated(tmp_path, ext):
    good = tmp_path / f"good{ext}"
    cv2.imwrite(str(good), _rgb(120, 160))
    data = good.read_bytes()
    bad = tmp_path / f"cut{ext}"
    bad.write_bytes(data[:len(data) // 2])
    for read in (read_image, read_mask):
        with pytest.raises(InputError, match=rf"cut\{ext}: expected a complete (image|mask), got "
                                             r"a truncated file"):
            read(bad)


def test_truncated_detected_even_if_someone_enabled_loading_them(tmp_path, monkeypatch):
    assert ImageFile.LOAD_TRUNCATED_IMAGES is False  # importing the module leaves it off
    cv2.imwrite(str(tmp_path / "good.png"), _rgb(120, 160))
    data = (tmp_path / "good.png").read_bytes()
    (tmp_path / "cut.png").write_bytes(data[:len(data) // 2])
    monkeypatch.setattr(ImageFile, "LOAD_TRUNCATED_IMAGES", True)
    with pytest.raises(InputError, match="truncated"):
        read_image(tmp_path / "cut.png")
    assert ImageFile.LOAD_TRUNCATED_IMAGES is True  # restored


def test_read_zero_size_and_too_large(tmp_path):
    with pytest.raises(InputError, match=r"zero\.png: expected a non-empty image, got a zero-size "
                                         r"image 0x10 \(WxH\)"):
        read_image(_png_header(tmp_path / "zero.png", 0, 10))
    ok, buf = cv2.imencode(".jpg", _rgb(16, 16))
    data = bytearray(buf.tobytes())
    sof = data.index(b"\xff\xc0")
    data[sof + 5:sof + 7] = b"\x00\x00"  # height 0 in the frame header
    (tmp_path / "zero.jpg").write_bytes(bytes(data))
    with pytest.raises(InputError, match=r"zero\.jpg: .*zero-size image 16x0 \(WxH\)"):
        read_image(tmp_path / "zero.jpg")
    # 108 MP (Pillow only warns) and 200 MP (Pillow refuses): both get our message.
    for w, h, mp in [(12000, 9000, "108.0"), (20000, 10000, "200.0")]:
        with pytest.raises(InputError, match=rf"huge\.png: image is {w}x{h} \(WxH\) = {mp} "
                                             r"megapixels, the limit is 100 megapixels"):
            read_image(_png_header(tmp_path / "huge.png", w, h))
    assert MAX_IMAGE_PIXELS == 100_000_000


# --------------------------------------------------------------------------- read_mask

def test_read_mask_grey_rgb_rgba(tmp_path):
    m = _disk(30, 40, 20, 15, 9)
    Image.fromarray(np.where(m, 200, 40).astype(np.uint8)).save(tmp_path / "l.png")
    np.testing.assert_array_equal(read_mask(tmp_path / "l.png", shape=(30, 40)), m)
    Image.fromarray(m).save(tmp_path / "one.png")  # mode "1"
    np.testing.assert_array_equal(read_mask(tmp_path / "one.png"), m)

    rgb = np.zeros((30, 40, 3), np.uint8)
    rgb[m] = 255
    rgb[0, 0] = (255, 0, 0)  # luminance 76: off
    rgb[0, 1] = (0, 200, 0)  # luminance 117: off
    rgb[0, 2] = (150, 150, 150)  # on
    want = m.copy()
    want[0, 2] = True
    Image.fromarray(rgb).save(tmp_path / "rgb.png")
    np.testing.assert_array_equal(read_mask(tmp_path / "rgb.png", shape=(30, 40, 3)), want)

    # RGBA with a real alpha: the alpha decides (the colour is white everywhere).
    rgba = np.dstack([np.full((30, 40, 3), 255, np.uint8), np.where(m, 255, 0).astype(np.uint8)])
    Image.fromarray(rgba, "RGBA").save(tmp_path / "alpha.png")
    np.testing.assert_array_equal(read_mask(tmp_path / "alpha.png"), m)
    # RGBA fully opaque: the colour decides.
    Image.fromarray(np.dstack([rgb, np.full((30, 40), 255, np.uint8)]), "RGBA").save(tmp_path / "op.png")
    np.testing.assert_array_equal(read_mask(tmp_path / "op.png"), want)


def test_read_noisy_jpeg_mask(tmp_path):
    m = _disk(120, 160, 80, 60, 40)
    ok, buf = cv2.imencode(".jpg", np.where(m, 255, 0).astype(np.uint8), [cv2.IMWRITE_JPEG_QUALITY, 40])
    (tmp_path / "m.jpg").write_bytes(buf.tobytes())
    got = read_mask(tmp_path / "m.jpg", shape=(120, 160))
    assert got.dtype == bool and (got & m).sum() / (got | m).sum() > 0.98


def test_read_mask_errors(tmp_path):
    m = np.zeros((200, 300), np.uint8)
    m[50:60, 70:90] = 255
    cv2.imwrite(str(tmp_path / "mask.png"), m)
    with pytest.raises(InputError, match=r"mask\.png: mask is 300x200 \(WxH\), the image is 400x300$"):
        read_mask(tmp_path / "mask.png", shape=(300, 400))
    cv2.imwrite(str(tmp_path / "blank.png"), np.full((200, 300), 100, np.uint8))  # all <= 127
    with pytest.raises(InputError, match=r"blank\.png: empty mask \(no foreground pixel\)$"):
        read_mask(tmp_path / "blank.png")
    with pytest.raises(InputError, match=r"no\.png: expected an existing mask file"):
        read_mask(tmp_path / "no.png")
    (tmp_path / "junk.png").write_bytes(b"\x00\x01" * 100)
    with pytest.raises(InputError, match=r"junk\.png: expected a mask"):
        read_mask(tmp_path / "junk.png")


# --------------------------------------------------------------------------- boxes

def test_mask_bbox():
    m = np.zeros((10, 12), bool)
    m[3, 4] = True
    assert mask_bbox(m) == (4, 3, 5, 4)
    m[7, 10] = True
    assert mask_bbox(m) == (4, 3, 11, 8)
    assert mask_bbox(m.astype(np.uint8)) == (4, 3, 11, 8)
    assert mask_bbox(np.ones((5, 6), bool)) == (0, 0, 6, 5)
    with pytest.raises(InputError, match=r"empty mask \(no foreground pixel\)"):
        mask_bbox(np.zeros((4, 4), bool))
    with pytest.raises(ShapeError, match="2-D"):
        mask_bbox(np.ones((2, 2, 2), bool))


def test_square_box():
    assert square_box((10, 20, 50, 40), pad=0) == (30.0, 30.0, 40.0)
    assert square_box((10, 20, 50, 40)) == pytest.approx((30.0, 30.0, 52.0))
    assert square_box((0, 0, 10, 30), pad=0.5) == (5.0, 15.0, 60.0)  # the taller side counts
    with pytest.raises(Img2ProgError, match=r"pad >= 0, got -0.1"):
        square_box((0, 0, 10, 10), pad=-0.1)
    with pytest.raises(Img2ProgError, match="x1 > x0"):
        square_box((5, 0, 5, 10))


def test_box_to_image():
    a = box_to_image((50.0, 40.0, 20.0), 10)
    np.testing.assert_allclose(a, [[2, 0, 40], [0, 2, 30]])
    # crop pixel (row 3, column 7) centre -> image (40 + 7.5 * 2, 30 + 3.5 * 2)
    np.testing.assert_allclose(a @ [7.5, 3.5, 1], [55.0, 37.0])
    with pytest.raises(Img2ProgError, match="side > 0"):
        box_to_image((1, 1, 0), 10)


# --------------------------------------------------------------------------- crop geometry

def _reference_crop(img, box, size, fill, value):
    """Nearest-neighbour crop by hand: (sample coordinates, the crop, and a 'tie' mask)."""
    cx, cy, side = box
    s = side / size
    u = cx - side / 2 + (np.arange(size) + 0.5) * s  # x of the output column centres
    v = cy - side / 2 + (np.arange(size) + 0.5) * s  # y of the output row centres
    h, w = img.shape[:2]
    out = np.empty((size, size) + img.shape[2:], img.dtype)
    for i in range(size):
        for j in range(size):
            r, c = math.floor(v[i]), math.floor(u[j])  # the pixel [c, c+1) x [r, r+1) holding it
            if 0 <= r < h and 0 <= c < w:
                out[i, j] = img[r, c]
            elif fill == "replicate":
                out[i, j] = img[min(max(r, 0), h - 1), min(max(c, 0), w - 1)]
            else:
                out[i, j] = value
    # Samples within 1e-3 of a pixel edge may go either way (OpenCV's fixed-point maths).
    def near_edge(t):
        return np.abs(t - np.round(t)) < 1e-3
    tie = near_edge(v)[:, None] | near_edge(u)[None, :]
    return out, tie


BOXES = [
    (20.0, 15.0, 10.0, 10),     # inside, one pixel per output pixel
    (17.3, 12.1, 13.7, 32),     # inside, upscaled, off-grid
    (21.7, 14.2, 37.9, 9),      # downscaled, a little past every border
    (3.2, 28.4, 18.5, 16),      # past the left and bottom borders
    (44.6, -3.3, 22.0, 20),     # past the right and top borders
    (-30.0, -30.0, 12.0, 8),    # entirely outside
    (20.0, 15.0, 120.0, 24),    # much larger than the image
]


@pytest.mark.parametrize("box", BOXES)
@pytest.mark.parametrize("fill", ["replicate", "constant"])
@pytest.mark.parametrize("kind", ["u8", "rgb", "f32", "bool"])
def test_crop_square_nearest_matches_reference(box, fill, kind):
    rng = np.random.default_rng(3)
    img = {"u8": lambda: rng.integers(0, 256, (30, 40), dtype=np.uint8),
           "rgb": lambda: rng.integers(0, 256, (30, 40, 3), dtype=np.uint8),
           "f32": lambda: rng.random((30, 40), dtype=np.float32),
           "bool": lambda: rng.random((30, 40)) < 0.5}[kind]()
    *b, size = box
    value = True if kind == "bool" else 7
    got = crop_square(img, tuple(b), size, interpolation="nearest", fill=fill, value=value)
    want, tie = _reference_crop(img, b, size, fill, value)
    assert got.shape == want.shape and got.dtype == img.dtype
    np.testing.assert_array_equal(got[~tie], want[~tie])
    if kind == "bool":  # bool is always nearest, whatever was asked
        again = crop_square(img, tuple(b), size, interpolation="area", fill=fill, value=value)
        np.testing.assert_array_equal(again, got)


@pytest.mark.parametrize("interpolation,side,size", [("linear", 17.3, 32), ("area", 83.0, 8),
                                                     ("area", 200.0, 16)])
def test_crop_square_half_pixel_convention_on_a_ramp(interpolation, side, size):
    # Pixel column c holds c + 0.5, the x of its centre: any exact interpolation of this
    # ramp returns the sample x itself (in the interior, where no border is involved).
    img = np.broadcast_to(np.arange(400, dtype=np.float64) + 0.5, (300, 400)).copy()
    box = (201.3, 150.7, side)
    got = crop_square(img, box, size, interpolation=interpolation)
    x = box[0] - side / 2 + (np.arange(size) + 0.5) * side / size
    # OpenCV's bilinear weights are in 1/32 steps: up to 1/64 of a (possibly pre-shrunk) pixel.
    tol = (1 / 64 + 1e-3) * max(1.0, side / size)
    np.testing.assert_allclose(got, np.broadcast_to(x, (size, size)), atol=tol)


def test_crop_square_channels_dtypes_and_errors():
    img = np.random.default_rng(4).random((20, 30, 5)).astype(np.float16)
    got = crop_square(img, (15, 10, 12), 6, interpolation="linear")
    assert got.shape == (6, 6, 5) and got.dtype == np.float16
    one = crop_square(np.zeros((20, 30, 1), np.uint8), (15, 10, 12), 6)
    assert one.shape == (6, 6, 1)
    out = crop_square(np.zeros((20, 30), np.uint16), (-100, -100, 10), 4, fill="constant", value=9)
    assert (out == 9).all() and out.dtype == np.uint16
    with pytest.raises(Img2ProgError, match="interpolation"):
        crop_square(img, (15, 10, 12), 6, interpolation="cubic")
    with pytest.raises(Img2ProgError, match="fill"):
        crop_square(img, (15, 10, 12), 6, fill="reflect")
    with pytest.raises(Img2ProgError, match="size"):
        crop_square(img, (15, 10, 12), 0)
    with pytest.raises(ShapeError, match="dtype"):
        crop_square(np.zeros((4, 4), np.int64), (2, 2, 2), 2)
    with pytest.raises(ShapeError, match=r"got shape \(4,\)"):
        crop_square(np.zeros(4), (2, 2, 2), 2)


def test_crop_big_photo_is_fast_and_not_aliased():
    h, w = 3024, 4032
    checker = (np.indices((h, w)).sum(axis=0) % 2 * 255).astype(np.uint8)
    photo = np.repeat(checker[:, :, None], 3, axis=2)
    box = (2016.0, 1512.0, 2900.0)
    times = []
    for _ in range(3):
        t = time.perf_counter()
        crop = crop_square(photo, box, 128)  # "area"
        times.append(time.perf_counter() - t)
    assert min(times) < 0.5
    assert crop.shape == (128, 128, 3)
    assert abs(crop.mean() - 127.5) < 1.5 and crop.std() < 2.0  # a uniform grey
    aliased = crop_square(photo, box, 128, interpolation="nearest")
    assert aliased.std() > 60  # without the low-pass the checkerboard aliases


def test_fit_square_letterboxes():
    img = _rgb(30, 50)
    sq, box = fit_square(img, 50, fill="constant", value=255)
    assert box == (25.0, 15.0, 50.0)
    assert sq.shape == (50, 50, 3)
    np.testing.assert_array_equal(sq[10:40], img)
    assert (sq[:10] == 255).all() and (sq[40:] == 255).all()
    tall, box = fit_square(img[:, :20], 10, interpolation="nearest")
    assert box == (10.0, 15.0, 30.0) and tall.shape == (10, 10, 3)


# --------------------------------------------------------------------------- paste_back

def _boundary(m, width):
    k = np.ones((2 * width + 1, 2 * width + 1), np.uint8)
    u8 = m.astype(np.uint8)
    return cv2.dilate(u8, k).astype(bool) & ~cv2.erode(u8, k, borderType=cv2.BORDER_REPLICATE).astype(bool)


@pytest.mark.parametrize("size", [256, 64])
@pytest.mark.parametrize("where", [(200, 150, 50), (380, 20, 60)])  # inside; past the corner
def test_crop_then_paste_back_round_trip(size, where):
    h, w = 300, 400
    m = _disk(h, w, *where)
    box = square_box(mask_bbox(m))
    crop = crop_square(m, box, size)
    assert crop.dtype == bool and crop.shape == (size, size)
    back = paste_back(crop, box, (h, w, 3))
    assert back.shape == (h, w) and back.dtype == bool
    s = box[2] / size
    differ = back != m
    assert not (differ & ~_boundary(m, math.ceil(s / 2) + 1)).any()  # only at the edge
    assert differ.sum() < 0.05 * m.sum()
    # Zero outside the box.
    x0, y0 = box[0] - box[2] / 2, box[1] - box[2] / 2
    yy, xx = np.mgrid[0:h, 0:w] + 0.5
    outside = (xx < x0) | (xx >= x0 + box[2]) | (yy < y0) | (yy >= y0 + box[2])
    full = paste_back(np.ones((size, size, 2), np.float32), box, (h, w), interpolation="linear")
    assert full.shape == (h, w, 2)
    assert (full[outside] == 0).all() and (full[~outside] == 1).all()


def test_paste_back_errors():
    with pytest.raises(ShapeError, match="square"):
        paste_back(np.zeros((4, 5)), (2, 2, 4), (10, 10))
    with pytest.raises(Img2ProgError, match="interpolation"):
        paste_back(np.zeros((4, 4)), (2, 2, 4), (10, 10), interpolation="area")
    with pytest.raises(ShapeError, match="image_shape"):
        paste_back(np.zeros((4, 4)), (2, 2, 4), (0, 10))


# --------------------------------------------------------------------------- Pix3D

@pytest.mark.skipif(not (PIX3D_IMG.is_file() and PIX3D_MASK.is_file()),
                    reason="shared Pix3D photo/mask not available")
def test_pix3d_photo_and_mask():
    # Pix3D (Sun et al., CVPR 2018) is licensed CC BY 4.0.
    rgb, alpha = read_image(PIX3D_IMG)
    mask = read_mask(PIX3D_MASK, shape=rgb.shape)
    assert rgb.ndim == 3 and rgb.shape[:2] == mask.shape and alpha is None
    box = square_box(mask_bbox(mask))
    crop = crop_square(rgb, box, 128)
    cmask = crop_square(mask, box, 128)
    assert crop.shape == (128, 128, 3) and cmask.shape == (128, 128)
    # The object fills the padded square: its box spans about 1 / 1.3 of it, centred.
    x0, y0, x1, y1 = mask_bbox(cmask)
    assert min(x0, y0) >= 10 and max(x1, y1) <= 118 and max(x1 - x0, y1 - y0) >= 90
    border = np.ones((128, 128), bool)
    border[8:-8, 8:-8] = False
    assert cmask[border].mean() < 0.01
    s = box[2] / 128
    assert abs(cmask.sum() * s * s / mask.sum() - 1) < 0.05  # the area survives the resize
