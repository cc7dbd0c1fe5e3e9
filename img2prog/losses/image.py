"""Losses of the image stage (MarrNet-style): masked L2 on the 2.5D sketch, BCE on the
silhouette and on the voxels."""
from __future__ import annotations

import torch
import torch.nn.functional as F

from img2prog.core.check import check_shape

__all__ = ["sketch_loss", "voxel_loss"]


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


def voxel_loss(logits: torch.Tensor, target: torch.Tensor, *, pos_weight: float = 2.0) -> torch.Tensor:
    """BCE on ``(B, N, N, N)`` occupancy logits, occupied voxels weighted ``pos_weight``
    (a thin leg must not vanish into the empty majority)."""
    check_shape(logits, ["B", "N", "N", "N"], name="logits")
    t = target.to(logits.dtype)
    w = 1 + (pos_weight - 1) * t
    return F.binary_cross_entropy_with_logits(logits, t, weight=w)
