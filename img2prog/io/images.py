"""Photos and masks: read them, and crop the object's square for the image stage.

This is the photo side of the MarrNet-style image stage (``img2prog reconstruct IMAGE
[--mask MASK]``): read a photo (and optionally its object mask), take the mask's
bounding box, pad it to a square, and resample that square to the network's input size;
afterwards, put predicted maps back over the photo.

Conventions
-----------
* **Pixel coordinates** are continuous: pixel ``(row i, column j)`` covers
  ``[j, j + 1) x [i, i + 1)`` in ``(x, y)``, so its centre is ``(j + 0.5, i + 0.5)``;
  x runs along columns (width W), y along rows (height H).  Arrays are indexed
  ``[y, x]`` as usual: images are ``(H, W)`` or ``(H, W, C)``.
* A **bounding box** is ``(x0, y0, x1, y1)``, half-open in whole pixels: the on
  pixels have columns ``x0 <= j < x1`` and rows ``y0 <= i < y1``.
* A **square box** is ``(cx, cy, side)`` in continuous coordinates: the square
  ``[cx - side/2, cx + side/2) x [cy - side/2, cy + side/2)``.  It may reach past the
  image border; the part outside is filled (``fill="replicate"`` or ``"constant"``).
* Cropping ``box`` to ``size`` pixels maps crop pixel centre ``j + 0.5`` to image
  coordinate ``x0 + (j + 0.5) * side / size`` (``x0 = cx - side / 2``; the same in y),
  i.e. the crop is the box sampled on a ``size`` x ``size`` grid of cell centres.
  :func:`box_to_image` is that map as a 2x3 affine; :func:`paste_back` inverts it.

The crop and resize are **one** ``cv2.warpAffine`` with that affine (shifted by half a
pixel to OpenCV's convention, where pixel centres are the integers), not a slice and
then a resize: one resampling is sharper than two, a box past the border needs no
padded copy of the photo, sub-pixel boxes stay exact, and the inverse used by
:func:`paste_back` is the exact inverse.  Strong downscaling needs a low-pass first:
with ``interpolation="area"`` and more than 2 photo pixels per output pixel, only the
part of the photo under the box is first shrunk with ``cv2.resize(INTER_AREA)`` to
about one pixel per output pixel (an exact box average, so a fine pattern becomes its
mean instead of aliasing), and the affine is adjusted to that shrunk grid.

Reading uses Pillow, which detects truncated files; ``ImageFile.LOAD_TRUNCATED_IMAGES``
is never turned on here (and is switched off while reading should some other code have
turned it on).  JPEG (and other) EXIF orientation is applied, as photo viewers do.
"""
from __future__ import annotations

import math
import os
import re
import struct
import threading
import warnings
from pathlib import Path
from typing import Any

import cv2
import numpy as np
from PIL import Image, ImageFile, ImageOps, UnidentifiedImageError

from img2prog.core.errors import Img2ProgError, InputError, ShapeError

__all__ = [
    "MAX_IMAGE_PIXELS",
    "box_to_image",
    "crop_square",
    "fit_square",
    "mask_bbox",
    "paste_back",
    "read_image",
    "read_mask",
    "square_box",
]

MAX_IMAGE_PIXELS: int = 100_000_000
"""Largest photo read, in pixels (100 megapixels; a 4032 x 3024 phone photo is 12.2)."""

_THRESHOLD = 127  # a mask pixel is on where its 8-bit value is > 127 (JPEG masks are noisy)
_AREA_PREDOWNSCALE = 2.0  # "area" shrinks the photo first above this many pixels per output pixel
_CV_MAX_SIDE = 32767  # cv2.remap/warpAffine hold source coordinates in int16
_INTERPOLATIONS = {"area": cv2.INTER_LINEAR, "linear": cv2.INTER_LINEAR, "nearest": cv2.INTER_NEAREST}
_FILLS = {"replicate": cv2.BORDER_REPLICATE, "constant": cv2.BORDER_CONSTANT}
_CV_DTYPES = (np.uint8, np.uint16, np.int16, np.float32, np.float64)
_EXIF_ORIENTATION = 0x0112
_SNIFF_BYTES = 1 << 20
_JPEG_SOF = {0xC0, 0xC1, 0xC2, 0xC3, 0xC5, 0xC6, 0xC7, 0xC9, 0xCA, 0xCB, 0xCD, 0xCE, 0xCF}
_TRUNCATED_LOCK = threading.Lock()


