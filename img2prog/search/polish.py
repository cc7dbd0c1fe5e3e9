"""Hill climbing on whole programs.

:func:`polish_programs`: IoU raised by one-voxel edits (an argument, a bottom or start
face, a face two parts share) and block drops.  It fixes what a block-by-block search
cannot: a seat one layer too thick over a support one layer too short, blocks a
generator adds because it did not stop.  :func:`sidestep_programs`: polishing again from
the edits that keep the IoU (a plateau hill climbing cannot cross)."""
from __future__ import annotations

import torch

from img2prog.core import constants as C
from img2prog.search.canonical.hidden import drop_hidden_blocks
from img2prog.search.common import (_bits, _dilate, _drops, _first_copies, _id_mask, _loop_pairs, _rest_bits, _stacked, _swaps, first_best)


def _moves(blocks: torch.Tensor) -> torch.Tensor:
    """Local edits of programs ``blocks`` (B, K, 3, 8), over their flattened K * 3 rows.

    Returns (M, 10) int64: ``shape`` then three edits ``(row, slot, delta)`` (row -1: none):

    * every used argument +-1;
    * a part's bottom face moved by one, its top face kept: ``(h +- 1, t -+ 1)``;
    * a face two parts share moved by one (part i stands on part j: ``h_i = h_j + t_j``):
      i's bottom and j's top move together.  No single edit does this when i hides
      j's top, and it is the generator's commonest miss (a seat one layer too thick
      over a support one layer too short);
    * the start face of a part anchored at a corner moved by one along a1 or a2, its
      far face kept: ``(s +- 1, r -+ 1)`` (a back starting one voxel late);
    * one a1 face of a panel centred on a1 moved by two, the other kept:
      ``(s1 +- 1, r1 + 1)`` and ``(s1 +- 1, r1 - 1)`` (an arm panel reaching two voxels
      too far toward the back);
    * in a translation loop of such parts stepping along that axis, the faces the
      copies turn to each other, or those they turn away, moved by one in every copy
      (a pair of side panels one voxel too thick on their inner faces);
    * the first copy of a translation loop moved by one along a step axis, the last
      kept: the body's position ``+-1``, that step ``-+1`` (a leg pair starting one
      voxel early, its far copy in place);
    * a disc made the square of its arguments or a square the disc, its radius kept or
      moved by one (a circle base of radius 9 drawn as a square one of radius 8).
      Slot -1 of such an edit is the statement ID.
    """
    from img2prog.dsl.encoding import arg_mask

    B = blocks.shape[0]
    rows = blocks.reshape(B, -1, C.ROW_WIDTH)
    dev = blocks.device
    tok = rows[..., 0]
    used = arg_mask(tok)  # (B, R, 7); none for vacant rows
    ext = _id_mask(tok, C.VERTICAL_EXTENTS)  # (B, R)
    single, edge, shared = used.nonzero(), ext.nonzero(), _stacked(rows).nonzero()
    starts = [(1, _id_mask(tok, C.START_FACES_A1).nonzero()), (2, _id_mask(tok, C.START_FACES_A2).nonzero())]
    panels = _id_mask(tok, C.CENTRED_A1_PANELS).nonzero()
    pairs = _loop_pairs(blocks)
    firsts = _first_copies(blocks)

    def col(n, v):
        return torch.full((n,), v, dtype=torch.long, device=dev)

    out = []
    for d in (-1, 1):
        n = len(single)
        out.append(torch.stack([single[:, 0], single[:, 1], single[:, 2], col(n, d),
                                col(n, -1), col(n, 0), col(n, 0), col(n, -1), col(n, 0), col(n, 0)], 1))
        n = len(edge)
        out.append(torch.stack([edge[:, 0], edge[:, 1], col(n, 0), col(n, d), edge[:, 1], col(n, 3), col(n, -d),
                                col(n, -1), col(n, 0), col(n, 0)], 1))
        n = len(shared)
        out.append(torch.stack([shared[:, 0], shared[:, 1], col(n, 0), col(n, d), shared[:, 1], col(n, 3),
                                col(n, -d), shared[:, 2], col(n, 3), col(n, d)], 1))
        for slot, start in starts:  # (s - d, r + d): the start face moves, the far one stays
            n = len(start)
            out.append(torch.stack([start[:, 0], start[:, 1], col(n, slot), col(n, -d), start[:, 1], col(n, slot + 3),
                                    col(n, d), col(n, -1), col(n, 0), col(n, 0)], 1))
        n = len(panels)
        for side in (-1, 1):  # (s1 + side * d, r1 + d): the face on -side stays
            out.append(torch.stack([panels[:, 0], panels[:, 1], col(n, 1), col(n, side * d), panels[:, 1], col(n, 4),
                                    col(n, d), col(n, -1), col(n, 0), col(n, 0)], 1))
        for slot, b, loop, body in pairs:
            n = len(b)
            # the faces copies turn to each other: (r + d, offset - d); those they turn away: (s - d, r + d, offset + d)
            out.append(torch.stack([b, body, col(n, slot + 3), col(n, d), loop, col(n, slot + 1), col(n, -d),
                                    col(n, -1), col(n, 0), col(n, 0)], 1))
            out.append(torch.stack([b, body, col(n, slot), col(n, -d), body, col(n, slot + 3), col(n, d),
                                    loop, col(n, slot + 1), col(n, d)], 1))
        for axis, b, loop, body in firsts:  # (position + d, step - d)
            n = len(b)
            out.append(torch.stack([b, body, col(n, axis), col(n, d), loop, col(n, axis + 1), col(n, -d),
                                    col(n, -1), col(n, 0), col(n, 0)], 1))
    # a disc written as the square of its arguments or the other way, radius kept or +-1
    # (slot -1 edits the statement ID: its partner is one ID away)
    swap, partner = _swaps(tok)
    for d in (0, -1, 1):
        n = len(swap)
        out.append(torch.stack([swap[:, 0], swap[:, 1], col(n, -1), partner, swap[:, 1], col(n, 4), col(n, d),
                                col(n, -1), col(n, 0), col(n, 0)], 1))
    return torch.cat(out)


