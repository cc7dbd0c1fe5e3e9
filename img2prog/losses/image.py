"""Losses of the image stage (MarrNet-style): masked L2 on the 2.5D sketch, BCE on the
silhouette and on the voxels (optionally weighted toward thin parts, :func:`thin_weights`).
The projection consistency of the voxels with the true silhouette and depth is
:func:`img2prog.losses.reprojection.reprojection_loss`."""
from __future__ import annotations

import torch
import torch.nn.functional as F

from img2prog.core.check import check_shape
from img2prog.core.errors import ShapeError

__all__ = ["sketch_loss", "voxel_loss", "thin_weights", "chessboard_distance"]


def _masked_mse(pred: torch.Tensor, target: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """Mean squared error over the foreground pixels (channels averaged)."""
    m = mask.to(pred.dtype)
    per = ((pred - target) ** 2).mean(1, keepdim=True) * m
    return per.sum() / m.sum().clamp_min(1)


def sketch_loss(pred: dict[str, torch.Tensor], batch: dict[str, torch.Tensor], *, depth_weight: float = 1.0,
                normal_weight: float = 1.0, silhouette_weight: float = 1.0) -> tuple[torch.Tensor, dict[str, float]]:
    """L2 on depth and normals over the true foreground, BCE on the silhouette everywhere.

    ``pred``: :class:`~img2prog.models.sketch.SketchEstimator` outputs; ``batch``: ``depth
    (B, 1, S, S)``, ``normal (B, 3, S, S)``, ``mask (B, 1, S, S)``.  Depth is relative and
    in world units (about +-0.4), so its L2 is scaled x 10 to weigh like the normals'.
    """
    check_shape(batch["mask"], ["B", "1", "S", "S"], name="mask")
    mask = batch["mask"]
    d = _masked_mse(pred["depth"] * 10.0, batch["depth"] * 10.0, mask)
    n = _masked_mse(pred["normal"], batch["normal"], mask)
    s = F.binary_cross_entropy_with_logits(pred["silhouette"], mask.to(pred["silhouette"].dtype))
    loss = depth_weight * d + normal_weight * n + silhouette_weight * s
    return loss, {"depth": float(d.detach()), "normal": float(n.detach()), "silhouette": float(s.detach())}


def voxel_loss(logits: torch.Tensor, target: torch.Tensor, *, pos_weight: float = 2.0,
               weights: torch.Tensor | None = None) -> torch.Tensor:
    """BCE on ``(B, N, N, N)`` occupancy logits, occupied voxels weighted ``pos_weight``
    (a thin leg must not vanish into the empty majority), times ``weights (B, N, N, N)``
    per voxel when given (e.g. :func:`thin_weights`); the mean over all voxels."""
    check_shape(logits, ["B", "N", "N", "N"], name="logits")
    if target.shape != logits.shape:
        raise ShapeError(f"target: expected shape {tuple(logits.shape)} (the logits'), got {tuple(target.shape)}")
    t = target.to(logits.dtype)
    w = 1 + (pos_weight - 1) * t
    if weights is not None:
        if weights.shape != logits.shape:
            raise ShapeError(f"weights: expected shape {tuple(logits.shape)} (the logits'), got {tuple(weights.shape)}")
        w = w * weights.to(logits.dtype)
    return F.binary_cross_entropy_with_logits(logits, t, weight=w)


def _box_max(x: torch.Tensor, r: int, *, fill: int = 0) -> torch.Tensor:
    """``(B, N, N, N)`` uint8 -> the max over each voxel's ``(2 r + 1)^3`` window, the grid
    padded with ``fill``: one axis at a time (a cube's max is separable), by shifted
    maxima of small integers (far cheaper on CPUs than float 3-D pooling)."""
    for dim in (1, 2, 3):
        n = x.shape[dim]
        pad = [0] * 6
        pad[2 * (3 - dim)] = pad[2 * (3 - dim) + 1] = r
        p = F.pad(x, pad, value=fill)
        out = p.narrow(dim, 0, n).clone()
        for k in range(1, 2 * r + 1):
            torch.maximum(out, p.narrow(dim, k, n), out=out)
        x = out
    return x


def chessboard_distance(occ: torch.Tensor, *, cap: int = 4) -> torch.Tensor:
    """The chessboard distance transform of ``(B, N, N, N)`` occupancy, capped: for an
    occupied voxel, the smallest ``d`` such that some voxel at chessboard distance ``d``
    is empty (1 on the surface; outside the grid counts as empty), at most ``cap``; 0 on
    empty voxels; uint8.  Batched, by ``cap - 1`` erosions (3^3 min-filters); as
    ``scipy.ndimage.distance_transform_cdt(metric="chessboard")`` of the grid padded with
    empty voxels, clipped at ``cap`` (an equivalent of the Euclidean transform for the
    1-4 voxel thicknesses that matter here)."""
    check_shape(occ, ["B", "N", "N", "N"], name="occupancy")
    x = (occ > 0.5).to(torch.uint8)
    d = x.clone()
    for _ in range(cap - 1):
        x = 1 - _box_max(1 - x, 1, fill=1)  # erosion (a min-filter); outside the grid empty
        if not bool(x.any()):
            break
        d += x
    return d


def thin_weights(target: torch.Tensor, *, alpha: float = 4.0, cap: int = 4, band: int = 1,
                 empty_share: float = 0.5) -> torch.Tensor:
    """Per-voxel BCE weights ``(B, N, N, N)`` that emphasise thin parts of ``target``
    (``(B, N, N, N)`` 0/1), for :func:`voxel_loss`'s ``weights``.

    With ``d`` the capped chessboard distance transform (:func:`chessboard_distance`),
    the local thickness of an occupied voxel is ``t = 2 max(d over its 3^3
    neighbourhood) - 1`` voxels (1 for a leg or a bar 1-2 voxels thick, 3 next to a
    voxel 2 deep, ...; at most ``2 cap - 1``), and its weight ``1 + alpha / t``.  An empty
    voxel within ``band`` voxels (chessboard) of the object weighs
    ``1 + empty_share * alpha / t_min``, ``t_min`` the smallest thickness of the occupied
    voxels in that window, so that a thin part's outline is placed, not just fattened;
    other empty voxels weigh 1.  A plate 1-2 voxels thick counts as thin too (its
    thickness is its smallest side).
    """
    check_shape(target, ["B", "N", "N", "N"], name="target")
    if alpha < 0 or not 1 <= cap <= 100 or band < 0:
        raise ValueError(f"thin_weights: expected alpha >= 0, 1 <= cap <= 100, band >= 0, got {alpha}, {cap}, {band}")
    dt = target.dtype if target.is_floating_point() else torch.float32
    occ = target > 0.5
    near = _box_max(chessboard_distance(occ, cap=cap), 1)  # 1..cap on the object

    def weight(depth):  # 1 + alpha / thickness, thickness 2 depth - 1
        return 1 + alpha / (2 * depth.to(dt) - 1).clamp_min(1)

    w = torch.where(occ, weight(near), torch.ones((), dtype=dt, device=target.device))
    if band > 0 and empty_share > 0:
        level = torch.where(occ, cap + 1 - near, torch.zeros_like(near))  # thinner: higher
        thinnest = _box_max(level, band)
        ring = ~occ & (thinnest > 0)
        w = torch.where(ring, 1 + empty_share * (weight(cap + 1 - thinnest) - 1), w)
    return w
