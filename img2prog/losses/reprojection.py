"""Projection consistency (MarrNet, Wu et al. 2017): predicted voxels seen through the
render's camera must show the true silhouette and depth.

:func:`project_occupancy` casts one ray per pixel through the **perspective** camera
(``K``, ``extrinsics``: each view's own, 34 degrees across in the flat sets, 25-70 mm
in the photo style; no orthographic approximation), samples the canonical-frame occupancy along it
trilinearly (``grid_sample``) at ``samples`` camera depths spread evenly over the
depths the grid's cube spans in that view, and composites front to back: with ``p_k``
the occupancy at the ``k``-th sample, the ray hits first there with probability
``w_k = p_k prod_{j<k} (1 - p_j)``; the silhouette is ``1 - prod_k (1 - p_k)`` and the
depth the expected first-hit camera z, ``sum_k w_k z_k + prod_k (1 - p_k) z_far``
(a ray that hits nothing ends on the far side of the cube).  Frames:
:mod:`img2prog.render.camera` (world = the voxel frame centred and scaled to a unit
side, so a point's ``grid_sample`` coordinates are ``2 x world``, in ``(a2, a1, a0)``
order).

:func:`reprojection_loss` compares that with a batch of
:func:`~img2prog.data.image_batches.image_batch` (the crop's intrinsics, the view's
extrinsics, the true mask and relative depth), at the grid's resolution by default.
"""
from __future__ import annotations

import torch
import torch.nn.functional as F

from img2prog.core.check import check_shape
from img2prog.core.errors import ShapeError

__all__ = ["project_occupancy", "reprojection_loss"]

_CORNERS = torch.tensor([[a, b, c] for a in (-0.5, 0.5) for b in (-0.5, 0.5) for c in (-0.5, 0.5)])
_EPS = 1e-6
_LOG_FLOOR = -9.21  # log 1e-4: a background pixel's BCE is at most 9.2 (an untrained grid fills every ray)


def project_occupancy(prob: torch.Tensor, K: torch.Tensor, extrinsics: torch.Tensor, *, size: int,  # noqa: N803
                      samples: int | None = None) -> dict[str, torch.Tensor]:
    """Render occupancy probabilities through perspective cameras (module doc).

    Args:
        prob: ``(B, N, N, N)`` in [0, 1], canonical frame, index ``[a0, a1, a2]``.
        K: ``(B, 3, 3)`` OpenCV intrinsics of the ``size`` x ``size`` picture.
        extrinsics: ``(B, 4, 4)`` world -> OpenCV camera.
        size: picture side in pixels.
        samples: points per ray (default ``2 N``: a step under a voxel).

    Returns:
        ``silhouette (B, size, size)``, ``log_empty (B, size, size)`` (``log prod (1 -
        p_k)``, for a stable BCE), ``depth (B, size, size)`` expected first-hit camera z,
        all differentiable in ``prob`` and in its dtype.
    """
    check_shape(prob, ["B", "N", "N", "N"], name="prob")
    check_shape(K, ["B", "3", "3"], name="K")
    check_shape(extrinsics, ["B", "4", "4"], name="extrinsics")
    if not len(prob) == len(K) == len(extrinsics):
        raise ShapeError(f"prob, K, extrinsics: expected the same B, got {len(prob)}, {len(K)}, {len(extrinsics)}")
    B, N = prob.shape[0], prob.shape[-1]
    D = samples or 2 * N  # noqa: N806
    dt, dev = prob.dtype, prob.device
    K, E = K.to(dt), extrinsics.to(dt)  # noqa: N806
    R, t = E[:, :3, :3], E[:, :3, 3]  # noqa: N806
    zc = (_CORNERS.to(dev, dt) @ R.transpose(1, 2) + t[:, None])[..., 2]  # (B, 8) camera z of the cube's corners
    near, far = zc.amin(1).clamp_min(1e-3), zc.amax(1).clamp_min(2e-3)
    s = (torch.arange(D, device=dev, dtype=dt) + 0.5) / D
    z = near[:, None] + (far - near)[:, None] * s  # (B, D)
    ax = torch.arange(size, device=dev, dtype=dt)
    v, u = torch.meshgrid(ax, ax, indexing="ij")
    pix = torch.stack([u, v, torch.ones_like(u)], -1).view(1, -1, 3)  # (1, P, 3), row-major pixels
    rays = pix @ torch.linalg.inv(K).transpose(1, 2)  # (B, P, 3): camera points at z = 1
    # world point at camera z: R^T (z r - t) = z R^T r - R^T t; grid_sample's coordinates
    # are 2 x world in the order (x, y, z) = (a2, a1, a0)
    step = (2 * rays @ R).flip(-1)  # (B, P, 3)
    origin = (-2 * (t[:, None] @ R)).flip(-1)  # (B, 1, 3)
    g = torch.addcmul(origin[:, :, None], step[:, :, None], z[:, None, :, None]).view(B, size, size, D, 3)
    p = F.grid_sample(prob[:, None], g, mode="bilinear", padding_mode="zeros", align_corners=False)[:, 0]
    log_free = torch.log1p(-p.clamp(0, 1 - _EPS))  # (B, size, size, D)
    acc = torch.cumsum(log_free, -1)
    before = torch.exp(acc - log_free)  # prod_{j<k} (1 - p_j)
    w = p * before
    log_empty = acc[..., -1]
    depth = (w * z[:, None, None]).sum(-1) + torch.exp(log_empty) * far[:, None, None]
    return {"silhouette": -torch.expm1(log_empty), "log_empty": log_empty, "depth": depth}


