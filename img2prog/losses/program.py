"""Losses of the program networks."""
from __future__ import annotations

import torch
import torch.nn.functional as F

from img2prog.core import constants as C


def generator_loss(logits: torch.Tensor, pred_args: torch.Tensor, blocks: torch.Tensor, live: torch.Tensor, *,
                   vacant_weight: float = 0.1, unused_weight: float = 0.1,
                   arg_weight: float = 1.5) -> tuple[torch.Tensor, dict[str, float]]:
    """Weighted NLL on tokens + MSE on arguments (the reference's 1 * NLL + 3 * 0.5 * MSE).

    Args:
        logits: (B, K, 3, 22) token logits.
        pred_args: (B, K, 3, 7) argument rows (voxel units).
        blocks: (B, K, 3, 8) teacher blocks.
        live: (B, K) bool, the blocks that count (non-vacant ones and the stop block).

    Vacant tokens and unused argument slots weigh ``0.1``.
    """
    from img2prog.models.generator import arg_mask

    tok = blocks[..., 0]
    args = blocks[..., 1:].to(pred_args.dtype)
    live3 = live.unsqueeze(-1).expand_as(tok).to(logits.dtype)
    tw = torch.where(tok == C.ID_VACANT, vacant_weight, 1.0) * live3
    ce = F.cross_entropy(logits.reshape(-1, C.VOCAB_SIZE).float(), tok.reshape(-1), reduction="none")
    nll = (ce * tw.reshape(-1)).sum() / tw.sum().clamp(min=1)
    used = arg_mask(tok).to(pred_args.dtype)
    aw = (used + (1 - used) * unused_weight) * live3.unsqueeze(-1)
    mse = (((pred_args.float() - args) ** 2) * aw).sum() / aw.sum().clamp(min=1)
    loss = nll + arg_weight * mse
    return loss, {"nll": float(nll.detach()), "mse": float(mse.detach())}


def weighted_voxel_bce(logits: torch.Tensor, target: torch.Tensor, *, pos_weight: float = 5.0) -> torch.Tensor:
    """BCE with occupied voxels weighted ``pos_weight`` and empty ones 1 (the reference's
    2-class NLL with weights [1, 5]), normalised by the total weight.

    Args:
        logits: (B, N, N, N) occupancy logits.
        target: (B, N, N, N) 0/1 occupancy.
    """
    target = target.to(logits.dtype)
    w = 1 + (pos_weight - 1) * target
    return (F.binary_cross_entropy_with_logits(logits, target, reduction="none") * w).sum() / w.sum()
