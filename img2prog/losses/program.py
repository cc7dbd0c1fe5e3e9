"""Losses of the program networks."""
from __future__ import annotations

import torch
import torch.nn.functional as F

from img2prog.core import constants as C


def generator_loss(logits: torch.Tensor, arg_logits: torch.Tensor, blocks: torch.Tensor, live: torch.Tensor, *,
                   vacant_weight: float = 0.1, unused_weight: float = 0.1, arg_weight: float = 1.0,
                   mse_weight: float = 0.02) -> tuple[torch.Tensor, dict[str, float]]:
    """Weighted NLL on tokens and on argument values, plus a small MSE on the expected
    argument values (it keeps each slot's distribution peaked where guided adaptation
    reads its mean).

    Args:
        logits: (B, K, 3, 22) token logits.
        arg_logits: (B, K, 3, 7, ARG_BINS) argument logits.
        blocks: (B, K, 3, 8) teacher blocks.
        live: (B, K) bool, the blocks that count (non-vacant ones and the stop block).

    As in the reference, vacant tokens and unused argument slots weigh ``0.1``.
    """
    from img2prog.dsl.encoding import arg_mask
    from img2prog.models.generator import arg_classes, expected_args

    tok = blocks[..., 0]
    live3 = live.unsqueeze(-1).expand_as(tok).float()
    tw = torch.where(tok == C.ID_VACANT, vacant_weight, 1.0) * live3
    ce = F.cross_entropy(logits.reshape(-1, C.VOCAB_SIZE).float(), tok.reshape(-1), reduction="none")
    nll = (ce * tw.reshape(-1)).sum() / tw.sum().clamp(min=1)
    used = arg_mask(tok).float()
    aw = (used + (1 - used) * unused_weight) * live3.unsqueeze(-1)
    arg_logits = arg_logits.float()
    ace = F.cross_entropy(arg_logits.reshape(-1, C.ARG_BINS), arg_classes(blocks[..., 1:]).reshape(-1),
                          reduction="none")
    arg_nll = (ace * aw.reshape(-1)).sum() / aw.sum().clamp(min=1)
    err = expected_args(arg_logits) - blocks[..., 1:].float()
    mse = ((err ** 2) * aw).sum() / aw.sum().clamp(min=1)
    loss = nll + arg_weight * arg_nll + mse_weight * mse
    return loss, {"nll": float(nll.detach()), "arg_nll": float(arg_nll.detach()), "mse": float(mse.detach())}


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
