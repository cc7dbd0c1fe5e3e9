"""Pictures of 2.5D sketch maps (depth, normals, silhouettes), uint8 RGB ``(H, W, 3)``."""
from __future__ import annotations

from typing import Any

import numpy as np

__all__ = ["depth_picture", "normal_picture", "mask_picture"]


def depth_picture(depth: Any, mask: Any) -> np.ndarray:
    """Depth ``(H, W)`` (any offset: camera z or relative) on ``mask`` ``(H, W)``: near =
    bright (viridis), background black."""
    import cv2

    d = np.asarray(depth, np.float32)
    m = np.asarray(mask, bool)
    out = np.zeros(d.shape + (3,), np.uint8)
    if not m.any():
        return out
    lo, hi = d[m].min(), d[m].max()
    t = np.zeros_like(d)
    t[m] = 1.0 - (d[m] - lo) / max(hi - lo, 1e-6)
    col = cv2.applyColorMap((55 + 200 * t).astype(np.uint8), cv2.COLORMAP_VIRIDIS)[..., ::-1]
    out[m] = col[m]
    return out


def normal_picture(normal: Any, mask: Any) -> np.ndarray:
    """Unit normals ``(3, H, W)`` or ``(H, W, 3)`` as colours ``(n + 1) / 2``, grey off ``mask``
    (the rendered sets' encoding)."""
    n = np.asarray(normal, np.float32)
    if n.ndim == 3 and n.shape[0] == 3 and n.shape[-1] != 3:
        n = n.transpose(1, 2, 0)
    m = np.asarray(mask, bool)
    out = np.full(n.shape[:2] + (3,), 128, np.uint8)
    out[m] = np.clip((n[m] + 1) * 127.5 + 0.5, 0, 255).astype(np.uint8)
    return out


def mask_picture(mask: Any) -> np.ndarray:
    """A silhouette (bool, or probabilities in [0, 1]) as a grey picture."""
    m = np.asarray(mask, np.float32)
    return np.repeat((np.clip(m, 0, 1) * 255 + 0.5).astype(np.uint8)[..., None], 3, axis=2)