@torch.no_grad()
def polish_programs(target: torch.Tensor, blocks: torch.Tensor, *, rounds: int = C.POLISH_ROUNDS,
                    chunk: int = 2048, drops: bool = True) -> torch.Tensor:
    """Hill-climb whole programs on IoU with the target by local edits (:func:`_moves`)
    and by dropping a block.

    Shapes not yet drawn exactly first lose their hidden blocks
    (:func:`drop_hidden_blocks`).  Each round executes every edit of every such shape
    and keeps, per shape, the edit that raises the IoU most; only strict gains count (a dropped block
    also wins a tie), so programs that draw the target already, and hidden extents, are
    left as the generator wrote them.

    Args:
        target: (B, N, N, N) bool.
        blocks: (B, K, 3, 8) int64 programs.
        rounds: at most this many edits per shape.
        chunk: candidate programs executed per call (memory: ``chunk * N**3`` bytes).
        drops: also try dropping blocks (and drop hidden ones first); ``False`` keeps
            every part, only moving faces: how ``photo`` fits a completed program to
            raw voxels that miss parts it put back.

    Returns:
        (B, K, 3, 8) int64, the polished programs.
    """
    N = target.shape[-1]
    target = target.bool()
    blocks = blocks.clone()
    words = _bits(target)  # scoring works on bit-packed grids: a candidate's drawing is 4 KB, not 32
    cur = _iou_packed(words, blocks, torch.arange(len(blocks), device=blocks.device), size=N, chunk=chunk)
    live = (cur < 1).nonzero(as_tuple=True)[0]
    # A block drawn twice (a generator that has not stopped repeats one) cannot be
    # dropped by single drops when it is wrong: the copies go first, the drawing kept.
    if drops:
        blocks[live] = drop_hidden_blocks(blocks[live], size=N)
    for _ in range(rounds):
        if not live.numel():
            break
        cand, shape, raw, M = _edit_round(words, target, blocks, live, chunk=chunk)
        if not drops:
            cand, shape, raw = cand[:M], shape[:M], raw[:M]
        # a dropped block wins ties: of two programs drawing as well, the shorter
        bonus = torch.cat([torch.zeros(M), torch.full((len(cand) - M,), C.DROP_BONUS)]).to(cand.device)
        first = first_best(raw + bonus, shape, cur)
        gain = first[live] < len(cand)
        if not bool(gain.any()):
            break
        won = live[gain]
        blocks[won] = cand[first[won]]
        cur[won] = raw[first[won]]
        live = won[cur[won] < 1]
    return blocks


