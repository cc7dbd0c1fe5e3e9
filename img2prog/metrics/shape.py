"""Shape metrics of Tian et al. (ICLR 2019) and the Pix3D protocol.

Grids are occupancy grids ``(D, H, W)``, numpy or torch, bool or float probabilities,
indexed ``[a0, a1, a2]`` with **a0 up** (see :mod:`img2prog.core.constants`); the
ground plane is (a1, a2).  Float grids are occupied where ``value >= threshold``.

* IoU at a threshold (default ``IOU_THRESHOLD`` = 0.5).
* Chamfer distance and EMD as in the Pix3D protocol (Pix3D: Sun et al., CVPR 2018,
  CC BY 4.0): marching cubes, ``SURFACE_POINTS`` points sampled by area, bounding-box
  centre to the origin and longest side scaled to 1; CD = mean nearest-neighbour
  distance A->B plus B->A (not squared); EMD = mean distance under a one-to-one
  matching.  The iso-level defaults to ``MARCHING_CUBES_LEVEL`` (0.5); the Pix3D
  protocol uses 0.1 on predicted probabilities: pass ``level=0.1`` for that.
* Stability: the centre of mass, projected on the ground, inside the convex hull of
  the ground contacts.  Connectivity: one connected component.
"""
from __future__ import annotations

from typing import Any

import numpy as np

from img2prog.core.check import check_shape
from img2prog.core.constants import (
    DEFAULT_CONNECTIVITY,
    IOU_THRESHOLD,
    MARCHING_CUBES_LEVEL,
    STABILITY_TOLERANCE,
    SURFACE_POINTS,
)
from img2prog.core.errors import Img2ProgError, ShapeError

__all__ = [
    "chamfer_distance",
    "chamfer_points",
    "emd",
    "emd_points",
    "iou",
    "iou_batch",
    "is_connected",
    "is_stable",
    "normalize_points",
    "shape_metrics",
    "surface_points",
]


# --------------------------------------------------------------------------- helpers

def _numpy(x: Any) -> np.ndarray:
    """numpy view of a numpy array or torch tensor (no torch import needed)."""
    if hasattr(x, "detach"):
        x = x.detach().cpu().numpy()
    return np.asarray(x)


def _binary(x: Any, threshold: float, name: str) -> np.ndarray:
    """(D, H, W) bool of a bool/float grid; floats are occupied where ``>= threshold``."""
    arr = _numpy(x)
    check_shape(arr, ["D", "H", "W"], name=name)
    if arr.dtype == bool:
        return arr
    if not np.issubdtype(arr.dtype, np.number):
        raise ShapeError(f"{name}: expected a bool or numeric grid, got dtype {arr.dtype}")
    return arr >= threshold


def _same_shape(a: np.ndarray, b: np.ndarray) -> None:
    if a.shape != b.shape:
        raise ShapeError(f"a, b: expected grids of the same shape, got {a.shape} and {b.shape}")


# --------------------------------------------------------------------------- IoU

def iou(a: Any, b: Any, *, threshold: float = IOU_THRESHOLD) -> float:
    """Intersection over union of two thresholded grids.

    Args:
        a: (D, H, W) bool or float.
        b: (D, H, W) bool or float, same shape as ``a``.
        threshold: floats ``>= threshold`` are occupied.

    Returns:
        IoU in [0, 1]; two empty grids give 1.0 (they agree everywhere).
    """
    a, b = _binary(a, threshold, "a"), _binary(b, threshold, "b")
    _same_shape(a, b)
    union = int(np.count_nonzero(a | b))
    return 1.0 if union == 0 else int(np.count_nonzero(a & b)) / union


_LANE_WORDS = 128
"""Words summed before their byte lanes are split: a lane of 0/1 bytes stays < 256."""


