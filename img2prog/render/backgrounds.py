"""Backgrounds of the ``photo`` style: blurred scikit-image photographs.

A view's background is one of :data:`PHOTO_BACKGROUNDS` (the photographs and
photographed textures shipped with ``skimage.data``), either whole (centre square,
30% of views) or a random square crop of 25-100% of its short side, flipped half the
time, tinted x(0.75-1.15) per channel, resized to the picture and blurred with a
Gaussian of sigma in ``style.background_blur`` pixels (at 256 px, scaled with the
picture): the object, sharp, stands in front of an out-of-focus scene.  Randomness
comes only from the generator passed in; a scikit-image without some of the files
skips them (none at all: a procedural texture, blurred).
"""
from __future__ import annotations

from typing import Any

import numpy as np

__all__ = ["PHOTO_BACKGROUNDS", "sample_photo_background"]

PHOTO_BACKGROUNDS: tuple[str, ...] = ("astronaut", "coffee", "chelsea", "cat", "rocket", "immunohistochemistry",
                                      "hubble_deep_field", "stereo_motorcycle", "camera", "coins", "moon",
                                      "brick", "grass", "gravel", "clock")


def sample_photo_background(rng: np.random.Generator, size: int, style) -> tuple[np.ndarray, dict]:
    """A (size, size, 3) float32 RGB background in [0, 255] and a description of it.
    Draws 10 values from ``rng`` when the photographs are there."""
    import cv2

    from img2prog.render.scene import _photo, _texture

    u = rng.uniform(size=10)
    blur = (style.background_blur[0] + (style.background_blur[1] - style.background_blur[0]) * u[0]) * size / 256.0
    info: dict[str, Any] = {"kind": "photo", "blur_px": float(blur)}
    names = [n for n in PHOTO_BACKGROUNDS if _photo(n) is not None]
    if not names:
        img, tex = _texture(rng, size)
        info.update(kind="texture", texture=tex)
    else:
        name = names[min(int(u[1] * len(names)), len(names) - 1)]
        photo = _photo(name)
        h, w = photo.shape[:2]
        whole = u[2] < 0.3
        side = min(h, w) if whole else max(8, int(min(h, w) * (0.25 + 0.75 * u[3])))
        y0 = (h - side) // 2 if whole else int(u[4] * (h - side + 1))
        x0 = (w - side) // 2 if whole else int(u[5] * (w - side + 1))
        y0, x0 = min(y0, h - side), min(x0, w - side)
        crop = photo[y0:y0 + side, x0:x0 + side]
        if u[6] < 0.5:
            crop = crop[:, ::-1]
        interp = cv2.INTER_AREA if side >= size else cv2.INTER_LINEAR
        img = cv2.resize(np.ascontiguousarray(crop), (size, size), interpolation=interp).astype(np.float32)
        img = img * (0.75 + 0.4 * u[7:10]).astype(np.float32)
        info.update(photo=name, crop=[int(y0), int(x0), int(side)], whole=bool(whole))
    if blur > 0.05:
        img = cv2.GaussianBlur(np.asarray(img, np.float32), (0, 0), float(blur))
    return np.clip(np.asarray(img, np.float32), 0, 255), info
