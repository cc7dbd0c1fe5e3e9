"""Pictures of voxel grids without matplotlib: shaded cubes drawn with OpenCV.

View convention (see :func:`render_voxels`): the grid is indexed ``[a0, a1, a2]``
with **a0 up**.  Chairs face -a1 (their backs sit toward +a1), so the default
camera stands in front of the shape (on the -a1 side), a little to the chair's
left (-a2) and above it.  On screen a0 points up, -a2 points mostly right and
+a1 (the back) points up-and-right, i.e. into the picture.

The renderer is a painter's algorithm over the exposed faces of the occupied
voxels under an orthographic camera.  Because all cubes sit on one lattice,
drawing whole cubes in lexicographic far-to-near order (any axis nesting works)
is an exact visibility order, so no z-buffer is needed.
"""
from __future__ import annotations

import math
import os
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from img2prog.io.atomic import atomic_write_bytes
from img2prog.core.check import check_shape
from img2prog.core.errors import Img2ProgError, InputError, ShapeError

__all__ = ["render_voxels", "render_grid", "save_png", "DEFAULT_PALETTE"]

DEFAULT_COLOR: tuple[int, int, int] = (112, 152, 204)
"""Single colour of a shape when no per-voxel colours are given (RGB)."""

DEFAULT_PALETTE: np.ndarray = np.array(
    [
        (112, 152, 204), (230, 140, 70), (110, 180, 110), (215, 95, 95), (160, 125, 200),
        (150, 110, 90), (225, 140, 190), (150, 150, 150), (190, 190, 90), (90, 190, 200),
    ],
    dtype=np.uint8,
)
"""Label colours (RGB) used when ``labels`` is given without a ``palette``."""

# Brightness of each face direction (axis, sign): the top brightest, the
# front (-a1) and the chair's left side (-a2), which the default camera sees,
# clearly apart so the three visible faces of a cube never blend together.
_SHADE: dict[tuple[int, int], float] = {
    (0, +1): 1.00, (0, -1): 0.50,
    (1, -1): 0.80, (1, +1): 0.72,
    (2, -1): 0.64, (2, +1): 0.58,
}
_EDGE_DARKEN = 0.62  # edge colour = face colour * this
_SUPERSAMPLE = 2  # draw at 2x and area-downsample: cheap anti-aliasing, no seams
_SHIFT = 4  # fixed-point bits for cv2 polygon vertices (sub-pixel accuracy)
_MARGIN = 0.07  # fraction of the picture kept free on each side


