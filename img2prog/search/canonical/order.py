"""Canonical form: the order of what draws the same in any order (loops of one copy
unwrapped, nested steps and stacked IDs ordered, rotations started at their least angle,
blocks sorted)."""
from __future__ import annotations

import torch

from img2prog.core import constants as C
from img2prog.search.common import _draws_as, _id_mask


def unwrap_single_loops(blocks: torch.Tensor) -> torch.Tensor:
    """Remove translation loops of one copy, or whose copies all coincide (a step of
    zero): they draw their body once, where it is.  ``[T(1), P, 0]`` is ``[P, 0, 0]``,
    ``[T, T(1), P]`` is ``[T, P, 0]``.  (B, K, 3, 8) -> same."""
    still = (blocks[..., 2:5] == 0).all(-1)
    one = (blocks[..., 0] == C.ID_TRANSLATE) & ((blocks[..., 1] == 1) | still)  # (B, K, 3)
    if not bool(one.any()):
        return blocks.clone()
    pos = torch.arange(C.NUM_STEPS, device=blocks.device)
    order = (one.long() * C.NUM_STEPS + pos).argsort(-1)  # the other rows first, in order
    out = blocks.gather(2, order[..., None].expand_as(blocks)).clone()
    out[pos >= C.NUM_STEPS - one.sum(-1, keepdim=True)] = 0
    return out


def order_nested_steps(blocks: torch.Tensor) -> torch.Tensor:
    """Write the two translations of each ``[T, T, P]`` block in one order: the
    greater offset (compared a0, then a1, then a2; then the greater count) first, as
    every template writes them.  Copy ``i * u + j * v`` for ``i < n_u``, ``j < n_v``
    is the same set either way round, so the drawing is unchanged.  (B, K, 3, 8) -> same."""
    ids = blocks[..., 0]
    nested = (ids[..., 0] == C.ID_TRANSLATE) & (ids[..., 1] == C.ID_TRANSLATE)
    u, v = blocks[..., 0, :], blocks[..., 1, :]
    sign = (u[..., 2:5] - v[..., 2:5]).sign()
    key = (sign[..., 0] * 4 + sign[..., 1] * 2 + sign[..., 2]) * 2 + (u[..., 1] - v[..., 1]).sign()  # lexicographic
    swap = nested & (key < 0)
    out = blocks.clone()
    out[..., 0, :] = torch.where(swap[..., None], v, u)
    out[..., 1, :] = torch.where(swap[..., None], u, v)
    return out


_STACKS = ((C.ID_BASE_SQUARE, C.ID_SUPPORT_CUBOID, C.ID_TOP_SQUARE),
           (C.ID_BASE_CIRCLE, C.ID_SUPPORT_CYLINDER, C.ID_TOP_CIRCLE))
"""Statement IDs that draw alike, from the lowest part of a stack to the highest."""


def stack_ids_upward(blocks: torch.Tensor) -> torch.Tensor:
    """Give the plain parts of each family that draw alike (``_STACKS``: square base,
    support and seat; round ones) their IDs by height: a base below a support below a
    seat, as every template stacks them (a seat written as the support under a
    support written as the seat draws the same).  Parts at one height keep theirs.
    (B, K, 3, 8) -> same."""
    out = blocks.clone()
    tok = blocks[..., 0]
    plain = (tok[..., 1] == C.ID_VACANT)
    h = blocks[..., 0, 1]
    big = 1 << 20
    for ids in _STACKS:
        rank = torch.full((C.VOCAB_SIZE,), -1, dtype=torch.long, device=blocks.device)
        rank[list(ids)] = torch.arange(len(ids), device=blocks.device)
        r = rank[tok[..., 0].clamp(0, C.VOCAB_SIZE - 1)]
        member = plain & (r >= 0)
        some = member.sum(1) >= 2
        if not bool(some.any()):
            continue
        m, rr, hh = member[some], r[some], h[some]
        by_height = torch.where(m, hh * len(ids) + rr, big).argsort(dim=1, stable=True)  # members, low to high
        ranks = torch.where(m, rr, big).sort(1).values  # their IDs' ranks, low to high
        new = rr.clone()
        new.scatter_(1, by_height, ranks)
        new = torch.where(m, new, rr)
        table = torch.tensor(ids, device=blocks.device)
        sub = out[some]
        sub[..., 0, 0] = torch.where(m, table[new.clamp(0, len(ids) - 1)], sub[..., 0, 0])
        out[some] = sub
    return out


