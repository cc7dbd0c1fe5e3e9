"""Execution-guided refinement of a predicted block: a small search over its arguments.

A generator's tokens are nearly always right; what breaks a program is an argument
off by a voxel (measured: 87% of the wrong programs of a regressing generator had
every token of the first wrong block right and an argument off by one).  The
generator proposes, for its least certain argument slots, its second choice of value;
given the target and the canvas drawn so far, each round applies every remaining
proposal to the block alone, executes them all in one batched call, and keeps the one
that raises the IoU of ``canvas | block`` with the target the most.  It stops when no
proposal helps.  Only strict gains count, so ties (a leg whose end hides inside the
top) keep the network's first choice.
"""
from __future__ import annotations

import torch

from img2prog.core import constants as C


@torch.no_grad()
def refine_blocks(target: torch.Tensor, canvas: torch.Tensor, block: torch.Tensor,
                  moves: torch.Tensor) -> torch.Tensor:
    """Improve one predicted block per shape by trying proposed argument values.

    Args:
        target: (B, N, N, N) bool, the shapes.
        canvas: (B, N, N, N) bool, what the blocks before this one draw.
        block: (B, 3, 8) int64, the predicted block (vacant blocks are left alone).
        moves: (B, P, 3) int64 proposals ``(step, argument slot, value)``; a step of -1
            pads.  Each proposal is applied at most once.

    Returns:
        (B, 3, 8) int64, the refined blocks.
    """
    from img2prog.executor.symbolic import execute

    N, P = target.shape[-1], moves.shape[1]
    block = block.clone()
    live = ((block[:, 0, 0] != C.ID_VACANT) & (moves[..., 0] >= 0).any(1)).nonzero(as_tuple=True)[0]
    if P == 0 or not live.numel():
        return block
    tgt, cnv = target[live].bool(), canvas[live].bool()
    # IoU(canvas | b, target) = (|C & T| + |b & (T - C)|) / (|C | T| + |b - (C | T)|)
    gain, outside = tgt & ~cnv, ~(tgt | cnv)
    base_i = (tgt & cnv).flatten(1).sum(1).float()
    base_u = (tgt | cnv).flatten(1).sum(1).float()

    def score(blocks: torch.Tensor, r: torch.Tensor) -> torch.Tensor:  # (Q, 3, 8) blocks of shapes r
        occ = execute(blocks[:, None], size=N)

        def count(mask: torch.Tensor) -> torch.Tensor:  # |occ & mask|, summed as bytes (2x faster than bools)
            return (occ & mask[r]).flatten(1).view(torch.uint8).sum(1, dtype=torch.int32).float()

        return (base_i[r] + count(gain)) / (base_u[r] + count(outside)).clamp(min=1)

    blk, mv = block[live], moves[live].clone()
    rows = torch.arange(len(live), device=block.device)
    cur = score(blk, rows)
    for _ in range(P):
        li, pi = (mv[rows, :, 0] >= 0).nonzero(as_tuple=True)  # the untried proposals
        if not li.numel():
            break
        m = mv[rows[li], pi]
        cand = blk[rows[li]].clone()
        cand[torch.arange(len(li), device=cand.device), m[:, 0], 1 + m[:, 1]] = m[:, 2]
        sc = torch.full((len(rows), P), -1.0, device=cand.device)
        sc[li, pi] = score(cand, rows[li])
        best, pick = sc.max(1)
        better = best > cur[rows] + 1e-7
        if not bool(better.any()):
            break
        win = rows[better]
        at = torch.zeros(len(rows), P, dtype=torch.long, device=cand.device)
        at[li, pi] = torch.arange(len(li), device=cand.device)
        blk[win] = cand[at[better, pick[better]]]
        cur[win] = best[better]
        mv[win, pick[better], 0] = -1  # used
        rows = win
    block[live] = blk
    return block