def _camera(azimuth: float, elevation: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Unit vectors (right, up, toward-camera) of the view, in (a0, a1, a2) coordinates."""
    az, el = math.radians(azimuth), math.radians(elevation)
    toward = np.array([math.sin(el), -math.cos(el) * math.cos(az), -math.cos(el) * math.sin(az)])
    right = np.cross([1.0, 0.0, 0.0], toward)
    norm = np.linalg.norm(right)
    if norm < 1e-9:  # looking straight down/up: keep the chair's left on the right
        right = np.array([0.0, math.sin(az), -math.cos(az)])
    else:
        right = right / norm
    up = np.cross(toward, right)
    return right, up, toward


def _as_occupancy(voxels: Any, threshold: float) -> np.ndarray:
    grid = np.asarray(voxels)
    check_shape(grid, ["D", "H", "W"], name="voxels")
    if min(grid.shape) == 0:
        raise ShapeError(f"voxels: every side must be positive, got {grid.shape}")
    if grid.dtype == bool:
        return grid
    if not (np.issubdtype(grid.dtype, np.number)):
        raise ShapeError(f"voxels: expected a bool or numeric array, got dtype {grid.dtype}")
    return grid > threshold


def _rgb(value: Any, name: str) -> np.ndarray:
    arr = np.asarray(value, dtype=np.float64).reshape(-1)
    if arr.shape != (3,) or not np.all((arr >= 0) & (arr <= 255)):
        raise ShapeError(f"{name}: expected an RGB triple in [0, 255], got {value!r}")
    return arr


def _voxel_colors(
    shape: tuple[int, int, int],
    color: Any,
    colors: Any,
    labels: Any,
    palette: Any,
) -> np.ndarray | tuple[float, float, float]:
    """Either one RGB colour or a (D, H, W, 3) float array of per-voxel colours."""
    if colors is not None:
        arr = np.asarray(colors)
        check_shape(arr, [str(s) for s in shape] + ["3"], name="colors")
        return arr.astype(np.float32)
    if labels is not None:
        lab = np.asarray(labels)
        check_shape(lab, [str(s) for s in shape], name="labels")
        if not np.issubdtype(lab.dtype, np.integer):
            raise ShapeError(f"labels: expected an integer array, got dtype {lab.dtype}")
        pal = DEFAULT_PALETTE if palette is None else np.asarray(palette)
        check_shape(pal, ["K", "3"], name="palette")
        if len(pal) == 0:
            raise ShapeError("palette: needs at least one colour")
        return pal.astype(np.float32)[lab % len(pal)]
    return tuple(_rgb(DEFAULT_COLOR if color is None else color, "color"))


def _box_corners(lo: Sequence[float], hi: Sequence[float]) -> np.ndarray:
    """(8, 3) corners of the axis-aligned box [lo, hi]."""
    return np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])],
                    dtype=np.float64)


def _face_offsets(axis: int, sign: int) -> np.ndarray:
    """(4, 3) corner offsets, in cyclic order, of a unit cube's face (axis, sign)."""
    u, v = [a for a in range(3) if a != axis]
    off = np.zeros((4, 3))
    off[:, axis] = 1.0 if sign > 0 else 0.0
    off[:, u] = (0, 1, 1, 0)
    off[:, v] = (0, 0, 1, 1)
    return off


def render_voxels(
    voxels: Any,
    *,
    size: int = 384,
    azimuth: float = 35.0,
    elevation: float = 28.0,
    color: Sequence[int] | None = None,
    colors: Any = None,
    labels: Any = None,
    palette: Any = None,
    background: Sequence[int] = (255, 255, 255),
    fit: str = "grid",
    threshold: float = 0.5,
    edges: bool | None = None,
    shadow: bool = True,
    floor: bool = True,
    axes: bool = True,
) -> np.ndarray:
    """Draw a voxel grid as shaded cubes seen obliquely from above.

    The camera is orthographic.  ``azimuth=0`` looks straight at the chair's front
    (from -a1 toward +a1); a positive azimuth swings the camera toward the chair's
    left (-a2).  ``elevation`` is the angle above the horizontal.  a0 is always up
    on screen, so with the defaults +a1 (the chair's back) lies up-and-right, into
    the picture, and -a2 lies to the right.

    Only faces whose neighbour is empty and that face the camera are drawn; each
    face direction has its own brightness (the top is brightest) and, when the
    cubes are big enough on screen, thin darker edges.  A soft shadow of the
    occupied columns is drawn on the floor, with the grid's floor square and a
    small a0/a1/a2 axis indicator in the lower-left corner.

    Args:
        voxels: (D, H, W) bool occupancy, or numeric (values above ``threshold`` count).
            Any side lengths (16, 32, 64, non-cubic) work.
        size: Side of the square picture in pixels.
        azimuth: Camera azimuth in degrees (see above).
        elevation: Camera elevation in degrees; positive looks down on the shape.
        color: One RGB colour for every voxel (default a muted blue).
        colors: (D, H, W, 3) uint8 per-voxel RGB colours; wins over ``labels``/``color``.
        labels: (D, H, W) int per-voxel labels, coloured ``palette[label % K]``.
        palette: (K, 3) uint8 RGB colours for ``labels`` (default :data:`DEFAULT_PALETTE`).
        background: RGB background colour.
        fit: ``'grid'`` scales so the whole grid's bounding cube fills the frame, so
            pictures of different shapes on the same grid share one scale;
            ``'shape'`` zooms onto the occupied voxels' bounding box.
        threshold: Occupancy threshold for non-bool ``voxels``.
        edges: Draw cube edges; ``None`` draws them only when a voxel is at least
            5 pixels wide on screen.
        shadow: Draw the shadow of the shape on the floor.
        floor: Draw the grid's floor square (only with ``fit='grid'``).
        axes: Draw the axis indicator.

    Returns:
        (size, size, 3) uint8 RGB picture.

    Raises:
        ShapeError: ``voxels`` is not 3-D or a colour array does not match it.
        Img2ProgError: a bad option value (``size``, ``fit``).
    """
    import cv2

    occ = _as_occupancy(voxels, threshold)
    if not isinstance(size, (int, np.integer)) or size < 16:
        raise Img2ProgError(f"size: expected an integer >= 16, got {size!r}")
    if fit not in ("grid", "shape"):
        raise Img2ProgError(f"fit: expected 'grid' or 'shape', got {fit!r}")
    bg = _rgb(background, "background")
    base = _voxel_colors(occ.shape, color, colors, labels, palette)
    right, up, toward = _camera(azimuth, elevation)

    # Frame: project the box to fit and map it onto the picture minus margins.
    filled = np.argwhere(occ)
    if fit == "shape" and len(filled):
        lo, hi = filled.min(axis=0).astype(float), filled.max(axis=0) + 1.0
    else:
        lo, hi = np.zeros(3), np.array(occ.shape, dtype=float)
    corners = _box_corners(lo, hi)
    sx, sy = corners @ right, -(corners @ up)
    big = size * _SUPERSAMPLE
    extent = max(sx.max() - sx.min(), sy.max() - sy.min(), 1e-9)
    scale = big * (1.0 - 2.0 * _MARGIN) / extent
    ox = big / 2.0 - scale * (sx.max() + sx.min()) / 2.0
    oy = big / 2.0 - scale * (sy.max() + sy.min()) / 2.0
    proj = np.stack([right * scale, -up * scale], axis=1)  # (3, 2): world -> pixels

    def to_px(points: np.ndarray) -> np.ndarray:
        """(..., 3) world points -> (..., 2) int32 fixed-point pixel coordinates."""
        xy = points @ proj + (ox, oy)
        return np.rint(xy * (1 << _SHIFT)).astype(np.int32)

    img = np.empty((big, big, 3), dtype=np.uint8)
    img[:] = np.rint(bg).astype(np.uint8)
    # the floor goes under the shape (templates and real shapes are centred in the grid)
    floor_a0 = float(filled[:, 0].min()) if len(filled) else lo[0]

    if floor and fit == "grid":
        quad = np.array([[floor_a0, 0, 0], [floor_a0, occ.shape[1], 0],
                         [floor_a0, occ.shape[1], occ.shape[2]], [floor_a0, 0, occ.shape[2]]], float)
        pts = to_px(quad)
        cv2.fillConvexPoly(img, pts, tuple(float(c) for c in bg * 0.975), cv2.LINE_8, _SHIFT)
        cv2.polylines(img, [pts], True, tuple(float(c) for c in bg * 0.84), _SUPERSAMPLE, cv2.LINE_AA, _SHIFT)

    if shadow and len(filled):
        cols = np.argwhere(occ.any(axis=0))  # (C, 2) occupied (a1, a2) columns
        mask = np.zeros((big, big), dtype=np.uint8)
        cell = np.array([[floor_a0, 0, 0], [floor_a0, 1, 0], [floor_a0, 1, 1], [floor_a0, 0, 1]], float)
        quads = to_px(np.concatenate([np.zeros((len(cols), 1)), cols], axis=1)[:, None, :] + cell)
        for q in quads:
            cv2.fillConvexPoly(mask, q, 255, cv2.LINE_8, _SHIFT)
        sigma = max(1.0, 0.6 * scale)  # about half a voxel of blur: soft but still placed
        alpha = cv2.GaussianBlur(mask.astype(np.float32) / 255.0, (0, 0), sigma) * 0.28
        img = (img * (1.0 - alpha[..., None]) + (bg * 0.45) * alpha[..., None]).astype(np.uint8)

    if len(filled):
        _draw_cubes(img, occ, base, toward, to_px, draw_edges=(scale / _SUPERSAMPLE >= 5.0)
                    if edges is None else bool(edges))

    img = cv2.resize(img, (size, size), interpolation=cv2.INTER_AREA)
    if axes:
        _draw_axes(img, right, up, bg)
    return img


def _draw_cubes(img: np.ndarray, occ: np.ndarray, base: Any, toward: np.ndarray,
                to_px: Any, *, draw_edges: bool) -> None:
    """Paint the exposed, camera-facing faces of ``occ`` far to near, in place."""
    import cv2

    padded = np.pad(occ, 1)
    n = padded.shape
    idx_parts, pts_parts, col_parts = [], [], []
    for (axis, sign), shade in _SHADE.items():
        if sign * toward[axis] <= 1e-9:  # back faces are never visible
            continue
        sl = [slice(1, n[0] - 1), slice(1, n[1] - 1), slice(1, n[2] - 1)]
        sl[axis] = slice(1 + sign, n[axis] - 1 + sign)
        idx = np.argwhere(occ & ~padded[tuple(sl)])
        if not len(idx):
            continue
        if isinstance(base, np.ndarray):
            rgb = base[idx[:, 0], idx[:, 1], idx[:, 2]] * shade
        else:
            rgb = np.broadcast_to(np.asarray(base) * shade, (len(idx), 3))
        idx_parts.append(idx)
        pts_parts.append(to_px(idx[:, None, :] + _face_offsets(axis, sign)))
        col_parts.append(rgb)
    if not idx_parts:
        return
    idx = np.concatenate(idx_parts)
    pts = np.concatenate(pts_parts)
    rgb = np.clip(np.concatenate(col_parts), 0, 255)
    # Lexicographic far-to-near order of whole cubes is exact on a lattice; the
    # visible faces of one cube never overlap each other, so their order is free.
    s = np.where(toward >= 0, 1, -1)
    order = np.lexsort((s[2] * idx[:, 2], s[1] * idx[:, 1], s[0] * idx[:, 0]))
    fills = rgb[order].tolist()
    lines = (rgb[order] * _EDGE_DARKEN).tolist()
    pts = pts[order]
    for k in range(len(order)):
        cv2.fillConvexPoly(img, pts[k], fills[k], cv2.LINE_8, _SHIFT)
        if draw_edges:
            cv2.polylines(img, [pts[k]], True, lines[k], 1, cv2.LINE_8, _SHIFT)


def _draw_axes(img: np.ndarray, right: np.ndarray, up: np.ndarray, bg: np.ndarray) -> None:
    """A small a0/a1/a2 arrow triad in the lower-left corner, in place."""
    import cv2

    size = img.shape[0]
    length = 0.055 * size
    origin = np.array([0.12 * size, 0.9 * size])
    font_scale = max(0.3, 0.36 * size / 384)
    thick = 1 if size < 600 else 2
    tints = ((200, 70, 70), (60, 150, 70), (70, 100, 200))  # a0, a1, a2
    for axis, tint in enumerate(tints):
        d = np.array([right[axis], -up[axis]])
        if np.linalg.norm(d) < 0.15:  # an axis pointing at the camera would be a dot
            continue
        tip = origin + length * d
        mix = tuple(float(0.8 * t + 0.2 * b) for t, b in zip(tint, bg))
        cv2.arrowedLine(img, tuple(int(round(v)) for v in origin), tuple(int(round(v)) for v in tip),
                        mix, thick, cv2.LINE_AA, 0, 0.25)
        label = origin + (length + 0.03 * size) * d / max(np.linalg.norm(d), 1e-9)
        (tw, th), _ = cv2.getTextSize(f"a{axis}", cv2.FONT_HERSHEY_SIMPLEX, font_scale, 1)
        # Keep the label inside the picture whatever the view.
        at = (int(np.clip(round(label[0] - tw / 2), 1, size - tw - 1)),
              int(np.clip(round(label[1] + th / 2), th + 1, size - 2)))
        cv2.putText(img, f"a{axis}", at, cv2.FONT_HERSHEY_SIMPLEX, font_scale, mix, 1, cv2.LINE_AA)


def _as_image(item: Any) -> np.ndarray | None:
    """The item as an (H, W, 3) uint8 image, or None when it is a voxel grid."""
    arr = np.asarray(item)
    if arr.ndim == 2 and arr.dtype == np.uint8:
        return np.repeat(arr[..., None], 3, axis=2)
    if arr.ndim == 3 and arr.dtype == np.uint8 and arr.shape[-1] in (3, 4):
        return np.ascontiguousarray(arr[..., :3])
    return None


def render_grid(
    images_or_voxels: Sequence[Any],
    *,
    titles: Sequence[str] | None = None,
    cols: int | None = None,
    pad: int = 8,
    background: Sequence[int] = (255, 255, 255),
    render_options: Mapping[str, Any] | None = None,
) -> np.ndarray:
    """Tile several pictures side by side, each under an optional title.

    An item that is a uint8 (H, W), (H, W, 3) or (H, W, 4) array is taken as a
    picture; any other 3-D array is a voxel grid and is drawn with
    :func:`render_voxels` (``render_options`` are passed on).  Tiles of different
    sizes are centred in cells of the largest size.

    Args:
        images_or_voxels: The pictures / (D, H, W) grids, in reading order.
        titles: One title per item (``None`` or ``''`` leaves a tile untitled).
        cols: Tiles per row (default: all in one row up to 4, then rows of 4).
        pad: Pixels between and around tiles.
        background: RGB colour of the gaps.
        render_options: Keyword options for :func:`render_voxels`.

    Returns:
        (H, W, 3) uint8 RGB mosaic.

    Raises:
        ShapeError: no items, or ``titles`` of the wrong length.
    """
    import cv2

    items = list(images_or_voxels)
    if not items:
        raise ShapeError("render_grid: no images or voxel grids given")
    if titles is not None and len(titles) != len(items):
        raise ShapeError(f"titles: expected {len(items)} titles, got {len(titles)}")
    opts = dict(render_options or {})
    opts.setdefault("background", background)
    tiles = []
    for item in items:
        image = _as_image(item)
        tiles.append(image if image is not None else render_voxels(item, **opts))
    n = len(tiles)
    cols = min(n, 4) if cols is None else max(1, min(int(cols), n))
    rows = -(-n // cols)
    th = max(t.shape[0] for t in tiles)
    tw = max(t.shape[1] for t in tiles)
    has_titles = titles is not None and any(titles)
    band = max(18, int(round(0.075 * tw))) if has_titles else 0
    bg = tuple(int(round(c)) for c in _rgb(background, "background"))
    out = np.empty((pad + rows * (band + th + pad), pad + cols * (tw + pad), 3), np.uint8)
    out[:] = bg
    font = cv2.FONT_HERSHEY_SIMPLEX
    for k, tile in enumerate(tiles):
        r, c = divmod(k, cols)
        y0, x0 = pad + r * (band + th + pad), pad + c * (tw + pad)
        ty, tx = y0 + band + (th - tile.shape[0]) // 2, x0 + (tw - tile.shape[1]) // 2
        out[ty:ty + tile.shape[0], tx:tx + tile.shape[1]] = tile
        text = str(titles[k]) if titles is not None and titles[k] else ""
        if not text:
            continue
        # Shrink the font to fit the tile, then cut the text if still too wide.
        font_scale = band / 30.0
        while cv2.getTextSize(text, font, font_scale, 1)[0][0] > tw - 4 and font_scale > 0.3:
            font_scale *= 0.9
        while len(text) > 1 and cv2.getTextSize(text, font, font_scale, 1)[0][0] > tw - 4:
            text = text[:-2] + "~"
        (w, h), _ = cv2.getTextSize(text, font, font_scale, 1)
        cv2.putText(out, text, (x0 + (tw - w) // 2, y0 + (band + h) // 2), font, font_scale,
                    (40, 40, 40), 1, cv2.LINE_AA)
    return out


def save_png(path: str | os.PathLike[str], image: Any) -> Path:
    """Save an RGB picture as PNG, atomically (no half-written file on failure).

    Args:
        path: Target file; its folder must exist and be writable.
        image: (H, W, 3) uint8 RGB, (H, W, 4) uint8 RGBA or (H, W) uint8 grey.

    Returns:
        The path written.

    Raises:
        ShapeError: ``image`` is not a uint8 picture.
        InputError: the folder is missing or not writable, or the write fails.
    """
    import cv2

    target = Path(path)
    img = np.asarray(image)
    if img.dtype != np.uint8 or not (img.ndim == 2 or (img.ndim == 3 and img.shape[2] in (3, 4))):
        raise ShapeError(f"image: expected (H, W), (H, W, 3) or (H, W, 4) uint8, "
                         f"got {img.shape} {img.dtype}")
    if img.ndim == 3:  # OpenCV stores BGR(A)
        img = cv2.cvtColor(img, cv2.COLOR_RGB2BGR if img.shape[2] == 3 else cv2.COLOR_RGBA2BGRA)
    ok, buf = cv2.imencode(".png", img)
    if not ok:
        raise InputError(f"{target}: PNG encoding failed")
    atomic_write_bytes(target, buf.tobytes())
    return target