@torch.no_grad()
def sidestep_programs(target: torch.Tensor, blocks: torch.Tensor, *, width: int = C.SIDESTEP_WIDTH,
                      rounds: int = C.SIDESTEP_ROUNDS, chunk: int = 2048) -> torch.Tensor:
    """Polish again from the sideways edits of programs polishing left short of their
    target.

    Hill climbing stops where every edit lowers the IoU; some fixes need one edit that
    keeps it first (a locker's face moved out under a side panel that hides it, so
    that the panel's inner face can move in).  For each shape not drawn exactly, up to
    ``width`` edits of :func:`_moves` that leave its IoU as it is are each polished
    (:func:`polish_programs`), and the best result is kept when it raises the IoU.

    Args:
        target: (B, N, N, N) bool.
        blocks: (B, K, 3, 8) int64 programs (polished).
        width: at most this many sideways edits per shape, in the order of :func:`_moves`.
        rounds: polish rounds after each.

    Returns:
        (B, K, 3, 8) int64.
    """
    N = target.shape[-1]
    target = target.bool()
    blocks = blocks.clone()
    words = _bits(target)
    cur = _iou_packed(words, blocks, torch.arange(len(blocks), device=blocks.device), size=N, chunk=chunk)
    live = (cur < 1).nonzero(as_tuple=True)[0]
    if not live.numel() or width <= 0:
        return blocks
    cand, shape, raw, M = _edit_round(words, target, blocks, live, chunk=chunk)
    side = ((raw[:M] - cur[shape[:M]]).abs() <= 1e-7).nonzero(as_tuple=True)[0]
    # the first `width` of each shape: rank within the shape's run after a stable sort
    order = side[torch.sort(shape[side], stable=True).indices]
    g = shape[order]
    start = torch.ones_like(g, dtype=torch.bool)
    start[1:] = g[1:] != g[:-1]
    pos = torch.arange(len(g), device=g.device)
    first_pos = torch.cummax(torch.where(start, pos, 0), 0).values
    pick = order[(pos - first_pos) < width]
    if not len(pick):
        return blocks
    vs = shape[pick]
    pol = polish_programs(target[vs], cand[pick], rounds=rounds, chunk=chunk)
    sc = _iou_packed(words, pol, vs, size=N, chunk=chunk)
    first = first_best(sc, vs, cur)
    won = (first < len(sc)).nonzero(as_tuple=True)[0]
    blocks[won] = pol[first[won]]
    return blocks


def _iou_packed(words: torch.Tensor, progs: torch.Tensor, shape: torch.Tensor, *, size: int,
                chunk: int) -> torch.Tensor:
    """IoU of programs ``progs`` (Q, K, 3, 8) with the bit-packed targets ``words[shape]``."""
    from img2prog.executor.symbolic import execute
    from img2prog.metrics.shape import count_bits

    out = torch.empty(len(progs), device=progs.device)
    for s in range(0, len(progs), chunk):
        occ = _bits(execute(progs[s:s + chunk], size=size, packed=True), packed=True)
        t = words.index_select(0, shape[s:s + chunk])
        out[s:s + chunk] = count_bits(occ & t) / count_bits(occ | t).clamp(min=1)
    return out


