"""Refinement while decoding (:func:`refine_blocks`).

A generator's tokens are nearly always right; what breaks a program is an argument off
by a voxel (measured: 87% of the wrong programs of a regressing generator had every
token of the first wrong block right and an argument off by one).  For its least certain
argument slots the generator proposes its second choice; each round applies every
remaining proposal to the block alone, executes them in one batched call and keeps the
one that raises the IoU of ``canvas | block`` with the target most.  Ties (a leg whose
end hides in the top) keep the network's first choice."""
from __future__ import annotations

import torch

from img2prog.core import constants as C
from img2prog.search.common import _bits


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
    from img2prog.metrics.shape import count_bits

    N, P = target.shape[-1], moves.shape[1]
    block = block.clone()
    live = ((block[:, 0, 0] != C.ID_VACANT) & (moves[..., 0] >= 0).any(1)).nonzero(as_tuple=True)[0]
    if P == 0 or not live.numel():
        return block
    tgt, cnv = target[live].bool(), canvas[live].bool()
    # IoU(canvas | b, target) = (|C & T| + |b & (T - C)|) / (|C | T| + |b - (C | T)|)
    base_i = (tgt & cnv).flatten(1).sum(1).float()
    base_u = (tgt | cnv).flatten(1).sum(1).float()
    gain, outside = _bits(tgt & ~cnv), _bits(~(tgt | cnv))  # scored on packed bits: 8x fewer bytes

    def score(blocks: torch.Tensor, r: torch.Tensor) -> torch.Tensor:  # (Q, 3, 8) blocks of shapes r
        occ = _bits(execute(blocks[:, None], size=N, packed=True), packed=True)

        def count(mask: torch.Tensor) -> torch.Tensor:  # |occ & mask|
            return count_bits(occ & mask[r]).float()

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