# --------------------------------------------------------------------------- decoding

def _declared_size(path: Path) -> tuple[int, int] | None:
    """(width, height) written in a PNG or JPEG header, or None (used for error messages)."""
    try:
        with open(path, "rb") as f:
            head = f.read(_SNIFF_BYTES)
    except OSError:
        return None
    if head[:8] == b"\x89PNG\r\n\x1a\n" and head[12:16] == b"IHDR" and len(head) >= 24:
        return struct.unpack(">II", head[16:24])
    if head[:2] != b"\xff\xd8":
        return None
    i = 2
    while i + 9 <= len(head):
        if head[i] != 0xFF:
            return None
        marker = head[i + 1]
        if marker == 0xFF:  # fill byte
            i += 1
            continue
        if marker == 0x01 or 0xD0 <= marker <= 0xD9:  # markers without a length
            i += 2
            continue
        if marker in _JPEG_SOF:
            h, w = struct.unpack(">HH", head[i + 5:i + 9])
            return w, h
        i += 2 + struct.unpack(">H", head[i + 2:i + 4])[0]
    return None


def _too_large(path: Path, size: tuple[int, int] | None, pixels: int | None) -> InputError:
    if size is not None:
        w, h = size
        got = f"{w}x{h} (WxH) = {w * h / 1e6:.1f} megapixels"
    else:
        got = f"{pixels / 1e6:.1f} megapixels" if pixels else "too large"
    return InputError(f"{path}: image is {got}, the limit is {MAX_IMAGE_PIXELS / 1e6:g} megapixels")


def _open(path: str | os.PathLike, what: str) -> Image.Image:
    """Open, check, fully decode and EXIF-orient an image file; one-line InputError otherwise."""
    p = Path(path)
    an = "an" if what[0] in "aeiou" else "a"
    if not p.exists():
        raise InputError(f"{p}: expected an existing {what} file, got no such file")
    if not p.is_file():
        raise InputError(f"{p}: expected {an} {what} file, got a folder or special file")
    if p.stat().st_size == 0:
        raise InputError(f"{p}: expected {an} {what} file (PNG or JPEG), got an empty file")
    with warnings.catch_warnings():
        # Pillow warns from 89.5 megapixels on; our own limit (MAX_IMAGE_PIXELS) is checked below.
        warnings.simplefilter("ignore", Image.DecompressionBombWarning)
        try:
            im = Image.open(p)
        except Image.DecompressionBombError as exc:
            m = re.search(r"\((\d+) pixels\)", str(exc))
            pixels = int(m.group(1)) if m else None
            raise _too_large(p, _declared_size(p), pixels) from None
        except UnidentifiedImageError:
            size = _declared_size(p)
            if size is not None and 0 in size:
                raise InputError(f"{p}: expected a non-empty {what}, got a zero-size image "
                                 f"{size[0]}x{size[1]} (WxH)") from None
            raise InputError(f"{p}: expected {an} {what} (PNG or JPEG), got a file that is not "
                             f"a readable image") from None
        except MemoryError:
            raise
        except Exception as exc:  # noqa: BLE001 - plugins raise OSError, SyntaxError, ValueError, ...
            raise InputError(f"{p}: expected a readable {what}, got {type(exc).__name__}: "
                             f"{exc}") from None
        try:
            w, h = im.size
            if w <= 0 or h <= 0:
                raise InputError(f"{p}: expected a non-empty {what}, got a zero-size image "
                                 f"{w}x{h} (WxH)")
            if w * h > MAX_IMAGE_PIXELS:
                raise _too_large(p, (w, h), None)
            _load(im, p, what)
        except BaseException:
            im.close()
            raise
    return _orient(im)


def _load(im: Image.Image, p: Path, what: str) -> None:
    """``im.load()``, with truncated files an error even if someone turned that off."""
    try:
        if ImageFile.LOAD_TRUNCATED_IMAGES:  # set by other code: switch it off while we read
            with _TRUNCATED_LOCK:
                saved, ImageFile.LOAD_TRUNCATED_IMAGES = ImageFile.LOAD_TRUNCATED_IMAGES, False
                try:
                    im.load()
                finally:
                    ImageFile.LOAD_TRUNCATED_IMAGES = saved
        else:
            im.load()
    except MemoryError:
        raise
    except Exception as exc:  # noqa: BLE001 - decoders raise OSError, SyntaxError, ValueError, ...
        msg = str(exc)
        if "truncated" in msg.lower() or isinstance(exc, EOFError):
            raise InputError(f"{p}: expected a complete {what}, got a truncated file "
                             f"({msg})") from None
        raise InputError(f"{p}: expected a readable {what}, got a corrupt file "
                         f"({type(exc).__name__}: {msg})") from None