def count_true(mask):
    """(B, ...) bool tensor -> (B,) int64 count of true entries per row.

    Sums the bytes eight at a time as int64 words (a plain bool or byte sum is
    30x slower on CPU): groups of 128 words keep every byte lane under 256, so the
    lanes of each group's sum are exact counts.
    """
    import torch
    import torch.nn.functional as F

    x = mask.flatten(1).contiguous().view(torch.uint8)
    group = 8 * _LANE_WORDS
    pad = -x.shape[1] % group
    if pad:
        x = F.pad(x, (0, pad))
    words = x.view(torch.int64).view(x.shape[0], x.shape[1] // group, _LANE_WORDS).sum(-1)  # (B, G)
    shifts = torch.arange(0, 64, 8, device=x.device)
    return ((words[..., None] >> shifts) & 255).sum((1, 2))


def same_grids(a, b):
    """(B, ...) and (B, ...) bool tensors -> (B,) bool: whether row i of ``a`` equals
    row i of ``b`` entry for entry.  Compared eight bytes at a time as int64 words
    where the rows' sizes allow (a bool compare and its ``all`` cost as much as
    drawing the grids)."""
    import torch

    if a.shape != b.shape:
        raise ShapeError(f"same_grids: expected equal shapes, got {tuple(a.shape)} and {tuple(b.shape)}")
    x, y = a.flatten(1), b.flatten(1)
    if x.shape[1] % 8 == 0 and x.dtype == y.dtype and x.dtype in (torch.bool, torch.uint8):
        x, y = x.contiguous().view(torch.int64), y.contiguous().view(torch.int64)
    return (x == y).all(1)


def count_bits(packed):
    """(B, ...) bit-packed tensor (uint8 bytes or int64 words) -> (B,) int64 number of
    set bits per row: :func:`count_true` of the unpacked masks.

    A branch-free popcount of each 64-bit word (bit pairs, then nibbles, then bytes
    summed, the byte counts gathered into the top byte by one multiplication; masks
    keep the top bit clear, so arithmetic shifts of negative words do no harm), then
    summed per row (measured: 2-3x faster than counting each byte through a table).
    """
    import torch
    import torch.nn.functional as F

    x = packed.reshape(packed.shape[0], -1).contiguous()
    if x.dtype != torch.int64:
        x = x.view(torch.uint8)
        if x.shape[1] % 8:
            x = F.pad(x, (0, -x.shape[1] % 8))
        x = x.view(torch.int64)
    y = (x >> 1).bitwise_and_(0x5555555555555555)
    x = x - y  # each bit pair: its count
    y = (x >> 2).bitwise_and_(0x3333333333333333)
    x = x.bitwise_and(0x3333333333333333).add_(y)  # each nibble
    x.add_(x >> 4).bitwise_and_(0x0F0F0F0F0F0F0F0F)  # each byte
    return x.mul_(0x0101010101010101).bitwise_right_shift_(56).sum(1)


def iou_batch(a: Any, b: Any, *, threshold: float = IOU_THRESHOLD):
    """Batched :func:`iou` on torch.

    Args:
        a: (B, D, H, W) bool or float tensor (numpy is converted).
        b: (B, D, H, W), same shape.
        threshold: floats ``>= threshold`` are occupied.

    Returns:
        (B,) float32 tensor on ``a``'s device; 1.0 where both grids are empty.
    """
    import torch

    a, b = torch.as_tensor(a), torch.as_tensor(b)
    check_shape(a, ["B", "D", "H", "W"], name="a")
    if a.shape != b.shape:
        raise ShapeError(f"a, b: expected the same shape (B, D, H, W), got {tuple(a.shape)} "
                         f"and {tuple(b.shape)}")
    a = a if a.dtype == torch.bool else a >= threshold
    b = (b if b.dtype == torch.bool else b >= threshold).to(a.device)
    inter = count_true(a & b).float()
    union = count_true(a | b).float()
    return torch.where(union > 0, inter / union.clamp_min(1), torch.ones_like(union))


# --------------------------------------------------------------------------- points

def surface_points(voxels: Any, *, n: int = SURFACE_POINTS, level: float = MARCHING_CUBES_LEVEL,
                   seed: int = 0) -> np.ndarray:
    """Sample points on the surface of a grid, uniformly by area.

    Marching cubes runs on the grid padded by one empty voxel, so open boundaries
    close; vertices are returned in voxel-index units of the unpadded grid (voxel
    centres at integer coordinates).

    Args:
        voxels: (D, H, W) bool or float.
        n: number of points.
        level: iso-level of marching cubes, in (0, 1).
        seed: sampling seed; the same seed and grid give the same points.

    Returns:
        points: (n, 3) float64, coordinates (a0, a1, a2).

    Raises:
        ShapeError: no value above ``level`` (empty grid), or not 3-D.
    """
    import trimesh
    from skimage.measure import marching_cubes

    if not 0 < level < 1 or n < 1:
        raise Img2ProgError(f"surface_points: expected 0 < level < 1 and n >= 1, got "
                            f"level={level}, n={n}")
    arr = _numpy(voxels)
    check_shape(arr, ["D", "H", "W"], name="voxels")
    grid = np.nan_to_num(arr.astype(np.float32), nan=0.0)
    if not (grid > level).any():
        raise ShapeError(f"voxels: expected at least one voxel above level {level} to make a "
                         f"surface, got an empty grid of shape {arr.shape}")
    verts, faces, _, _ = marching_cubes(np.pad(grid, 1), level=level)
    mesh = trimesh.Trimesh(vertices=verts - 1.0, faces=faces, process=False)
    points, _ = trimesh.sample.sample_surface(mesh, int(n), seed=seed)
    return np.asarray(points, dtype=np.float64)


def normalize_points(points: Any) -> np.ndarray:
    """Pix3D normalisation: bounding-box centre to the origin, longest side to 1.

    Args:
        points: (N, 3) float, N >= 1.

    Returns:
        (N, 3) float64.  Points that all coincide are only centred.
    """
    pts = np.asarray(_numpy(points), dtype=np.float64)
    check_shape(pts, ["N", "3"], name="points")
    if len(pts) == 0:
        raise ShapeError("points: expected at least one point, got (0, 3)")
    lo, hi = pts.min(axis=0), pts.max(axis=0)
    side = float((hi - lo).max())
    return (pts - (lo + hi) / 2) / (side if side > 0 else 1.0)


def chamfer_points(pa: Any, pb: Any) -> float:
    """Chamfer distance of two point sets: mean NN distance A->B plus B->A (not squared).

    Args:
        pa: (N, 3) float.
        pb: (M, 3) float.
    """
    from scipy.spatial import cKDTree

    pa, pb = np.asarray(_numpy(pa), np.float64), np.asarray(_numpy(pb), np.float64)
    check_shape(pa, ["N", "3"], name="pa")
    check_shape(pb, ["M", "3"], name="pb")
    if len(pa) == 0 or len(pb) == 0:
        raise ShapeError(f"pa, pb: expected non-empty point sets, got {pa.shape} and {pb.shape}")
    d_ab, _ = cKDTree(pb).query(pa)
    d_ba, _ = cKDTree(pa).query(pb)
    return float(d_ab.mean() + d_ba.mean())


def emd_points(pa: Any, pb: Any) -> float:
    """Earth mover's distance: mean distance under the best one-to-one matching.

    Args:
        pa: (N, 3) float.
        pb: (N, 3) float, the same number of points.
    """
    from scipy.optimize import linear_sum_assignment
    from scipy.spatial.distance import cdist

    pa, pb = np.asarray(_numpy(pa), np.float64), np.asarray(_numpy(pb), np.float64)
    check_shape(pa, ["N", "3"], name="pa")
    check_shape(pb, ["N", "3"], name="pb")
    if len(pa) != len(pb) or len(pa) == 0:
        raise ShapeError(f"pa, pb: expected two non-empty sets of the same size, got "
                         f"{pa.shape} and {pb.shape}")
    cost = cdist(pa, pb)
    rows, cols = linear_sum_assignment(cost)
    return float(cost[rows, cols].mean())


def _protocol_points(x: Any, name: str, n: int, seed: int, level: float) -> np.ndarray:
    try:
        return normalize_points(surface_points(x, n=n, level=level, seed=seed))
    except ShapeError as exc:
        raise ShapeError(f"{name}: {exc}") from exc


def chamfer_distance(a: Any, b: Any, *, n: int = SURFACE_POINTS, seed: int = 0,
                     level: float = MARCHING_CUBES_LEVEL) -> float:
    """Chamfer distance of two grids under the Pix3D protocol (module doc).

    Each grid's points are normalised on their own, so CD ignores translation and
    uniform scale.

    Args:
        a: (D, H, W) bool or float.
        b: (D', H', W') bool or float (sizes may differ).
        n: points per shape.
        seed: sampling seed (the same for both).
        level: marching-cubes iso-level.

    Raises:
        ShapeError: an empty grid.
    """
    return chamfer_points(_protocol_points(a, "a", n, seed, level),
                          _protocol_points(b, "b", n, seed, level))


def emd(a: Any, b: Any, *, n: int = SURFACE_POINTS, seed: int = 0,
        level: float = MARCHING_CUBES_LEVEL) -> float:
    """EMD of two grids under the Pix3D protocol: exact matching of ``n`` points each.

    Args: as :func:`chamfer_distance`.

    Raises:
        ShapeError: an empty grid.
    """
    return emd_points(_protocol_points(a, "a", n, seed, level),
                      _protocol_points(b, "b", n, seed, level))


# --------------------------------------------------------------------------- physics

def _inside_hull(point: np.ndarray, pts: np.ndarray, tol: float) -> bool:
    """Whether a 2-D point lies in the convex hull of ``pts`` (boundary included).

    Degenerate hulls (all points on a line or at one point) fall back to a segment or
    point test within ``tol``.
    """
    from scipy.spatial import ConvexHull, QhullError

    pts = np.unique(pts, axis=0)
    if len(pts) >= 3:
        try:
            hull = ConvexHull(pts)
        except QhullError:
            pass  # collinear: handled below
        else:
            # Facet equations n . x + c <= 0 hold inside (outward unit normals).
            return bool(np.all(hull.equations[:, :2] @ point + hull.equations[:, 2] <= tol))
    centre = pts.mean(axis=0)
    _, sv, vt = np.linalg.svd(pts - centre)
    if len(pts) == 1 or sv[0] <= tol:
        return bool(np.linalg.norm(point - centre) <= tol)
    d = vt[0]
    t = (pts - centre) @ d
    rel = point - centre
    off_line = np.linalg.norm(rel - (rel @ d) * d)
    return bool(off_line <= tol and t.min() - tol <= rel @ d <= t.max() + tol)


def is_stable(voxels: Any, *, threshold: float = IOU_THRESHOLD) -> bool:
    """Whether a shape stands: its centre of mass is over its ground contacts.

    The ground is the **lowest occupied a0 layer**; the contacts are that layer's
    occupied voxels, each as the four corners of its footprint (a1 +- 0.5, a2 +- 0.5),
    so a single leg has area.  The centre of mass is the mean of the occupied voxel
    centres (uniform density), projected on (a1, a2).  Points on the hull boundary
    (within ``STABILITY_TOLERANCE``) count as stable.

    Args:
        voxels: (D, H, W) bool or float.
        threshold: floats ``>= threshold`` are occupied.

    Returns:
        True if stable; an empty grid is not stable (False).
    """
    occ = _binary(voxels, threshold, "voxels")
    idx = np.argwhere(occ)
    if len(idx) == 0:
        return False
    com = idx[:, 1:].mean(axis=0)
    contacts = idx[idx[:, 0] == idx[:, 0].min()][:, 1:].astype(np.float64)
    corners = np.array([[-0.5, -0.5], [-0.5, 0.5], [0.5, -0.5], [0.5, 0.5]])
    pts = (contacts[:, None, :] + corners[None]).reshape(-1, 2)
    return _inside_hull(com, pts, STABILITY_TOLERANCE)


_STRUCTURE_RANK = {6: 1, 18: 2, 26: 3}


def is_connected(voxels: Any, *, connectivity: int = DEFAULT_CONNECTIVITY,
                 threshold: float = IOU_THRESHOLD) -> bool:
    """Whether the occupied voxels form one connected component.

    Args:
        voxels: (D, H, W) bool or float.
        connectivity: 6 (shared faces; the default, the strictest sensible reading of
            the paper's "connected"), 18 (faces or edges) or 26 (faces, edges or corners).
        threshold: floats ``>= threshold`` are occupied.

    Returns:
        True for exactly one component; an empty grid gives False.
    """
    from scipy import ndimage

    if connectivity not in _STRUCTURE_RANK:
        raise Img2ProgError(f"is_connected: expected connectivity 6, 18 or 26, "
                            f"got {connectivity!r}")
    occ = _binary(voxels, threshold, "voxels")
    structure = ndimage.generate_binary_structure(3, _STRUCTURE_RANK[connectivity])
    _, count = ndimage.label(occ, structure=structure)
    return count == 1


def shape_metrics(a: Any, b: Any, *, threshold: float = IOU_THRESHOLD, n: int = SURFACE_POINTS,
                  seed: int = 0, level: float = MARCHING_CUBES_LEVEL) -> dict[str, float | bool]:
    """All metrics of a prediction against a reference.

    Args:
        a: (D, H, W) reference grid, bool or float.
        b: (D, H, W) predicted grid, same shape.
        threshold: occupancy threshold of IoU, stability and connectivity.
        n, seed, level: surface sampling (see :func:`chamfer_distance`).

    Returns:
        ``{"iou", "chamfer", "emd"}`` (floats, between ``a`` and ``b``) and
        ``{"stable", "connected"}`` (bools, of the prediction ``b``; connectivity
        with the default 6-neighbourhood).

    Raises:
        ShapeError: shapes differ, or either grid is empty (no surface for CD/EMD).
    """
    overlap = iou(a, b, threshold=threshold)  # first: it checks the shapes
    pa = _protocol_points(a, "a", n, seed, level)
    pb = _protocol_points(b, "b", n, seed, level)
    return {
        "iou": overlap,
        "chamfer": chamfer_points(pa, pb),
        "emd": emd_points(pa, pb),
        "stable": is_stable(b, threshold=threshold),
        "connected": is_connected(b, threshold=threshold),
    }