def _pool(x: torch.Tensor, size: int) -> torch.Tensor:
    return F.adaptive_avg_pool2d(x, size)[:, 0]


def reprojection_loss(prob: torch.Tensor, batch: dict[str, torch.Tensor], *, size: int | None = None,
                      samples: int | None = None,
                      depth_weight: float = 1.0) -> tuple[torch.Tensor, dict[str, float]]:
    """Projection consistency of ``prob (B, N, N, N)`` (canonical-frame occupancy
    probabilities) with a batch's true silhouette and depth, through its camera.

    ``batch``: ``K (B, 3, 3)`` (the crop's intrinsics at ``S`` px), ``extrinsics (B, 4, 4)``,
    ``mask (B, 1, S, S)``, ``depth (B, 1, S, S)`` relative (see
    :func:`~img2prog.data.image_batches.image_batch`), optionally ``inside (B, 1, S, S)``.
    The voxels are rendered at ``size`` px (default ``N``) by :func:`project_occupancy`,
    the maps area-averaged to ``size``.  Silhouette: BCE against the mask's coverage of
    each pixel (``log(1 - s)`` floored at ``log 1e-4``), weighted by the share of the
    pixel inside the picture (the frame cuts some photos).  Depth: L1 (world units, x 10
    as :func:`~img2prog.losses.image.sketch_loss` scales depth) between the predicted and
    the true depth over the pixels at least half on the object and wholly inside, both
    re-centred on their mean there (the true depth is relative).  Returns
    ``silhouette + depth_weight * depth`` and its parts.
    """
    for k in ("K", "extrinsics", "mask", "depth"):
        if k not in batch:
            raise ShapeError(f"batch: expected key {k!r} (a pack with cameras), got keys {sorted(batch)}")
    check_shape(batch["mask"], ["B", "1", "S", "S"], name="mask")
    S = batch["mask"].shape[-1]  # noqa: N806
    G = size or prob.shape[-1]  # noqa: N806
    from img2prog.data.image_batches import crop_intrinsics

    B = len(prob)  # noqa: N806
    half = torch.full((B,), S / 2, dtype=torch.float64, device=prob.device)
    K = crop_intrinsics(batch["K"].to(prob.device, torch.float64), half, half, 2 * half, size=G)  # noqa: N806
    out = project_occupancy(prob, K, batch["extrinsics"], size=G, samples=samples)
    dt = prob.dtype
    mask = batch["mask"].to(dt)
    cover = _pool(mask, G)
    inside = _pool(batch["inside"].to(dt), G) if "inside" in batch else torch.ones_like(cover)
    log_empty = out["log_empty"].clamp_min(_LOG_FLOOR)
    log_hit = torch.log(out["silhouette"].clamp_min(_EPS))
    bce = -(cover * log_hit + (1 - cover) * log_empty)
    sil = (bce * inside).sum() / inside.sum().clamp_min(1)
    true = _pool(batch["depth"].to(dt) * mask, G) / cover.clamp_min(_EPS)
    sel = ((cover >= 0.5) & (inside >= 1 - 1e-6)).to(dt)
    n = sel.flatten(1).sum(1).clamp_min(1)[:, None, None]

    def centred(d):
        return d - (d * sel).flatten(1).sum(1)[:, None, None] / n

    dep = ((centred(out["depth"]) - centred(true)).abs() * sel).sum() / sel.sum().clamp_min(1) * 10.0
    loss = sil + depth_weight * dep
    return loss, {"reproject_silhouette": float(sil.detach()), "reproject_depth": float(dep.detach())}