def _orient(im: Image.Image) -> Image.Image:
    """Apply the EXIF orientation tag (phone photos); broken EXIF is ignored."""
    try:
        orientation = im.getexif().get(_EXIF_ORIENTATION, 1)
    except Exception:  # noqa: BLE001 - metadata only: a broken EXIF block must not stop a read
        orientation = 1
    if orientation in (2, 3, 4, 5, 6, 7, 8):
        out = ImageOps.exif_transpose(im)
        im.close()
        return out
    return im


def _to_uint8(arr: np.ndarray) -> np.ndarray:
    """16-bit (or wider integer) samples to 8 bit by their high byte, as Pillow does for RGB."""
    if arr.dtype == np.uint8:
        return arr
    return (np.clip(arr, 0, 65535).astype(np.uint32) >> 8).astype(np.uint8)


def _over_white(color: np.ndarray, alpha: np.ndarray) -> np.ndarray:
    """Composite (H, W, C) uint8 colour over white with (H, W) uint8 alpha, row block by block."""
    out = np.empty(color.shape, dtype=np.uint8)
    step = max(1, (1 << 21) // max(1, color.shape[1] * color.shape[2]))  # ~4 MB of uint16 at a time
    for r in range(0, color.shape[0], step):
        c = color[r:r + step].astype(np.uint16)
        a = alpha[r:r + step, :, None].astype(np.uint16)
        c *= a
        c += 255 * (255 - a) + 127  # at most 255 * 255 + 127: fits uint16
        c //= 255
        out[r:r + step] = c
    return out


# --------------------------------------------------------------------------- reading

def read_image(path: str | os.PathLike) -> tuple[np.ndarray, np.ndarray | None]:
    """Read a photo as 8-bit RGB, with its alpha channel if it has one.

    RGBA (and grey + alpha, and palette images with a transparent colour) come back
    composited over white, alpha separately.  Greyscale is replicated to three
    channels; 16-bit images keep their high byte; the EXIF orientation is applied.

    Args:
        path: a PNG or JPEG file (any format Pillow reads works), at most
            :data:`MAX_IMAGE_PIXELS` pixels.

    Returns:
        rgb: (H, W, 3) uint8, H x W as displayed (after the EXIF rotation).
        alpha: (H, W) uint8 (255 = opaque), or None for an image without alpha.

    Raises:
        InputError: a missing or empty file, a file that is not an image, a truncated or
            corrupt image, a zero-size image, or one over :data:`MAX_IMAGE_PIXELS`.
    """
    im = _open(path, "image")
    try:
        mode = im.mode
        if mode == "P":
            mode = "RGBA" if "transparency" in im.info else "RGB"
            im = im.convert(mode)
        elif mode == "PA":
            mode = "RGBA"
            im = im.convert(mode)
        elif mode in ("RGBa", "La"):  # premultiplied alpha
            mode = "RGBA" if mode == "RGBa" else "LA"
            im = im.convert(mode)
        elif mode == "1":
            mode = "L"
            im = im.convert(mode)
        elif mode not in ("RGB", "RGBA", "L", "LA") and not mode.startswith("I"):
            mode = "RGB"  # CMYK, YCbCr, LAB, HSV, F, ...
            im = im.convert(mode)
        arr = np.asarray(im)
    finally:
        im.close()
    if mode.startswith("I"):  # I;16, I;16B, I;16L, I (16-bit greyscale PNG)
        arr, mode = _to_uint8(arr), "L"
    if mode == "L":
        return np.repeat(arr[:, :, None], 3, axis=2), None
    if mode == "RGB":  # np.asarray of a Pillow image is read-only: copy, after closing it
        return (arr if arr.flags.writeable else arr.copy()), None
    alpha = np.ascontiguousarray(arr[:, :, -1])
    color = arr[:, :, :-1]
    rgb = _over_white(color, alpha)
    if rgb.shape[2] == 1:
        rgb = np.repeat(rgb, 3, axis=2)
    return rgb, alpha


def read_mask(path: str | os.PathLike, *, shape: tuple[int, ...] | None = None) -> np.ndarray:
    """Read an object mask: on where the pixel is > 127 (of 255).

    Greyscale masks use their value; colour masks their luminance (ITU-R 601, as Pillow's
    ``convert("L")``: pure red or blue stays off); RGBA / grey + alpha masks use the alpha
    channel when it is not all 255, else the colour.  16-bit masks keep their high byte.
    The EXIF orientation is applied, as for :func:`read_image`.

    Args:
        path: a PNG or JPEG file (a noisy JPEG mask is fine: the threshold is 127).
        shape: (H, W) of the image the mask belongs to (an (H, W, C) shape works too);
            a mask of another size is an error.

    Returns:
        mask: (H, W) bool.

    Raises:
        InputError: an unreadable, truncated or zero-size file (as :func:`read_image`), a
            mask of another size than ``shape``, or a mask without any on pixel.
    """
    p = Path(path)
    im = _open(p, "mask")
    try:
        if im.mode == "P":
            im = im.convert("RGBA" if "transparency" in im.info else "RGB")
        elif im.mode in ("PA", "RGBa"):
            im = im.convert("RGBA")
        elif im.mode == "La":
            im = im.convert("LA")
        if im.mode == "1":
            on = np.array(im, dtype=bool)
        elif im.mode.startswith("I"):
            on = _to_uint8(np.asarray(im)) > _THRESHOLD
        elif im.mode in ("RGBA", "LA"):
            alpha = np.asarray(im.getchannel("A"))
            if (alpha != 255).any():
                on = alpha > _THRESHOLD
            else:
                on = np.asarray(im.convert("L")) > _THRESHOLD
        else:
            on = np.asarray(im.convert("L")) > _THRESHOLD
    finally:
        im.close()
    if shape is not None:
        if len(shape) not in (2, 3):
            raise ShapeError(f"read_mask: expected shape (H, W), got {tuple(shape)}")
        h, w = int(shape[0]), int(shape[1])
        if on.shape != (h, w):
            raise InputError(f"{p}: mask is {on.shape[1]}x{on.shape[0]} (WxH), the image is "
                             f"{w}x{h}")
    if not on.any():
        raise InputError(f"{p}: empty mask (no foreground pixel)")
    return on


# --------------------------------------------------------------------------- boxes

def mask_bbox(mask: Any) -> tuple[int, int, int, int]:
    """Bounding box of a mask's on pixels.

    Args:
        mask: (H, W) bool (or numeric: on where non-zero).

    Returns:
        (x0, y0, x1, y1): half-open, in pixels; the on pixels have ``x0 <= column < x1``
        and ``y0 <= row < y1``.

    Raises:
        ShapeError: ``mask`` is not 2-D.
        InputError: no pixel is on.

    Example:
        >>> m = np.zeros((4, 6), bool); m[1:3, 2:5] = True
        >>> mask_bbox(m)
        (2, 1, 5, 3)
    """
    m = np.asarray(mask)
    if m.ndim != 2:
        raise ShapeError(f"mask: expected a 2-D (H, W) mask, got shape {m.shape}")
    cols = np.flatnonzero(m.any(axis=0))
    if cols.size == 0:
        raise InputError("mask: empty mask (no foreground pixel)")
    rows = np.flatnonzero(m.any(axis=1))
    return int(cols[0]), int(rows[0]), int(cols[-1]) + 1, int(rows[-1]) + 1


def square_box(bbox: tuple[float, float, float, float], *,
               pad: float = 0.15) -> tuple[float, float, float]:
    """The padded square around a bounding box (MarrNet crops the mask's box with padding).

    Args:
        bbox: (x0, y0, x1, y1) with ``x1 > x0`` and ``y1 > y0`` (e.g. :func:`mask_bbox`).
        pad: margin on each side, as a fraction of the longer side; ``>= 0``.

    Returns:
        (cx, cy, side): centred on the bbox centre, ``side = max(w, h) * (1 + 2 * pad)``.

    Raises:
        Img2ProgError: negative or non-finite ``pad``, or an empty / non-finite bbox.

    Example:
        >>> square_box((10, 20, 50, 40), pad=0.25)
        (30.0, 30.0, 60.0)
    """
    pad = float(pad)
    if not (math.isfinite(pad) and pad >= 0):
        raise Img2ProgError(f"square_box: expected pad >= 0, got {pad}")
    try:
        x0, y0, x1, y1 = (float(v) for v in bbox)
    except (TypeError, ValueError):
        raise Img2ProgError(f"square_box: expected bbox (x0, y0, x1, y1), got {bbox!r}") from None
    if not all(map(math.isfinite, (x0, y0, x1, y1))) or x1 <= x0 or y1 <= y0:
        raise Img2ProgError(f"square_box: expected bbox (x0, y0, x1, y1) with x1 > x0 and "
                            f"y1 > y0, got {bbox!r}")
    side = max(x1 - x0, y1 - y0) * (1.0 + 2.0 * pad)
    return (x0 + x1) / 2.0, (y0 + y1) / 2.0, side


def _check_box(box: Any, name: str = "box") -> tuple[float, float, float]:
    try:
        cx, cy, side = (float(v) for v in box)
    except (TypeError, ValueError):
        raise Img2ProgError(f"{name}: expected (cx, cy, side), got {box!r}") from None
    if not (math.isfinite(cx) and math.isfinite(cy) and math.isfinite(side) and side > 0):
        raise Img2ProgError(f"{name}: expected finite (cx, cy, side) with side > 0, got {box!r}")
    return cx, cy, side


def _check_size(size: Any) -> int:
    if isinstance(size, bool) or not isinstance(size, (int, np.integer)) or size < 1:
        raise Img2ProgError(f"size: expected an integer >= 1, got {size!r}")
    return int(size)


def box_to_image(box: tuple[float, float, float], size: int) -> np.ndarray:
    """The affine from crop coordinates to image coordinates (both continuous, module doc).

    Args:
        box: (cx, cy, side), the square that was cropped.
        size: side of the crop in pixels.

    Returns:
        (2, 3) float64 ``A``: image ``(x, y) = A @ (u, v, 1)`` for crop ``(u, v)``; crop
        pixel ``(row i, column j)`` has its centre ``(j + 0.5, i + 0.5)`` at image
        ``(x0 + (j + 0.5) * s, y0 + (i + 0.5) * s)``, ``s = side / size``.  (Subtract 0.5
        from the result for OpenCV drawing functions, whose pixel centres are integers.)

    Example:
        >>> box_to_image((50.0, 40.0, 20.0), 10).tolist()
        [[2.0, 0.0, 40.0], [0.0, 2.0, 30.0]]
    """
    cx, cy, side = _check_box(box)
    s = side / _check_size(size)
    return np.array([[s, 0.0, cx - side / 2.0], [0.0, s, cy - side / 2.0]])


# --------------------------------------------------------------------------- resampling

def _as_cv(img: Any, name: str) -> tuple[np.ndarray, np.dtype, bool]:
    """(array cv2 can warp, dtype to return, was bool); (H, W) or (H, W, C)."""
    a = np.asarray(img)
    if a.ndim not in (2, 3) or 0 in a.shape:
        raise ShapeError(f"{name}: expected a non-empty (H, W) or (H, W, C) array, got shape "
                         f"{a.shape}")
    if a.dtype == bool:
        return a.view(np.uint8), a.dtype, True
    if a.dtype == np.float16:
        return a.astype(np.float32), a.dtype, False
    if a.dtype.type not in _CV_DTYPES:
        raise ShapeError(f"{name}: expected dtype bool, uint8, uint16, int16, float16/32/64, "
                         f"got {a.dtype}")
    return a, a.dtype, False


def _warp(src: np.ndarray, m: np.ndarray, out_hw: tuple[int, int], flags: int,
          border: int, value: float) -> np.ndarray:
    """One cv2.warpAffine (``m`` maps output OpenCV coords to ``src`` OpenCV coords)."""
    out = cv2.warpAffine(np.ascontiguousarray(src), m, (out_hw[1], out_hw[0]),
                         flags=flags | cv2.WARP_INVERSE_MAP, borderMode=border,
                         borderValue=(value,) * 4)
    if src.ndim == 3 and out.ndim == 2:  # cv2 drops a trailing channel axis of 1
        out = out[:, :, None]
    return out


def crop_square(img: Any, box: tuple[float, float, float], size: int, *,
                interpolation: str = "area", fill: str = "replicate",
                value: float = 0) -> np.ndarray:
    """Crop the square ``box`` out of ``img`` and resample it to ``size`` x ``size``.

    Output pixel ``(i, j)`` samples the image at ``(x0 + (j + 0.5) * s, y0 + (i + 0.5) * s)``
    with ``s = side / size`` (module doc); one ``cv2.warpAffine``, after a
    ``cv2.resize(INTER_AREA)`` of the covered region when ``interpolation="area"`` and
    ``s > 2``, so a big photo does not alias.

    Args:
        img: (H, W) or (H, W, C); bool, uint8, uint16, int16 or float.  Bool images are
            always resampled by nearest neighbour and come back bool.
        box: (cx, cy, side) in image coordinates (see :func:`square_box`); may extend
            past the border.
        size: output side in pixels.
        interpolation: ``"area"`` (box average when shrinking, bilinear otherwise),
            ``"linear"`` (bilinear, no low-pass) or ``"nearest"`` (the pixel that
            contains the sample point).
        fill: outside the image, ``"replicate"`` the border pixels or use a
            ``"constant"`` ``value``.
        value: the constant for ``fill="constant"`` (every channel).

    Returns:
        (size, size) or (size, size, C), the dtype of ``img``.

    Raises:
        ShapeError: ``img`` is not a non-empty 2-D / 3-D array of a supported dtype.
        Img2ProgError: a bad ``box``, ``size``, ``interpolation`` or ``fill``.
    """
    if interpolation not in _INTERPOLATIONS:
        raise Img2ProgError(f"crop_square: expected interpolation in {list(_INTERPOLATIONS)}, "
                            f"got {interpolation!r}")
    if fill not in _FILLS:
        raise Img2ProgError(f"crop_square: expected fill in {list(_FILLS)}, got {fill!r}")
    cx, cy, side = _check_box(box)
    size = _check_size(size)
    src, dtype, is_bool = _as_cv(img, "img")
    if is_bool:
        interpolation, value = "nearest", float(bool(value))
    h, w = src.shape[:2]
    s = side / size
    x0, y0 = cx - side / 2.0, cy - side / 2.0
    # The image region the samples (and their bilinear neighbours) can touch, clamped to
    # the image but at least one pixel, so that "replicate" still sees the right border.
    rx0 = min(max(math.floor(x0) - 1, 0), w - 1)
    ry0 = min(max(math.floor(y0) - 1, 0), h - 1)
    rx1 = max(min(math.ceil(x0 + side) + 1, w), rx0 + 1)
    ry1 = max(min(math.ceil(y0 + side) + 1, h), ry0 + 1)
    region = src[ry0:ry1, rx0:rx1]
    kx = ky = 1.0  # region pixels -> (shrunk) region pixels
    if interpolation == "area" and s > _AREA_PREDOWNSCALE:
        nw = max(1, round((rx1 - rx0) / s))
        nh = max(1, round((ry1 - ry0) / s))
        kx, ky = nw / (rx1 - rx0), nh / (ry1 - ry0)
        region = cv2.resize(np.ascontiguousarray(region), (nw, nh), interpolation=cv2.INTER_AREA)
        if src.ndim == 3 and region.ndim == 2:
            region = region[:, :, None]
    if max(region.shape[:2]) > _CV_MAX_SIDE:
        raise ShapeError(f"img: the region under the box is {region.shape[1]}x{region.shape[0]} "
                         f"(WxH) pixels, OpenCV warps at most {_CV_MAX_SIDE} per side; use "
                         f"interpolation='area' or a smaller image")
    # Output OpenCV coord j <-> continuous j + 0.5 -> image x0 + (j + 0.5) s -> region
    # continuous (x - rx0) k -> region OpenCV coord minus 0.5.
    m = np.array([[s * kx, 0.0, (x0 - rx0 + 0.5 * s) * kx - 0.5],
                  [0.0, s * ky, (y0 - ry0 + 0.5 * s) * ky - 0.5]])
    out = _warp(region, m, (size, size), _INTERPOLATIONS[interpolation], _FILLS[fill], value)
    if is_bool:
        return out.astype(bool)
    return out.astype(dtype, copy=False)


def fit_square(img: Any, size: int, *, interpolation: str = "area", fill: str = "constant",
               value: float = 0) -> tuple[np.ndarray, tuple[float, float, float]]:
    """The whole image letterboxed into a ``size`` x ``size`` square (the no-mask path).

    Args:
        img: (H, W) or (H, W, C), as for :func:`crop_square`.
        size: output side in pixels.
        interpolation, fill, value: as for :func:`crop_square` (default: constant 0 bars).

    Returns:
        square: (size, size[, C]), the dtype of ``img``.
        box: (W / 2, H / 2, max(H, W)), the box used (for :func:`paste_back`).

    Raises:
        As :func:`crop_square`.
    """
    a = np.asarray(img)
    if a.ndim not in (2, 3) or 0 in a.shape:
        raise ShapeError(f"img: expected a non-empty (H, W) or (H, W, C) array, got shape "
                         f"{a.shape}")
    h, w = a.shape[:2]
    box = (w / 2.0, h / 2.0, float(max(h, w)))
    return crop_square(a, box, size, interpolation=interpolation, fill=fill, value=value), box


def paste_back(crop_map: Any, box: tuple[float, float, float], image_shape: tuple[int, ...], *,
               interpolation: str = "nearest") -> np.ndarray:
    """Warp a map made on a crop back into the original image frame (inverse of the crop).

    Image pixel ``(i, j)`` takes the crop's value at the crop point of its centre
    ``(j + 0.5, i + 0.5)`` (the inverse of :func:`box_to_image`); pixels whose centre is
    outside the box are 0.

    Args:
        crop_map: (size, size) or (size, size, C), e.g. a predicted silhouette; bool
            comes back bool (always nearest).
        box: (cx, cy, side), the box the crop was made from.
        image_shape: (H, W) (or (H, W, C): only H, W are used) of the original image.
        interpolation: ``"nearest"`` or ``"linear"``.

    Returns:
        (H, W) or (H, W, C), the dtype of ``crop_map``, zero outside the box.

    Raises:
        ShapeError: ``crop_map`` is not square, or a bad ``image_shape``.
        Img2ProgError: a bad ``box`` or ``interpolation``.
    """
    if interpolation not in ("nearest", "linear"):
        raise Img2ProgError(f"paste_back: expected interpolation in ['nearest', 'linear'], "
                            f"got {interpolation!r}")
    src, dtype, is_bool = _as_cv(crop_map, "crop_map")
    if src.shape[0] != src.shape[1]:
        raise ShapeError(f"crop_map: expected a square (size, size[, C]) map, got shape "
                         f"{src.shape}")
    try:
        h, w = int(image_shape[0]), int(image_shape[1])
    except (TypeError, ValueError, IndexError):
        h = w = 0
    if h < 1 or w < 1 or len(image_shape) not in (2, 3):
        raise ShapeError(f"image_shape: expected (H, W) with H, W >= 1, got {image_shape!r}")
    cx, cy, side = _check_box(box)
    size = src.shape[0]
    s = side / size
    x0, y0 = cx - side / 2.0, cy - side / 2.0
    out = np.zeros((h, w) + src.shape[2:], dtype=src.dtype)
    # Only pixels whose centre lies in the box can be non-zero: warp just that region.
    jx0, jy0 = max(0, math.ceil(x0 - 0.5)), max(0, math.ceil(y0 - 0.5))
    jx1, jy1 = min(w, math.ceil(x0 + side - 0.5)), min(h, math.ceil(y0 + side - 0.5))
    if jx1 > jx0 and jy1 > jy0:
        # Region OpenCV coord q <-> image continuous jx0 + q + 0.5 -> crop continuous
        # (x - x0) / s -> crop OpenCV coord minus 0.5.
        m = np.array([[1.0 / s, 0.0, (jx0 + 0.5 - x0) / s - 0.5],
                      [0.0, 1.0 / s, (jy0 + 0.5 - y0) / s - 0.5]])
        flags = cv2.INTER_NEAREST if (is_bool or interpolation == "nearest") else cv2.INTER_LINEAR
        # Every pixel warped has its centre in the box, so "replicate" only keeps bilinear
        # samples near the box edge from fading into a zero border.
        out[jy0:jy1, jx0:jx1] = _warp(src, m, (jy1 - jy0, jx1 - jx0), flags,
                                      cv2.BORDER_REPLICATE, 0.0)
    if is_bool:
        return out.astype(bool)
    return out.astype(dtype, copy=False)