def _rotation_key(rows: torch.Tensor) -> torch.Tensor:
    """(M, 8) rotated body rows -> (M,) float64 sort key of where the copy points: a
    cross arm's direction ``k mod 4``; a segment's angle in degrees [0, 360) about its
    first end point, 0 toward +a2, 90 toward -a1 (the templates' own measure)."""
    d1 = (rows[:, 5] - rows[:, 2]).double()
    d2 = (rows[:, 6] - rows[:, 3]).double()
    angle = torch.rad2deg(torch.atan2(-d1, d2)).remainder(360.0)
    # a rounding hair below 360 is 0 again: the same direction
    angle = torch.where(angle > 360.0 - 1e-6, 0.0, angle)
    return torch.where(rows[:, 0] == C.ID_BASE_LINE, rows[:, 6].remainder(4).double(), angle)


@torch.no_grad()
def start_rotations_first(blocks: torch.Tensor, *, size: int = C.GRID_SIZE) -> torch.Tensor:
    """Start every rotation loop at its first copy in angle, keeping the drawing.

    Four spokes from 0 or from 90 degrees are the same star: each copy of a rotation
    loop could start it.  A loop of segments gets k = 1 (it turns them by 360 / n
    degrees, whatever its k).  Of those that draw the same, this picks the copy pointing
    at the least angle (:func:`_rotation_key`; a cross arm's direction taken mod 4).

    Args:
        blocks: (B, K, 3, 8) int64 programs.

    Returns:
        (B, K, 3, 8) int64.
    """
    from img2prog.executor.symbolic import execute, unroll_blocks

    blocks = blocks.clone()
    # a segment's copies turn by 360 / n degrees whatever the loop's k: written 1, as templates do
    lines = (blocks[:, :, 0, 0] == C.ID_ROTATE) & (blocks[:, :, 1, 0] == C.ID_LINE)
    blocks[..., 0, 2][lines] = 1
    rot = (blocks[:, :, 0, 0] == C.ID_ROTATE) & _id_mask(blocks[:, :, 1, 0], C.ROTATABLE)
    rot &= blocks[:, :, 0, 1] >= 1
    b, k = rot.nonzero(as_tuple=True)
    if not len(b):
        return blocks
    loops = blocks[b, k]  # (L, 3, 8)
    copies = unroll_blocks(loops[:, None])  # (L, P, 8): copy q of each loop in order, then padding
    L, P = copies.shape[:2]
    real = torch.arange(P, device=blocks.device)[None, :] < loops[:, 0, 1, None].clamp(max=P)
    real &= copies[..., 0] != C.ID_VACANT  # an invalid loop unrolls to nothing: it stays as written
    cand = loops[:, None].expand(L, P, C.NUM_STEPS, C.ROW_WIDTH).clone()
    cand[:, :, 1] = copies
    arm = cand[:, :, 1, 0] == C.ID_BASE_LINE
    cand[:, :, 1, 6] = torch.where(arm, cand[:, :, 1, 6].remainder(4), cand[:, :, 1, 6])
    alone = execute(loops[:, None], size=size)
    flat = cand.view(L * P, 1, C.NUM_STEPS, C.ROW_WIDTH)
    same = _draws_as(flat, alone.repeat_interleave(P, 0), size=size).view(L, P) & real
    key = torch.where(same, _rotation_key(copies.view(-1, C.ROW_WIDTH)).view(L, P), float("inf"))
    least, pick = key.min(1)  # the first of equal keys: the earliest copy
    ok = torch.isfinite(least)
    blocks[b[ok], k[ok]] = cand[torch.arange(L, device=blocks.device)[ok], pick[ok]]
    return blocks


def _block_rank() -> torch.Tensor:  # built once, as _RANK
    rank = torch.full((C.VOCAB_SIZE,), len(C.BLOCK_ORDER), dtype=torch.long)
    for r, i in enumerate(C.BLOCK_ORDER):
        rank[i] = r
    rank[C.ID_VACANT] = len(C.BLOCK_ORDER) + 1  # vacant blocks last
    return rank


_RANK = _block_rank()


def sort_blocks(blocks: torch.Tensor) -> torch.Tensor:
    """Sort each program's blocks: by the part they draw (``C.BLOCK_ORDER``), then by
    their rows, value by value; vacant blocks last.  A program draws the union of its
    blocks, so every order draws the same.  (B, K, 3, 8) -> same."""
    B, K = blocks.shape[:2]
    tok = blocks[..., 0]
    loop = (tok == C.ID_TRANSLATE) | (tok == C.ID_ROTATE)
    body = tok.gather(2, (~loop).long().argmax(-1, keepdim=True))[..., 0]  # the first row not a loop
    keys = [_RANK.to(blocks.device)[body.clamp(0, C.VOCAB_SIZE - 1)], *blocks.flatten(2).unbind(-1)]
    idx = torch.arange(K, device=blocks.device).expand(B, K)
    for key in reversed(keys):  # least significant first, each sort stable
        idx = idx.gather(1, key.gather(1, idx).argsort(dim=1, stable=True))
    return blocks.gather(1, idx[..., None, None].expand_as(blocks))