def _edit_round(words: torch.Tensor, target: torch.Tensor, blocks: torch.Tensor, live: torch.Tensor, *,
                chunk: int) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, int]:
    """Every edit (:func:`_moves`) and every block drop of the programs ``blocks[live]``
    that touches a part near a wrong voxel, scored.

    Returns the candidate programs (Q, K, 3, 8), their shape indices (Q,), their IoU
    with the target (Q,), and M: candidates ``[:M]`` are edits, the rest drops.
    """
    from img2prog.executor.symbolic import execute
    from img2prog.metrics.shape import count_bits

    N, K = target.shape[-1], blocks.shape[1]

    def over_rest(one_block, rest, l, k) -> torch.Tensor:
        """IoU of block ``one_block[q]`` (Q, 3, 8) (None: nothing) drawn over
        ``rest[l[q], k[q]]`` with target[live[l[q]]]."""
        out = torch.empty(len(l), device=rest.device)
        flat = rest.view(-1, rest.shape[-1])
        for s in range(0, len(l), chunk):
            # index_select copies whole rows (indexing with two index tensors goes word by word)
            x = flat.index_select(0, l[s:s + chunk] * rest.shape[1] + k[s:s + chunk])
            if one_block is not None:
                x |= _bits(execute(one_block[s:s + chunk, None], size=N, packed=True), packed=True)
            t = words.index_select(0, live.index_select(0, l[s:s + chunk]))
            out[s:s + chunk] = count_bits(x & t) / count_bits(x | t).clamp(min=1)
        return out

    # Only parts within REACH voxels of a wrong voxel are edited: a face moved by
    # one voxel changes voxels next to the part only.  Loop rows move whole
    # copies, so their edits are always tried.
    L = len(live)
    each = _bits(execute(blocks[live].reshape(-1, 1, C.NUM_STEPS, C.ROW_WIDTH), size=N, packed=True),
                 packed=True).view(L, K, -1)
    wrong = execute(blocks[live], size=N) ^ target[live]
    near = _bits(_dilate(wrong, C.POLISH_REACH))[:, None]
    touch = (each & near).ne(0).any(2)  # (L, K)
    mv = _moves(blocks[live])
    rows = blocks[live].reshape(L, -1, C.ROW_WIDTH)
    loops = _id_mask(rows[mv[:, 0], mv[:, 1], 0], (C.ID_TRANSLATE, C.ID_ROTATE))
    keep = touch[mv[:, 0], mv[:, 1] // C.NUM_STEPS] | loops
    b3 = mv[:, 7].clamp(min=0) // C.NUM_STEPS
    keep |= (mv[:, 7] >= 0) & touch[mv[:, 0], b3]
    mv = mv[keep]
    M = len(mv)
    cand = rows[mv[:, 0]].clone()
    k = torch.arange(M, device=mv.device)
    for e in (1, 4, 7):
        on = mv[:, e] >= 0
        cand[k[on], mv[on, e], 1 + mv[on, e + 1]] += mv[on, e + 2]
    cand[..., 1:] = cand[..., 1:].clamp(C.ARG_MIN, C.ARG_MAX)
    cand = cand.view(M, K, C.NUM_STEPS, C.ROW_WIDTH)
    drops, dl = _drops(blocks[live])
    cand = torch.cat([cand, drops])
    shape = torch.cat([live[mv[:, 0]], live[dl]])
    # Most edits change one block: that block is drawn alone over the rest of its
    # program (the other blocks, drawn above), a sixth of the cost of the whole; a
    # drop draws the rest alone.  Edits of two blocks execute the whole program.
    rest = _rest_bits(each)
    kb = mv[:, 1] // C.NUM_STEPS
    one = torch.ones(M, dtype=torch.bool, device=mv.device)
    for e in (4, 7):
        one &= (mv[:, e] < 0) | (mv[:, e] // C.NUM_STEPS == kb)
    raw = torch.empty(len(cand), device=cand.device)
    o = one.nonzero(as_tuple=True)[0]
    raw[o] = over_rest(cand[o, kb[o]], rest, mv[o, 0], kb[o])
    w = (~one).nonzero(as_tuple=True)[0]
    raw[w] = _iou_packed(words, cand[w], shape[w], size=N, chunk=chunk)
    d = torch.arange(len(dl), device=dl.device)
    _, kd = (blocks[live][:, :, 0, 0] != C.ID_VACANT).nonzero(as_tuple=True)
    raw[M + d] = over_rest(None, rest, dl, kd)
    return cand, shape, raw, M
