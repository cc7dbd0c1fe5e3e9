"""Program search around the generator's output, scored by the symbolic executor.

The steps, in the order inference runs them:

* :func:`refine_blocks`, while decoding: a generator's tokens are nearly always right;
  what breaks a program is an argument off by a voxel (measured: 87% of the wrong
  programs of a regressing generator had every token of the first wrong block right
  and an argument off by one).  For its least certain argument slots the generator
  proposes its second choice; each round applies every remaining proposal to the
  block alone, executes them in one batched call and keeps the one that raises the
  IoU of ``canvas | block`` with the target most.  Ties (a leg whose end hides in the
  top) keep the network's first choice.
* :func:`polish_programs`, on whole programs: hill climbing on IoU by one-voxel edits
  (an argument, a bottom or start face, a face two parts share) and block drops.  It fixes what
  a block-by-block search cannot: a seat one layer too thick over a support one
  layer too short, blocks a generator adds because it did not stop.
* :func:`refit_backs`, :func:`refit_lines` and :func:`sidestep_programs`, on programs
  still not drawing their target: a tilted back's tilt, height and bottom face changed
  together, a segment's end points moved by up to 4 voxels at once, and polishing again
  from edits that keep the IoU (a plateau hill climbing cannot cross).  (Retrying,
  decoding without refinement and appending decode again: ``ProgramGenerator.infer``.)
* :func:`settle_programs`: of the programs drawing the same voxels, one canonical
  program, the form template labels are given: blocks sorted, hidden blocks dropped,
  hidden faces moved to where parts meet, the face two parts of one footprint share
  lowered, parts that draw as one merged, thick bars written as sideboards, thin
  supports on the floor written as bases, a support run up through a seat split at the
  arm panels beside it, a support that a back stands on written as the seat, rotations
  started at their least angle.
  The drawing never changes.
"""
from __future__ import annotations

import functools

import torch

from img2prog.core import constants as C


def _id_mask(tokens: torch.Tensor, ids) -> torch.Tensor:
    """(...) statement IDs -> (...) bool: which are in ``ids`` (a set, or a dict's keys)."""
    key = (frozenset(ids), tokens.device)
    table = _ID_TABLES.get(key)
    if table is None:  # built once per ID set (the search asks some thousand times a batch)
        if len(_ID_TABLES) > 512:
            _ID_TABLES.clear()
        table = _ID_TABLES[key] = torch.zeros(C.VOCAB_SIZE, dtype=torch.bool, device=tokens.device)
        table[sorted(key[0])] = True
    return table[tokens.clamp(0, C.VOCAB_SIZE - 1)]


_ID_TABLES: dict = {}


def _draws_as(programs: torch.Tensor, drawn: torch.Tensor, *, size: int) -> torch.Tensor:
    """(M, K, 3, 8) programs, (M, N, N, N) drawings (bool, or bit-packed uint8 as
    ``execute(..., packed=True)`` gives them) -> (M,) bool: each program draws its one."""
    from img2prog.executor.symbolic import execute
    from img2prog.metrics.shape import same_grids

    return same_grids(execute(programs, size=size, packed=drawn.dtype == torch.uint8), drawn)


def _first_same(cand: torch.Tensor, owner: torch.Tensor, drawn: torch.Tensor, groups: int, *,
                size: int) -> tuple[torch.Tensor, torch.Tensor]:
    """Candidates (M, K, 3, 8) of groups ``owner`` (M,), each to draw its ``drawn``
    (M, N, N, N): the groups where one does, and the first such candidate of each."""
    same = _draws_as(cand, drawn, size=size)
    first = first_best(same.float(), owner, torch.zeros(groups, device=cand.device))
    won = (first < len(cand)).nonzero(as_tuple=True)[0]
    return won, first[won]


def _keep_first_same(blocks: torch.Tensor, cand: torch.Tensor, owner: torch.Tensor, drawn, *,
                     size: int) -> torch.Tensor:
    """``blocks`` (B, K, 3, 8) with each program that has a candidate (of ``cand``
    (M, K, 3, 8), of programs ``owner`` (M,)) drawing what it draws (``drawn``, or
    executed when None) rewritten as the first such: a settling step's last act."""
    if drawn is None:
        from img2prog.executor.symbolic import execute

        drawn = execute(blocks, size=size)
    won, pick = _first_same(cand, owner, drawn[owner], len(blocks), size=size)
    out = blocks.clone()
    out[won] = cand[pick]
    return out


def _until_none_same(blocks: torch.Tensor, propose, *, size: int, drawn, rounds: int) -> torch.Tensor:
    """Settling's loop: ``propose(sub)`` gives candidates ``(cand (M, K, 3, 8), owner (M,))``
    for the programs ``sub`` (or None); each program takes its first candidate that draws
    the same, and those that changed go again, up to ``rounds`` times.  (B, K, 3, 8) -> same."""
    from img2prog.executor.symbolic import execute

    blocks = blocks.clone()
    drawn = execute(blocks, size=size) if drawn is None else drawn
    todo = torch.arange(len(blocks), device=blocks.device)
    for _ in range(rounds):
        got = propose(blocks[todo])
        if got is None:
            break
        cand, own = got
        won, pick = _first_same(cand, own, drawn[todo[own]], len(todo), size=size)
        if not len(won):
            break
        blocks[todo[won]] = cand[pick]
        todo = todo[won]
    return blocks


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


def _swaps(tok: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """(B, R) statement IDs -> (S, 2) (shape, row) of discs and their squares, and (S,)
    the ID change to the partner."""
    table = torch.zeros(C.VOCAB_SIZE, dtype=torch.long, device=tok.device)
    for disc, square in C.SQUARE_OF_DISC.items():
        table[disc], table[square] = square - disc, disc - square
    delta = table[tok.clamp(0, C.VOCAB_SIZE - 1)]
    where = (delta != 0).nonzero()
    return where, delta[where[:, 0], where[:, 1]]


def _stacked(rows: torch.Tensor) -> torch.Tensor:
    """(B, R, 8) rows -> (B, R, R) bool: part i stands on part j (``h_i = h_j + t_j``)."""
    ext = _id_mask(rows[..., 0], C.VERTICAL_EXTENTS)
    h, t = rows[..., 1], rows[..., 4]
    on = ext[:, :, None] & ext[:, None, :] & (h[:, :, None] == (h + t)[:, None, :])
    return on & ~torch.eye(rows.shape[1], dtype=torch.bool, device=rows.device)


def _loop_pairs(blocks: torch.Tensor) -> list[tuple[int, torch.Tensor, torch.Tensor, torch.Tensor]]:
    """Translation loops over a corner-anchored part that step along a1 or a2:
    ``(axis slot, shape, loop row, body row)`` index lists per axis (rows of the
    flattened K * 3)."""
    B, K = blocks.shape[:2]
    tok = blocks[..., 0]
    t0, t1 = tok[:, :, 0] == C.ID_TRANSLATE, tok[:, :, 1] == C.ID_TRANSLATE
    pstep = 1 + t1.long()
    ptok = tok.gather(2, pstep[..., None])[..., 0]
    kk = torch.arange(K, device=blocks.device)[None, :] * C.NUM_STEPS
    out = []
    for slot, ids in ((1, C.START_FACES_A1), (2, C.START_FACES_A2)):
        for step in (0, 1):
            ok = t0 & (t1 if step else True) & _id_mask(ptok, ids) & (blocks[:, :, step, 2 + slot] != 0)
            b, k = ok.nonzero(as_tuple=True)
            out.append((slot, b, kk[0, k] + step, kk[0, k] + pstep[b, k]))
    return out


def _first_copies(blocks: torch.Tensor) -> list[tuple[int, torch.Tensor, torch.Tensor, torch.Tensor]]:
    """Translation loops (outer or inner) and the part they repeat, for each axis the
    loop steps along: ``(axis, shape, loop row, body row)`` index lists (rows of the
    flattened K * 3)."""
    B, K = blocks.shape[:2]
    tok = blocks[..., 0]
    t0, t1 = tok[:, :, 0] == C.ID_TRANSLATE, tok[:, :, 1] == C.ID_TRANSLATE
    loops = (C.ID_TRANSLATE, C.ID_ROTATE)
    nested = _id_mask(tok[:, :, 0], loops) & _id_mask(tok[:, :, 1], loops)
    body = 1 + nested.long()  # the Draw's step
    kk = torch.arange(K, device=blocks.device)[None, :] * C.NUM_STEPS
    out = []
    for step, loop in ((0, t0), (1, t1 & nested)):
        for axis in range(3):
            b, k = (loop & (blocks[:, :, step, 2 + axis] != 0)).nonzero(as_tuple=True)
            out.append((axis, b, kk[0, k] + step, kk[0, k] + body[b, k]))
    return out


def first_best(score: torch.Tensor, group: torch.Tensor, current: torch.Tensor, *,
               eps: float = 1e-7) -> torch.Tensor:
    """Per group, the first candidate of the best score, where that score beats the
    group's ``current`` one by more than ``eps``.

    Args:
        score: (M,) candidate scores.
        group: (M,) int64 the group (shape) of each candidate.
        current: (G,) the groups' scores so far.

    Returns:
        (G,) int64 candidate index, M for the groups no candidate improves.
    """
    best = current.clone().scatter_reduce(0, group, score.to(current.dtype), "amax")
    hit = (score >= best[group]) & (best[group] > current[group] + eps)
    idx = torch.arange(len(score), device=score.device)
    return torch.full_like(current, len(score), dtype=torch.long).scatter_reduce(0, group[hit], idx[hit], "amin")


def _bits(grids: torch.Tensor, *, packed: bool = False) -> torch.Tensor:
    """(B, N, N, N) bool grids (or, with ``packed``, their (B, N, N, ceil(N / 8)) uint8
    bits from ``execute(..., packed=True)``) -> (B, W) words of the bits: ``&`` and
    ``|`` on them are those of the grids, on 64 voxels at a time; count with
    :func:`img2prog.metrics.shape.count_bits`."""
    from img2prog.executor.symbolic import _pack

    x = (grids if packed else _pack(grids, torch.uint8)).flatten(1).contiguous()
    if x.shape[1] % 8:
        return x
    # an empty batch may keep the odd storage offset of _pack's byte slice: no view
    return x.view(torch.int64) if len(x) else x.new_zeros(0, x.shape[1] // 8, dtype=torch.int64)


def _dilate(mask: torch.Tensor, r: int) -> torch.Tensor:
    """(B, N, N, N) bool -> the voxels within ``r`` steps along each axis (a cube of
    side 2r + 1) of a true one; shifted ORs (40x faster than max_pool3d on CPU, measured
    at 64 x 32^3)."""
    out = mask.clone()
    for axis in (1, 2, 3):
        src = out.clone()
        for d in range(1, r + 1):
            out.narrow(axis, d, out.shape[axis] - d).logical_or_(src.narrow(axis, 0, out.shape[axis] - d))
            out.narrow(axis, 0, out.shape[axis] - d).logical_or_(src.narrow(axis, d, out.shape[axis] - d))
    return out


def _without(x: torch.Tensor, b: torch.Tensor, k: torch.Tensor) -> torch.Tensor:
    """Rows ``b`` of ``x`` (B, K, ...) with entry ``k`` of dim 1 removed, the later ones
    moved up and a zero entry appended: (len(b), K, ...)."""
    K = x.shape[1]
    src = torch.arange(K, device=x.device).expand(len(b), K)
    src = src + (src >= k[:, None]).long()  # entry j of the result is entry src[j] of the row
    return torch.cat([x, torch.zeros_like(x[:, :1])], 1)[b[:, None], src.clamp(max=K)]


def _drops(blocks: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Every program of ``blocks`` (B, K, 3, 8) with one non-vacant block removed (the
    blocks after it move up).  Returns the programs (D, K, 3, 8) and their shape indices (D,)."""
    b, k = (blocks[:, :, 0, 0] != C.ID_VACANT).nonzero(as_tuple=True)
    return _without(blocks, b, k), b


@torch.no_grad()
def drop_hidden_blocks(blocks: torch.Tensor, *, size: int = C.GRID_SIZE) -> torch.Tensor:
    """Remove the blocks whose parts are all hidden by others (the drawing unchanged):
    a generator that has not stopped adds such blocks; no template writes one.

    Args:
        blocks: (B, K, 3, 8) int64 programs.

    Returns:
        (B, K, 3, 8) int64.
    """
    from img2prog.executor.symbolic import execute

    B, K = blocks.shape[:2]
    blocks = blocks.clone()
    if not B:
        return blocks
    # Block k can go exactly when no voxel is drawn by k alone: the blocks drawn one
    # by one, bit-packed, each against the OR of the others.
    live = blocks[:, :, 0, 0] != C.ID_VACANT
    if not bool(live.any()):
        return blocks
    words = _bits(execute(blocks[live].unsqueeze(1), size=size, packed=True), packed=True)
    each = words.new_zeros(B, K, words.shape[1])
    each[live] = words
    for _ in range(K):
        alone = (each & ~_rest_bits(each)).ne(0).any(2)
        hidden = ~alone & (blocks[:, :, 0, 0] != C.ID_VACANT)
        b = hidden.any(1).nonzero(as_tuple=True)[0]
        if not len(b):
            break
        k = hidden[b].long().argmax(1)  # the first hidden block
        blocks[b], each[b] = _without(blocks, b, k), _without(each, b, k)
    return blocks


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


def _rest_bits(each: torch.Tensor) -> torch.Tensor:
    """(B, K, W) packed drawings of each block -> (B, K, W): the OR of every block but k."""
    K = each.shape[1]
    before, after = torch.zeros_like(each), torch.zeros_like(each)  # OR of the blocks before / after k
    for j in range(1, K):
        before[:, j] = before[:, j - 1] | each[:, j - 1]
        after[:, K - 1 - j] = after[:, K - j] | each[:, K - j]
    return before | after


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


def _iou_over_rest(occ: torch.Tensor, target: torch.Tensor, rest: torch.Tensor, which: torch.Tensor) -> torch.Tensor:
    """IoU with ``target`` (N, N, N) bool of each edited block's drawing ``occ`` (M, W)
    (bit-packed words, :func:`_bits`) drawn over the rest of its program,
    ``rest[which]`` ((R, N, N, N) bool; ``which`` (M,) int64) -> (M,)."""
    from img2prog.metrics.shape import count_bits, count_true

    tw, rw = _bits(target[None]), _bits(rest)
    base_i, base_u = count_true(rest & target).float(), count_true(rest | target).float()
    gain = count_bits(occ & (tw & ~rw)[which]).float()
    extra = count_bits(occ & ~(tw | rw)[which]).float()
    return (base_i[which] + gain) / (base_u[which] + extra).clamp(min=1)


def _near_misses(target: torch.Tensor, blocks: torch.Tensor, least: float) -> tuple[torch.Tensor, torch.Tensor]:
    """The refits' selection: (B,) IoU of programs ``blocks`` with ``target`` (B, N, N, N)
    bool, and (B, N, N, N) their wrong voxels in the shapes drawn with an IoU in
    [``least``, 1) (none elsewhere)."""
    from img2prog.executor.symbolic import execute
    from img2prog.metrics.shape import count_true

    drawn = execute(blocks, size=target.shape[-1])
    cur = count_true(drawn & target) / count_true(drawn | target).clamp(min=1)
    return cur, (drawn ^ target) & ((cur < 1) & (cur >= least))[:, None, None, None]


def _back_grid(device) -> torch.Tensor:
    """(G, 4) the :func:`refit_backs` edits ``(dh, dt, tilt, ds)``: bottom face moved by
    dh (the parts under it following), top face by dt, the tilt set, the a1 start
    moved by ds."""
    r = C.BACK_REFIT
    axes = [torch.arange(-r[0], r[0] + 1), torch.arange(-r[1], r[1] + 1), torch.arange(0, r[2] + 1),
            torch.arange(-r[3], r[3] + 1)]
    return torch.cartesian_prod(*axes).to(device)


@torch.no_grad()
def refit_backs(target: torch.Tensor, blocks: torch.Tensor) -> torch.Tensor:
    """Refit the tilted backs of programs not drawing their target exactly.

    A tilted back's layers shift by ``round(tilt * k / t)``: its tilt, height and
    bottom face have to change together (and the back support under it with the
    bottom face), which one-voxel edits cannot do without passing through worse
    drawings.  For every plain Back statement of such a shape, every edit of a small
    grid (``C.BACK_REFIT``: bottom and top face, tilt, a1 start) is scored at once,
    the back drawn alone over the rest of the program; the best is kept when it
    raises the IoU with the target.

    Args:
        target: (B, N, N, N) bool.
        blocks: (B, K, 3, 8) int64 programs.

    Returns:
        (B, K, 3, 8) int64.
    """
    from img2prog.executor.symbolic import execute
    from img2prog.metrics.shape import count_true

    N, K = target.shape[-1], blocks.shape[1]
    target = target.bool()
    blocks = blocks.clone()
    # plain backs only: a loop's copies would move together
    backs = (blocks[:, :, 0, 0] == C.ID_BACK) & (blocks[:, :, 1, 0] == C.ID_VACANT)
    if not bool(backs.any()):
        return blocks
    drawn = execute(blocks, size=N)
    cur = count_true(drawn & target) / count_true(drawn | target).clamp(min=1)
    grid = _back_grid(blocks.device)
    dh, dt, tilt, ds = grid.unbind(1)
    dhs = torch.arange(-C.BACK_REFIT[0], C.BACK_REFIT[0] + 1, device=blocks.device)
    # only backs next to a wrong voxel: a back drawn right is not what is wrong
    wrong = (drawn ^ target) & (cur < 1)[:, None, None, None]
    b, k = (backs & wrong.flatten(1).any(1)[:, None]).nonzero(as_tuple=True)
    if not len(b):
        return blocks
    near = _dilate(wrong[b], C.POLISH_REACH)
    alone = execute(blocks[b, k][:, None], size=N)
    keep = (alone & near).flatten(1).any(1)
    for b, k in zip(b[keep].tolist(), k[keep].tolist()):
        rows = blocks[b].view(-1, C.ROW_WIDTH)
        i = k * C.NUM_STEPS
        under = _stacked(rows[None])[0, i].nonzero(as_tuple=True)[0]  # parts the back stands on
        # the rest of the program, once per bottom-face move (the parts under follow it)
        rest = rows[None].repeat(len(dhs), 1, 1)
        rest[:, i] = 0
        rest[:, under, 4] += dhs[:, None]
        rest_drawn = execute(rest.view(-1, K, C.NUM_STEPS, C.ROW_WIDTH), size=N)
        back = rows[i].repeat(len(grid), 1)
        back[:, 1] += dh
        back[:, 4] += dt - dh
        back[:, 7] = tilt
        back[:, 2] += ds
        back[:, 1:] = back[:, 1:].clamp(C.ARG_MIN, C.ARG_MAX)
        occ = _bits(execute(torch.nn.functional.pad(back[:, None, None], (0, 0, 0, C.NUM_STEPS - 1)), size=N,
                            packed=True), packed=True)
        r = dh + C.BACK_REFIT[0]  # which rest each edit draws over
        score = _iou_over_rest(occ, target[b], rest_drawn, r)
        score = torch.where(back[:, 4] >= 1, score, -1.0)
        best = int(score.argmax())
        if float(score[best]) > float(cur[b]) + 1e-7:
            new = rest[r[best]].clone()
            new[i] = back[best]
            blocks[b] = new.view(K, C.NUM_STEPS, C.ROW_WIDTH)
            cur[b] = score[best]
    return blocks


@torch.no_grad()
def refit_lines(target: torch.Tensor, blocks: torch.Tensor) -> torch.Tensor:
    """Refit the segments (Line statements, alone or in loops: a star's spokes) of
    programs not drawing their target exactly.

    A segment's voxels change little by little as an end point moves, and a spoke
    several voxels off has to move along two axes at once: one-voxel edits stall.  For
    every segment of such a shape next to a wrong voxel, every move of its second end
    point within ``C.LINE_REFIT[0]`` voxels along each axis is scored at once, its block
    drawn alone over the rest of the program, then every move of its first end point
    within ``C.LINE_REFIT[1]``, then of both at once within that (a spoke a voxel off
    at both ends, where neither move alone raises the IoU: held-out chair 1547 of
    stream 38000003, budget pair), ``C.LINE_REFIT[2]`` times; the best is kept when it
    raises the IoU with the target.  Only shapes drawn with an IoU of at least
    ``C.LINE_REFIT_MIN_IOU`` are refitted.

    Args:
        target: (B, N, N, N) bool.
        blocks: (B, K, 3, 8) int64 programs.

    Returns:
        (B, K, 3, 8) int64.
    """
    from itertools import product

    from img2prog.executor.symbolic import execute

    N = target.shape[-1]
    target = target.bool()
    blocks = blocks.clone()
    lines = blocks[..., 0] == C.ID_LINE  # (B, K, 3)
    if not bool(lines.any()):
        return blocks
    cur, wrong = _near_misses(target, blocks, C.LINE_REFIT_MIN_IOU)
    b, k, st = (lines & wrong.flatten(1).any(1)[:, None, None]).nonzero(as_tuple=True)
    if not len(b):
        return blocks
    near = _dilate(wrong[b], C.POLISH_REACH)
    keep = (execute(blocks[b, k][:, None], size=N) & near).flatten(1).any(1)
    grids = [(cols, torch.tensor(list(product(range(-w, w + 1), repeat=len(cols))), device=blocks.device))
             for cols, w in (((4, 5, 6), C.LINE_REFIT[0]), ((1, 2, 3), C.LINE_REFIT[1]),
                             ((1, 2, 3, 4, 5, 6), C.LINE_REFIT[1]))]
    for b, k, st in zip(b[keep].tolist(), k[keep].tolist(), st[keep].tolist()):
        rest = blocks[b].clone()
        rest[k] = 0
        rd = execute(rest[None], size=N)
        for _ in range(C.LINE_REFIT[2]):
            for cols, offs in grids:
                cand = blocks[b, k][None].repeat(len(offs), 1, 1)
                cand[:, st, list(cols)] = (cand[:, st, list(cols)] + offs).clamp(C.ARG_MIN, C.ARG_MAX)
                occ = _bits(execute(cand[:, None], size=N, packed=True), packed=True)
                score = _iou_over_rest(occ, target[b], rd, torch.zeros(len(occ), dtype=torch.long, device=occ.device))
                best = int(score.argmax())
                if float(score[best]) > float(cur[b]) + 1e-7:
                    blocks[b, k] = cand[best]
                    cur[b] = score[best]
    return blocks


def _loop_grid(device) -> torch.Tensor:
    """(G, 4) the :func:`refit_loops` wraps ``(n, axis, d, last)``: n copies stepping d
    voxels along axis 0-2, the part as the first copy (``last`` 0) or the last (1)."""
    out = [(n, a, d, last) for n in range(2, C.LOOP_REFIT[0] + 1) for a in range(3)
           for d in range(1, C.LOOP_REFIT[1] // (n - 1) + 1) for last in (0, 1)]
    return torch.tensor(out, dtype=torch.long, device=device)


@torch.no_grad()
def missed_parts(target: torch.Tensor, blocks: torch.Tensor, *, ids=C.MISSED_PART_IDS,
                 most: int = C.MISSED_MAX_VOXELS) -> tuple[torch.Tensor, torch.Tensor]:
    """Programs that add one block for a part ``blocks`` miss: each connected group of
    the target's voxels the program does not draw (of at most ``most`` voxels in all)
    as the box around it, alone, two equal boxes apart along one axis as a ``T(2)``
    loop, and four as a 2 x 2 grid of loops, each box written as each corner-anchored
    part of ``ids`` (a pair of chair beams of one voxel, which the network leaves out).
    Only programs with room for a block and no voxel drawn outside the target.
    (B, N, N, N) bool, (B, K, 3, 8) -> (M, K, 3, 8) candidates and (M,) their shapes."""
    from itertools import combinations

    import numpy as np
    from scipy import ndimage

    from img2prog.executor.symbolic import execute

    dev, N = blocks.device, target.shape[-1]
    unit = C.GRID_SIZE // N  # reference units per voxel
    drawn = execute(blocks, size=N)
    missing = target & ~drawn
    count = missing.flatten(1).sum(1)
    room = (blocks[:, :, 0, 0] == C.ID_VACANT).any(1)
    ok = room & (count > 0) & (count <= most) & ~(drawn & ~target).flatten(1).any(1)
    free = (blocks[:, :, 0, 0] != C.ID_VACANT).sum(1)  # the first vacant block
    cands, owner = [], []
    for b in ok.nonzero(as_tuple=True)[0].tolist():
        lab, n = ndimage.label(missing[b].cpu().numpy())
        boxes = [(np.array([s.start for s in sl]), np.array([s.stop for s in sl]))
                 for sl in ndimage.find_objects(lab)[:n]]
        loops = [((i,), []) for i in range(n)]  # (first box, [(count, offset)])
        for i, j in combinations(range(n), 2):
            (lo, hi), (lo2, hi2) = boxes[i], boxes[j]
            d = lo2 - lo
            if (hi - lo == hi2 - lo2).all() and (d != 0).sum() == 1:
                loops.append(((i, j), [(2, d)]))
        pairs = [x for x in loops if len(x[0]) == 2]
        for (p, (_, d)), (q, (_, e)) in combinations([(x[0], x[1][0]) for x in pairs], 2):
            if (d == e).all() and boxes[q[0]][0].tolist() != boxes[p[0]][0].tolist():
                u = boxes[q[0]][0] - boxes[p[0]][0]
                if (u != 0).sum() == 1 and (u != d).any():
                    loops.append(((p[0], p[1], q[0], q[1]), sorted([(2, d), (2, u)], key=lambda t: tuple(t[1]),
                                                                     reverse=True)))
        for members, steps in loops:
            lo = min((boxes[m][0] for m in members), key=tuple)
            hi = lo + boxes[members[0]][1] - boxes[members[0]][0]
            for pid in ids:
                blk = torch.zeros(C.NUM_STEPS, C.ROW_WIDTH, dtype=torch.long)
                for s, (times, off) in enumerate(steps):
                    blk[s, :5] = torch.tensor([C.ID_TRANSLATE, times, *(off * unit).tolist()])
                blk[len(steps)] = torch.tensor([pid, *(lo * unit - C.GRID_SIZE // 2).tolist(),
                                                *((hi - lo) * unit).tolist(), 0])
                cand = blocks[b].clone()
                cand[free[b]] = blk.to(dev)
                cands.append(cand)
                owner.append(b)
    if not cands:
        return blocks.new_zeros(0, *blocks.shape[1:]), torch.zeros(0, dtype=torch.long, device=dev)
    return torch.stack(cands), torch.tensor(owner, dtype=torch.long, device=dev)


def spoke_merges(blocks: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """A star base's spokes written as two rotation loops of fewer copies, or as a loop
    and a lone spoke beside it: for every spoke (a segment alone or in a rotation loop)
    of programs (B, K, 3, 8), the program with every spoke starting within
    ``C.SPOKE_REFIT_REACH`` voxels of its start dropped and one rotation loop of it put
    in their place, ``C.SPOKE_REFIT_COPIES`` copies.  Returns (M, K, 3, 8) and their
    shape indices (M,)."""
    B, K = blocks.shape[:2]
    dev = blocks.device
    tok = blocks[:, :, 0, 0]
    looped = (tok == C.ID_ROTATE) & (blocks[:, :, 1, 0] == C.ID_LINE)
    spoke = looped | ((tok == C.ID_LINE) & (blocks[:, :, 1, 0] == C.ID_VACANT))
    row = torch.where(looped[..., None], blocks[:, :, 1], blocks[:, :, 0])  # (B, K, 8) each block's segment
    b, j = spoke.nonzero(as_tuple=True)
    if not len(b):
        return blocks[:0], b
    start = row[..., 1:4]
    near = ((start[b] - start[b, j][:, None]).abs() <= C.SPOKE_REFIT_REACH).all(-1) & spoke[b]  # (S, K) dropped
    copies = torch.tensor(C.SPOKE_REFIT_COPIES, device=dev)
    n = len(copies)
    keep = ~near.repeat_interleave(n, 0)
    # the kept blocks first, in order, then the new loop, then vacant blocks
    order = torch.sort((~keep).long(), dim=1, stable=True).indices
    src = blocks[b].repeat_interleave(n, 0)
    cand = src.gather(1, order[..., None, None].expand_as(src)) * keep.gather(1, order)[..., None, None]
    at = keep.sum(1)
    ok = at < K  # room for the loop
    loop = torch.zeros(len(cand), C.NUM_STEPS, C.ROW_WIDTH, dtype=blocks.dtype, device=dev)
    loop[:, 0, 0], loop[:, 0, 1], loop[:, 0, 2] = C.ID_ROTATE, copies.repeat(len(b)), 1
    loop[:, 1] = row[b, j].repeat_interleave(n, 0)
    m = torch.arange(len(cand), device=dev)[ok]
    cand[m, at[ok]] = loop[ok]
    return cand[ok], b.repeat_interleave(n)[ok]


def _keep_best(target: torch.Tensor, blocks: torch.Tensor, cand: torch.Tensor, owner: torch.Tensor,
               cur: torch.Tensor) -> torch.Tensor:
    """A refit's last act: ``blocks`` (B, K, 3, 8), each shape taking the first of its
    candidates (``cand`` (M, K, 3, 8) of shapes ``owner`` (M,)) of best IoU with its
    ``target`` (B, N, N, N) bool where that beats its IoU so far, ``cur`` (B,)."""
    from img2prog.executor.symbolic import execute
    from img2prog.metrics.shape import count_true

    occ, t = execute(cand, size=target.shape[-1]), target[owner]
    score = count_true(occ & t) / count_true(occ | t).clamp(min=1)
    best = first_best(score, owner, cur)
    won = (best < len(cand)).nonzero(as_tuple=True)[0]
    out = blocks.clone()
    out[won] = cand[best[won]]
    return out


def spoke_turns(blocks: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """A star written from another of its spokes: for every rotation loop of a segment
    in programs (B, K, 3, 8), the program with the segment's second end point turned
    about its first as the loop turns copy q (q = 1 .. period - 1).  The copies are
    rounded, so a star drawn from its second spoke is not the star drawn from its first,
    and no one-voxel move of the end point gets from one to the other.  Returns
    (M, K, 3, 8) and their shape indices (M,)."""
    from img2prog.executor.symbolic import turn

    looped = (blocks[:, :, 0, 0] == C.ID_ROTATE) & (blocks[:, :, 1, 0] == C.ID_LINE)
    b, j = looped.nonzero(as_tuple=True)
    if not len(b):
        return blocks[:0], b
    period = blocks[b, j, 0, 1].clamp(3, 6)
    q = torch.arange(1, 6, device=blocks.device)
    b, j, q = b.repeat_interleave(len(q)), j.repeat_interleave(len(q)), q.repeat(len(period))
    keep = q < period.repeat_interleave(5)
    b, j, q = b[keep], j[keep], q[keep]
    cos, sin = turn(blocks[b, j, 0, 1].clamp(3, 6), q)
    seg = blocks[b, j, 1]
    dy, dz = (seg[:, 5] - seg[:, 2]).double(), (seg[:, 6] - seg[:, 3]).double()
    cand = blocks[b].clone()
    n = torch.arange(len(b), device=blocks.device)
    cand[n, j, 1, 5] = (seg[:, 2] + torch.round(dy * cos - dz * sin).long()).clamp(C.ARG_MIN, C.ARG_MAX)
    cand[n, j, 1, 6] = (seg[:, 3] + torch.round(dy * sin + dz * cos).long()).clamp(C.ARG_MIN, C.ARG_MAX)
    return cand, b


@torch.no_grad()
def refit_spokes(target: torch.Tensor, blocks: torch.Tensor) -> torch.Tensor:
    """Refit the stars of programs not drawing their target exactly (drawn with an IoU
    of at least ``C.LINE_REFIT_MIN_IOU``): every :func:`spoke_merges` and
    :func:`spoke_turns` rewrite scored, the best kept where it raises the IoU (a star of
    six spokes written as loops of two and three, or from its second spoke: no edit of
    one loop's count or spoke reaches it).
    (B, N, N, N) bool, (B, K, 3, 8) -> (B, K, 3, 8)."""
    blocks = blocks.clone()
    cur, _ = _near_misses(target, blocks, C.LINE_REFIT_MIN_IOU)
    live = ((cur < 1) & (cur >= C.LINE_REFIT_MIN_IOU)).nonzero(as_tuple=True)[0]
    if not len(live):
        return blocks
    (cand, own), (turned, by) = spoke_merges(blocks[live]), spoke_turns(blocks[live])
    cand, own = torch.cat([cand, turned]), torch.cat([own, by])
    if not len(cand):
        return blocks
    return _keep_best(target, blocks, cand, live[own], cur)


@torch.no_grad()
def add_missed_stars(target: torch.Tensor, blocks: torch.Tensor) -> torch.Tensor:
    """Add the star a program misses under its seat column: a rotation loop of
    ``C.SPOKE_REFIT_COPIES`` copies of one segment from the column's axis, for programs
    with no rotation loop, room for a block and voxels of their target missing; the
    segment starts on the axis at the bottom face of a support or base or the top layer
    of the missing voxels and ends at one of the ``C.MISSED_STAR_ENDS`` missing voxels of the bottom layer farthest
    from the axis.  The best is kept where it raises the IoU; :func:`refit_lines` then
    refits its spoke.  (A star of three thin spokes under a support: two or three
    connected groups of missing voxels, which :func:`missed_parts` boxes do not draw.)
    (B, N, N, N) bool, (B, K, 3, 8) -> (B, K, 3, 8)."""
    from img2prog.executor.symbolic import execute

    N = target.shape[-1]
    unit, half = C.GRID_SIZE // N, C.GRID_SIZE // 2
    target = target.bool()
    blocks = blocks.clone()
    tok = blocks[:, :, 0, 0]
    column = _id_mask(tok, {*C.BASE_OF_SUPPORT, *C.BASE_OF_SUPPORT.values()})  # supports and bases
    cur, _ = _near_misses(target, blocks, C.LINE_REFIT_MIN_IOU)
    ok = ((cur < 1) & (cur >= C.LINE_REFIT_MIN_IOU) & (tok == C.ID_VACANT).any(1) & column.any(1)
          & ~(tok == C.ID_ROTATE).any(1))
    live = ok.nonzero(as_tuple=True)[0]
    if not len(live):
        return blocks
    missing = target[live] & ~execute(blocks[live], size=N)
    cands, owner = [], []
    copies = torch.tensor(C.SPOKE_REFIT_COPIES, device=blocks.device)
    for n, b in enumerate(live.tolist()):
        where = missing[n].nonzero()  # (V, 3) voxel indices
        if not len(where):
            continue
        axis = blocks[b, int(column[b].long().argmax()), 0, 2:4]
        ref = where * unit - half  # reference units
        low = ref[:, 0] == ref[:, 0].min()
        far = ((ref[low, 1:] - axis) ** 2).sum(1)
        ends = ref[low][far.argsort(descending=True)[:C.MISSED_STAR_ENDS]]
        free = int((blocks[b, :, 0, 0] != C.ID_VACANT).sum())
        bottoms = blocks[b, column[b], 0, 1].tolist()
        for s0 in sorted({int(ref[:, 0].max()), *bottoms}):
            for e in ends.tolist():
                loop = torch.zeros(len(copies), C.NUM_STEPS, C.ROW_WIDTH, dtype=blocks.dtype, device=blocks.device)
                loop[:, 0, 0], loop[:, 0, 1], loop[:, 0, 2] = C.ID_ROTATE, copies, 1
                loop[:, 1] = torch.tensor([C.ID_LINE, s0, *axis.tolist(), *e, 1], device=blocks.device)
                cand = blocks[b].repeat(len(copies), 1, 1, 1)
                cand[:, free] = loop
                cands.append(cand)
                owner += [b] * len(copies)
    if not cands:
        return blocks
    return _keep_best(target, blocks, torch.cat(cands), torch.tensor(owner, device=blocks.device), cur)


_COLUMN_KINDS = {  # a centred cross-section's kind -> (top, support, base) ID; 0: no such part
    0: (C.ID_TOP_SQUARE, C.ID_SUPPORT_CUBOID, C.ID_BASE_SQUARE),
    1: (C.ID_TOP_CIRCLE, C.ID_SUPPORT_CYLINDER, C.ID_BASE_CIRCLE),
    2: (C.ID_TOP_RECTANGLE, 0, 0),
}
_COLUMN_IDS = frozenset(i for ids in _COLUMN_KINDS.values() for i in ids if i)
_COLUMN_TABLE = torch.tensor(list(_COLUMN_KINDS.values()))  # (kind, role) -> ID
_COLUMN_ROLE = torch.zeros(C.VOCAB_SIZE, dtype=torch.long)  # ID -> its role, and its kind
_COLUMN_KIND = torch.zeros(C.VOCAB_SIZE, dtype=torch.long)
for _kind, _ids in _COLUMN_KINDS.items():
    for _role, _i in enumerate(_ids):
        if _i:
            _COLUMN_ROLE[_i], _COLUMN_KIND[_i] = _role, _kind


@functools.lru_cache(maxsize=64)
def _cross_sections(N: int, c1: int, c2: int, device) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Every centred cross-section a column part draws about (c1, c2): (S, 3) int64
    ``(kind, r1, r2)`` (kind 0 square, 1 disc, 2 rectangle of radii r1 != r2), (S, N, N)
    bool its one-layer drawing, as the executor draws it, and (S,) its voxel count
    (kept: a search asks for the same few axes again and again)."""
    from img2prog.executor.symbolic import execute

    r = range(1, C.GRID_SIZE // 2 + 1)
    kinds = torch.tensor([(0, a, 0) for a in r] + [(1, a, 0) for a in r] + [(2, a, b) for a in r for b in r if a != b],
                         dtype=torch.long, device=device)
    rows = torch.zeros(len(kinds), 1, C.NUM_STEPS, C.ROW_WIDTH, dtype=torch.long, device=device)
    top = torch.tensor([ids[0] for ids in _COLUMN_KINDS.values()], device=device)
    rows[:, 0, 0, 0] = top[kinds[:, 0]]
    rows[:, 0, 0, 1:5] = torch.tensor([-C.GRID_SIZE // 2, c1, c2, C.GRID_SIZE // N], device=device)
    rows[:, 0, 0, 5:7] = kinds[:, 1:]
    masks = execute(rows, size=N)[:, 0]
    return kinds, masks, masks.flatten(1).sum(1)


def _column_parts(err: torch.Tensor, kinds: torch.Tensor, size: torch.Tensor, lo: int,
                  floor: int) -> list[tuple[int, int, int, int]]:
    """Layers ``lo``, lo + 1, ... of a column, with the (L, S + 1) wrong voxels of each
    cross-section drawn in each (the last: none), as parts: runs of layers from the top
    down, each as long as one cross-section is among the best of every layer of it; a
    run that none fits draws nothing, the first that draws is the top, one ending on the
    ``floor`` layer the base, the others supports, each the largest (``size``, (S,))
    of its best cross-sections its part can be, else the one its part can be with the
    fewest wrong voxels over the run (a support a rectangle would fit better).  Returns
    ``(ID, first layer, last layer, cross-section index)`` per part."""
    feasible = err == err.amin(1, keepdim=True)
    runs, i = [], feasible.shape[0] - 1
    while i >= 0:
        fit, j = feasible[i].clone(), i
        while j > 0 and bool((fit & feasible[j - 1]).any()):
            j -= 1
            fit &= feasible[j]
        runs.append((j, i, fit))
        i = j - 1
    parts = []
    for j, i, fit in runs:
        if bool(fit[-1]):
            continue
        role = 0 if not parts else (2 if lo + j == floor else 1)
        ids = torch.tensor([_COLUMN_KINDS[int(k)][role] for k in range(3)], device=kinds.device)
        part = ids[kinds[:, 0]]
        ok = fit[:-1] & (part > 0)
        if bool(ok.any()):
            s = int(torch.where(ok, size, -1).argmax())
        else:
            s = int(torch.where(part > 0, err[j:i + 1, :-1].sum(0), err.new_tensor(2 ** 62)).argmin())
        parts.append((int(part[s]), lo + j, lo + i, s))
    return parts


@torch.no_grad()
def refit_columns(target: torch.Tensor, blocks: torch.Tensor) -> torch.Tensor:
    """Refit the seat, supports and base (the column of parts drawn alone, centred on
    one a0 axis) of programs not drawing their target exactly, layer by layer.

    A network merges a thin support and the base under it, or a seat, its support and
    a base, into one part where they differ by a voxel of radius: no face move splits a
    part.  For each such shape (drawn with an IoU of at least ``C.COLUMN_REFIT_MIN_IOU``)
    the column's parts, and boxes drawn alone centred on its axis, are taken out; each
    layer from ``C.COLUMN_REFIT_REACH`` voxels under them to as far above gets the
    centred squares, discs and rectangles that, over the rest of the program, draw it
    with the fewest wrong voxels (:func:`_column_parts`); the program with the parts so
    found is kept where it raises the IoU.
    (B, N, N, N) bool, (B, K, 3, 8) -> (B, K, 3, 8)."""
    from img2prog.executor.symbolic import execute, row_bounds

    N, K = target.shape[-1], blocks.shape[1]
    unit, half = C.GRID_SIZE // N, C.GRID_SIZE // 2
    target = target.bool()
    blocks = blocks.clone()
    cur, _ = _near_misses(target, blocks, C.COLUMN_REFIT_MIN_IOU)
    ids, alone = blocks[:, :, 0, 0], blocks[:, :, 1, 0] == C.ID_VACANT
    core = alone & _id_mask(ids, _COLUMN_IDS)
    live = (((cur < 1) & (cur >= C.COLUMN_REFIT_MIN_IOU)) & core.any(1)).nonzero(as_tuple=True)[0]
    cands, owner = [], []
    for b in live.tolist():
        first = blocks[b, int(core[b].long().argmax()), 0]
        c1, c2 = int(first[2]), int(first[3])
        bounds = row_bounds(blocks[b, :, 0])
        centred = (bounds[:, 1] + bounds[:, 4] == 2 * (c1 + C.CENTER)) & (bounds[:, 2] + bounds[:, 5] == 2 * (c2 + C.CENTER))
        col = alone[b] & centred & (core[b] | _id_mask(ids[b], C.CORNER_CUBOIDS | {C.ID_SIDEBOARD}))
        rest = blocks[b, ~col & (ids[b] != C.ID_VACANT)]
        drawn = execute(rest[None], size=N)[0]
        lo = max(0, int(bounds[col, 0].min()) // unit - C.COLUMN_REFIT_REACH)  # bounds from the grid's corner
        hi = min(N, -(-int(bounds[col, 3].max()) // unit) + C.COLUMN_REFIT_REACH)
        kinds, masks, size = _cross_sections(N, c1, c2, blocks.device)
        t, d = target[b, lo:hi], drawn[lo:hi]  # (L, N, N)
        err = torch.cat([((masks[None] | d[:, None]) ^ t[:, None]).flatten(2).sum(2),
                         (d ^ t).flatten(1).sum(1, keepdim=True)], 1)  # (L, S + 1)
        occupied = target[b].flatten(1).any(1).nonzero(as_tuple=True)[0]
        parts = _column_parts(err, kinds, size, lo, int(occupied[0]))
        if not parts or len(rest) + len(parts) > K:
            continue
        new = torch.zeros(len(parts), C.NUM_STEPS, C.ROW_WIDTH, dtype=blocks.dtype, device=blocks.device)
        for n, (pid, j, i, s) in enumerate(parts):
            new[n, 0, :7] = torch.tensor([pid, j * unit - half, c1, c2, (i - j + 1) * unit, *kinds[s, 1:].tolist()])
        pad = blocks.new_zeros(K - len(rest) - len(parts), C.NUM_STEPS, C.ROW_WIDTH)
        cands.append(torch.cat([rest, new, pad]))
        owner.append(b)
    if not cands:
        return blocks
    return _keep_best(target, blocks, torch.stack(cands), torch.tensor(owner, device=blocks.device), cur)


@torch.no_grad()
def refit_loops(target: torch.Tensor, blocks: torch.Tensor) -> torch.Tensor:
    """Repeat a part the program draws once, where the target has its copies.

    A generator that misses a translation loop draws one copy of the part (a bar
    between two legs, drawn on one side only); no edit of its arguments adds the
    others.  For every part of such a shape drawn alone or in a single translation
    loop, every wrap in a translation loop (``C.LOOP_REFIT``:
    up to 5 copies, steps up to 26 voxels along one axis, the part as the first copy
    or the last) is scored at once, the block drawn alone over the rest of the
    program; the best is kept when it raises the IoU with the target.  Only shapes
    drawn with an IoU of at least ``C.LOOP_REFIT_MIN_IOU`` are refitted.

    Args:
        target: (B, N, N, N) bool.
        blocks: (B, K, 3, 8) int64 programs.

    Returns:
        (B, K, 3, 8) int64.
    """
    from img2prog.executor.symbolic import execute

    N = target.shape[-1]
    target = target.bool()
    blocks = blocks.clone()
    tok = blocks[..., 0]
    loop = (tok == C.ID_TRANSLATE) | (tok == C.ID_ROTATE)
    draw = (tok != C.ID_VACANT) & ~loop
    # a part alone ([P]) or in one translation loop ([T, P]): one statement row is free
    wrap = (draw[..., 0] & (tok[..., 1] == C.ID_VACANT)) | (
        (tok[..., 0] == C.ID_TRANSLATE) & draw[..., 1] & (tok[..., 2] == C.ID_VACANT))
    if not bool(wrap.any()):
        return blocks
    cur, wrong = _near_misses(target, blocks, C.LOOP_REFIT_MIN_IOU)
    # every such part: the copies it misses lie away from it, anywhere along an axis
    b, k = (wrap & wrong.flatten(1).any(1)[:, None]).nonzero(as_tuple=True)
    grid = _loop_grid(blocks.device)
    n, axis, d, last = grid.unbind(1)
    G = len(grid)
    g = torch.arange(G, device=blocks.device)
    for b, k in zip(b.tolist(), k.tolist()):
        blk = blocks[b, k]
        cand = torch.zeros(G, C.NUM_STEPS, C.ROW_WIDTH, dtype=blk.dtype, device=blk.device)
        cand[:, 1:] = blk[None, :-1]  # the new loop first, the block below it
        cand[:, 0, 0], cand[:, 0, 1] = C.ID_TRANSLATE, n
        cand[g, 0, 2 + axis] = d
        # the part as the last copy: its first statement starts (n - 1) * d earlier;
        # every position argument of the part (a segment's two end points) moves
        part = 1 if int(blk[0, 0]) != C.ID_TRANSLATE else 2
        shift = -(n - 1) * d * last
        cand[g, part, 1 + axis] += shift
        if int(cand[0, part, 0]) == C.ID_LINE:
            cand[g, part, 4 + axis] += shift
        cand[..., 1:] = cand[..., 1:].clamp(C.ARG_MIN, C.ARG_MAX)
        rest = blocks[b].clone()
        rest[k] = 0
        occ = _bits(execute(cand[:, None], size=N, packed=True), packed=True)
        score = _iou_over_rest(occ, target[b], execute(rest[None], size=N),
                               torch.zeros(G, dtype=torch.long, device=occ.device))
        # copies apart: copies that touch or overlap draw one larger part, which
        # polishing reaches by its faces and templates write as one
        alone = execute(blk[None, None], size=N)[0]
        span = []
        for a in range(3):
            at = alone.any(dim=tuple(j for j in range(3) if j != a)).nonzero()
            span.append(int(at.max() - at.min() + 1) if len(at) else 0)
        score = torch.where(d * N // C.GRID_SIZE > torch.tensor(span, device=d.device)[axis], score, -1.0)
        best = int(score.argmax())
        if float(score[best]) > float(cur[b]) + 1e-7:
            blocks[b, k] = cand[best]
            cur[b] = score[best]
    return blocks


_SPANNED = frozenset({C.ID_SIDEBOARD, C.ID_HORIZONTAL_BAR, C.ID_VERTICAL_BOARD, C.ID_LOCKER, C.ID_CHAIR_BEAM})
"""The parts :func:`refit_bars_on_beams` may find drawn over a gap."""


@torch.no_grad()
def refit_rear_posts(target: torch.Tensor, blocks: torch.Tensor) -> torch.Tensor:
    """Write a chair's rear posts as rear legs under a back as wide as they stand.

    A generator may read a chair's rear legs and the back above them as a pair of tall
    posts reaching up the back's sides, one voxel thicker than the legs, beside a back
    narrower by the posts (held-out chairs 913 and 4815 of stream 36000003, 3602 of
    34000003, 3500 of 22000003, budget pair); no edit of one part splits a post into a
    leg and a piece of the back.  For a shape drawn with an IoU in
    [``C.LOOP_REFIT_MIN_IOU``, 1), every pair of leg loops (two copies along a2 each)
    from one floor, the second taller and behind the first (along +a1), with a plain
    back starting at the posts' a1: the first pair becomes a 2 x 2 grid whose rear legs
    end at the posts' far face, the back reaches over the posts' a2 extent, and the
    posts go; the best is kept when it raises the IoU (polishing then mends what stood
    against the posts).  (B, N, N, N) bool, (B, K, 3, 8) -> (B, K, 3, 8)."""
    blocks = blocks.clone()
    head, leg = blocks[:, :, 0], blocks[:, :, 1]  # (B, K, 8)
    pair = ((head[..., 0] == C.ID_TRANSLATE) & (head[..., 1] == 2) & (head[..., 2] == 0) & (head[..., 3] == 0)
            & (head[..., 4] > 0) & (leg[..., 0] == C.ID_LEG_CUBOID) & (blocks[:, :, 2, 0] == C.ID_VACANT))
    back = (head[..., 0] == C.ID_BACK) & (leg[..., 0] == C.ID_VACANT)
    if not bool((pair.sum(1) >= 2).any() and back.any()):
        return blocks
    cur, wrong = _near_misses(target, blocks, C.LOOP_REFIT_MIN_IOU)
    near = wrong.flatten(1).any(1)
    b, f, p, k = (pair[:, :, None, None] & pair[:, None, :, None] & back[:, None, None, :]
                  & near[:, None, None, None]).nonzero(as_tuple=True)
    front, post, bk = leg[b, f], leg[b, p], head[b, k]
    ok = ((post[:, 1] == front[:, 1]) & (post[:, 1] + post[:, 4] > front[:, 1] + front[:, 4])
          & (post[:, 2] > front[:, 2]) & (bk[:, 2] == post[:, 2]))
    b, f, p, k, front, post, bk = (x[ok] for x in (b, f, p, k, front, post, bk))
    if not len(b):
        return blocks
    n = torch.arange(len(b), device=blocks.device)
    cand = blocks[b].clone()
    grid = torch.zeros(len(b), C.NUM_STEPS, C.ROW_WIDTH, dtype=blocks.dtype, device=blocks.device)
    grid[:, 0, 0], grid[:, 0, 1] = C.ID_TRANSLATE, 2
    grid[:, 0, 3] = post[:, 2] + post[:, 5] - front[:, 5] - front[:, 2]  # rear legs end at the posts' far face
    grid[:, 1], grid[:, 2] = head[b, f], front
    cand[n, f] = grid
    lo = torch.minimum(bk[:, 3], post[:, 3])
    hi = torch.maximum(bk[:, 3] + bk[:, 6], post[:, 3] + head[b, p, 4] + post[:, 6])
    cand[n, k, 0, 3], cand[n, k, 0, 6] = lo, hi - lo
    return _keep_best(target, blocks, _without(cand, n, p), b, cur)


@torch.no_grad()
def refit_rear_pairs(target: torch.Tensor, blocks: torch.Tensor) -> torch.Tensor:
    """Write a box standing behind a pair of legs, as tall as they are and spanning
    their a2 extent, as the pair of rear legs it misses: a generator may read a 2 x 2
    grid's rear pair and the gap between them as one board or bar (held-out chairs 316
    and 472 of stream 40000003, budget pair).  For a shape drawn with an IoU in
    [``C.LOOP_REFIT_MIN_IOU``, 1), every leg loop of two copies along a2 and plain box
    (``_SPANNED``) of the legs' floor, height and depth, behind them (along +a1), from the
    first leg's a2 start to the second's end: the loop becomes the 2 x 2 grid reaching
    the box and the box goes; the best is kept when it raises the IoU.
    (B, N, N, N) bool, (B, K, 3, 8) -> (B, K, 3, 8)."""
    blocks = blocks.clone()
    head, leg = blocks[:, :, 0], blocks[:, :, 1]  # (B, K, 8)
    pair = ((head[..., 0] == C.ID_TRANSLATE) & (head[..., 1] == 2) & (head[..., 2] == 0) & (head[..., 3] == 0)
            & (head[..., 4] > 0) & (leg[..., 0] == C.ID_LEG_CUBOID) & (blocks[:, :, 2, 0] == C.ID_VACANT))
    box = _id_mask(head[..., 0], C.CORNER_CUBOIDS) & (leg[..., 0] == C.ID_VACANT)
    if not bool((pair.any(1) & box.any(1)).any()):
        return blocks
    cur, wrong = _near_misses(target, blocks, C.LOOP_REFIT_MIN_IOU)
    b, f, k = (pair[:, :, None] & box[:, None, :] & wrong.flatten(1).any(1)[:, None, None]).nonzero(as_tuple=True)
    front, bx, step = leg[b, f], head[b, k], head[b, f, 4]
    ok = ((bx[:, 1] == front[:, 1]) & (bx[:, 4] == front[:, 4]) & (bx[:, 5] == front[:, 5])
          & (bx[:, 2] > front[:, 2]) & (bx[:, 3] == front[:, 3]) & (bx[:, 6] == step + front[:, 6]))
    b, f, k, front, bx = (x[ok] for x in (b, f, k, front, bx))
    if not len(b):
        return blocks
    n = torch.arange(len(b), device=blocks.device)
    cand = blocks[b].clone()
    grid = torch.zeros(len(b), C.NUM_STEPS, C.ROW_WIDTH, dtype=blocks.dtype, device=blocks.device)
    grid[:, 0, 0], grid[:, 0, 1], grid[:, 0, 3] = C.ID_TRANSLATE, 2, bx[:, 2] - front[:, 2]
    grid[:, 1], grid[:, 2] = head[b, f], front
    cand[n, f] = grid
    return _keep_best(target, blocks, _without(cand, n, k), b, cur)


@torch.no_grad()
def refit_bars_on_beams(target: torch.Tensor, blocks: torch.Tensor) -> torch.Tensor:
    """Write a part drawn over a gap as a bar on beams.

    A chair's arm of beams under a bar (its ``four_beams`` and ``two_beams`` arms) looks
    to a generator much like an arm panel, or one tall bar, drawn over the gap between
    the beams; no edit of that part's faces opens the gap.  For every such part
    (:data:`_SPANNED`, alone or in one translation loop) of a shape drawn with an IoU in
    [``C.LOOP_REFIT_MIN_IOU``, 1) with a vacant block, every split of its box into its
    top 1 or 2 layers as a horizontal bar (in the part's loop) and chair beams 1 or 2
    wide under it, at its a1 start, its a1 end or both (a grid with the part's loop; in
    the vacant block), is scored; the best is kept when it raises the IoU with the
    target.

    Args:
        target: (B, N, N, N) bool.
        blocks: (B, K, 3, 8) int64 programs.

    Returns:
        (B, K, 3, 8) int64.
    """
    from itertools import product

    from img2prog.executor.symbolic import row_bounds

    blocks = blocks.clone()
    tok = blocks[..., 0]
    loop = tok[..., 0] == C.ID_TRANSLATE
    part = torch.where(loop, tok[..., 1], tok[..., 0])
    simple = torch.where(loop, tok[..., 2] == C.ID_VACANT, tok[..., 1] == C.ID_VACANT)
    room = (tok[:, :, 0] == C.ID_VACANT).any(1)
    cur, wrong = _near_misses(target, blocks, C.LOOP_REFIT_MIN_IOU)
    near = wrong.flatten(1).any(1) & room
    b, k = (_id_mask(part, _SPANNED) & simple & near[:, None]).nonzero(as_tuple=True)
    if not len(b):
        return blocks
    at = loop[b, k].long()  # the part's row in its block
    box = row_bounds(blocks[b, k, at]) - C.CENTER
    lo, span = box[:, :3], box[:, 3:] - box[:, :3]
    dev = blocks.device
    cands, owner = [], []
    for bar_t, bw, ends in product((1, 2), (1, 2), ("start", "end", "both")):
        ok = (span[:, 0] > bar_t) & (span[:, 1] >= (2 * bw + 1 if ends == "both" else bw + 1))
        i = ok.nonzero(as_tuple=True)[0]
        if not len(i):
            continue
        prog = blocks[b[i]].clone()
        n = torch.arange(len(i), device=dev)
        bar = torch.zeros(len(i), C.ROW_WIDTH, dtype=blocks.dtype, device=dev)
        bar[:, 0], bar[:, 1] = C.ID_HORIZONTAL_BAR, lo[i, 0] + span[i, 0] - bar_t
        bar[:, 2:4], bar[:, 4], bar[:, 5:7] = lo[i, 1:], bar_t, span[i, 1:]
        beam = bar.clone()
        beam[:, 0], beam[:, 1], beam[:, 4], beam[:, 5] = C.ID_CHAIR_BEAM, lo[i, 0], span[i, 0] - bar_t, bw
        if ends == "end":
            beam[:, 2] = lo[i, 1] + span[i, 1] - bw
        prog[n, k[i], at[i]] = bar
        # the beams' block: the part's loop (if any) around them, and for both ends a
        # loop along a1 outside it (copy (i, j): i along a1, j the part's own step)
        looped = (at[i] == 1)[:, None]
        own_loop = blocks[b[i], k[i], 0]
        beams = torch.zeros(len(i), C.NUM_STEPS, C.ROW_WIDTH, dtype=blocks.dtype, device=dev)
        s = 0
        if ends == "both":
            beams[:, 0, 0], beams[:, 0, 1], beams[:, 0, 3] = C.ID_TRANSLATE, 2, span[i, 1] - bw
            s = 1
        beams[:, s] = torch.where(looped, own_loop, beam)
        beams[:, s + 1] = torch.where(looped, beam, 0)
        free = (prog[:, :, 0, 0] == C.ID_VACANT).long().argmax(1)
        prog[n, free] = beams
        args = prog[..., 1:]
        keep = ((args >= C.ARG_MIN) & (args <= C.ARG_MAX)).flatten(1).all(1)
        cands.append(prog[keep])
        owner.append(b[i][keep])
    if not cands:
        return blocks
    return _keep_best(target, blocks, torch.cat(cands), torch.cat(owner), cur)


@torch.no_grad()
def lower_hidden_tops(blocks: torch.Tensor, *, ids=None, size: int = C.GRID_SIZE, rounds: int = C.SETTLE_ROUNDS,
                      drawn: torch.Tensor | None = None) -> torch.Tensor:
    """Lower every top face that other parts hide, keeping the drawing voxel for voxel.

    The templates stack parts face to face (a back support ends where the back
    begins, a chair beam where the arm bar begins), so of the programs drawing the same
    voxels theirs is the one without hidden overlap; a generator cannot see hidden
    extents and is free to overshoot them.  Each round tries ``t - 1`` on every part
    (of the statement ``ids``, default ``C.SETTLE_IDS``) with ``t > 1``, and keeps the
    changes that leave the drawing unchanged.

    Args:
        blocks: (B, K, 3, 8) int64 programs.
        size: N of the grid the drawings are compared on.
        rounds: at most this many voxels a top face moves.
        drawn: the programs' drawing (B, N, N, N) when the caller has it.

    Returns:
        (B, K, 3, 8) int64.
    """
    ids = C.SETTLE_IDS if ids is None else ids
    blocks, drawn = _move_hidden_faces(blocks, ids=ids, face="top", coverers=None, size=size, rounds=rounds,
                                       drawn=drawn)
    return _lower_and_recover(blocks, drawn, ids=ids, size=size, rounds=rounds)


@torch.no_grad()
def raise_hidden_bottoms(blocks: torch.Tensor, *, size: int = C.GRID_SIZE, rounds: int = C.SETTLE_ROUNDS,
                         drawn: torch.Tensor | None = None) -> torch.Tensor:
    """Raise every bottom face that other parts hide (``h + 1, t - 1``), keeping the
    drawing: a support stands on its base, a side panel on the seat it would
    otherwise start inside.  (B, K, 3, 8) -> same."""
    return _move_hidden_faces(blocks, ids=C.SETTLE_IDS, face="bottom", coverers=None,
                              size=size, rounds=rounds, drawn=drawn)[0]


@torch.no_grad()
def raise_tilted_bottoms(blocks: torch.Tensor, *, size: int = C.GRID_SIZE, rounds: int = C.SETTLE_ROUNDS,
                         drawn: torch.Tensor | None = None) -> torch.Tensor:
    """Raise a tilted back's hidden bottom along its slope, keeping the drawing: a back
    begun inside the seat it stands on starts on it.

    :func:`raise_hidden_bottoms` moves one layer at a time, which re-rounds a tilted
    back's per-layer shift ``rint(g * k / t)``; ``d`` layers off the bottom with
    ``g * d / t`` whole keep every other layer where it was: ``h + d``, ``s1 + g*d/t``,
    ``t - d``, ``g - g*d/t`` (the same slope).  The largest such ``d`` that keeps the
    drawing is taken, so backs on one slope that differ in hidden layers only settle
    alike.  (B, K, 3, 8) -> same."""
    K = blocks.shape[1]
    dev = blocks.device
    D = torch.arange(C.ARG_MAX - C.ARG_MIN, 0, -1, device=dev)  # every d, the largest first

    def propose(sub: torch.Tensor):
        rows = sub.reshape(len(sub), -1, C.ROW_WIDTH)
        t, g = rows[..., 4], rows[..., 7]
        b, r = ((rows[..., 0] == C.ID_BACK) & (g != 0) & (t > 1)).nonzero(as_tuple=True)
        if not len(b):
            return None
        tb, gb = t[b, r][:, None], g[b, r][:, None]  # (n, 1)
        ok = (D < tb) & (gb * D % tb == 0)  # (n, |D|)
        i, j = ok.nonzero(as_tuple=True)  # row-major: per back, the largest d first
        if not len(i):
            return None
        d, step = D[j], gb[i, 0] * D[j] // tb[i, 0]
        cand = sub[b[i]].clone().view(len(i), -1, C.ROW_WIDTH)
        n = torch.arange(len(i), device=dev)
        row = cand[n, r[i]]
        row[:, 1] += d
        row[:, 2] += step
        row[:, 4] -= d
        row[:, 7] -= step
        cand[n, r[i]] = row
        return cand.view(-1, K, C.NUM_STEPS, C.ROW_WIDTH), b[i]

    return _until_none_same(blocks, propose, size=size, drawn=drawn, rounds=rounds)


@torch.no_grad()
def retract_hidden_ends(blocks: torch.Tensor, *, size: int = C.GRID_SIZE, rounds: int = C.SETTLE_ROUNDS,
                        drawn: torch.Tensor | None = None) -> torch.Tensor:
    """Pull in the side faces of parts that run hidden into other parts, keeping the
    drawing: a bar ends where the leg or back it meets begins.

    * A part ``[s, s + r)`` along a1 or a2 (``C.CORNER_CUBOIDS``), either end by one:
      ``(s + 1, r - 1)`` or ``r - 1``; any part may hide it.  A back's a2 ends alike,
      where legs hide them (``C.SETTLE_BACK_END_IN``: a back reaching into the rear legs).
    * An arm panel centred on a1 (``C.SETTLE_CENTRED_END_IDS``), its +a1 end by two
      ``(a1 - 1, r1 - 1)``, its -a1 end kept, where a back (``C.SETTLE_END_IN``) hides it.

    (B, K, 3, 8) -> same.
    """
    for face in ("a1_start", "a1_end", "a2_start", "a2_end"):
        blocks, drawn = _move_hidden_faces(blocks, ids=C.CORNER_CUBOIDS, face=face, coverers=None,
                                           size=size, rounds=rounds, drawn=drawn)
    for face in ("a2_start", "a2_end"):
        blocks, drawn = _move_hidden_faces(blocks, ids={C.ID_BACK}, face=face, coverers=C.SETTLE_BACK_END_IN,
                                           size=size, rounds=rounds, drawn=drawn)
    blocks, drawn = _move_hidden_faces(blocks, ids=C.SETTLE_CENTRED_END_IDS, face="centred_end",
                                       coverers=C.SETTLE_END_IN, size=size, rounds=rounds, drawn=drawn)
    return blocks


_FACE_EDITS = {"top": ((4, -1),), "bottom": ((1, 1), (4, -1)), "a1_start": ((2, 1), (5, -1)),
               "a1_end": ((5, -1),), "a2_start": ((3, 1), (6, -1)), "a2_end": ((6, -1),),
               "centred_end": ((2, -1), (5, -1))}
"""The edit moving a face in (one voxel; a centred part's +a1 end two): (row column,
delta) pairs; h is column 1, a1 column 2, a2 column 3, t column 4, r1 column 5, r2
column 6."""
_FACE_SIZE = {"top": 4, "bottom": 4, "a1_start": 5, "a1_end": 5, "a2_start": 6, "a2_end": 6, "centred_end": 5}


@torch.no_grad()
def square_hidden_rectangles(blocks: torch.Tensor, *, size: int = C.GRID_SIZE,
                             drawn: torch.Tensor | None = None) -> torch.Tensor:
    """Write a centred rectangle as a square (:data:`C.SQUARE_OF_RECTANGLE`) where other
    parts hide the difference, keeping the drawing: as the square of its shorter radius
    where they hide its shorter sides' ends (a club chair's seat reaching into the arm
    panels that run up beside it is the square seat between them), else as the square of
    its longer radius where they hide the strips that square adds (a seat stopping short
    inside the side boards is the square seat running into them).  (B, K, 3, 8) -> same."""
    from img2prog.executor.symbolic import execute

    def square_of(pick):  # an edit: the square of the radius ``pick`` (min or max) takes
        def edit(rows: torch.Tensor) -> None:
            rows[:, 5] = pick(rows[:, 5], rows[:, 6])
            rows[:, 6] = 0
        return edit

    shorter, longer = square_of(torch.minimum), square_of(torch.maximum)
    if not _id_mask(blocks[..., 0], C.SQUARE_OF_RECTANGLE).any():
        return blocks.clone()
    drawn = execute(blocks, size=size, packed=True) if drawn is None else drawn
    out = _rewrite_kept(blocks, C.SQUARE_OF_RECTANGLE, shorter, size=size, drawn=drawn)
    left = (out == blocks).flatten(1).all(1).nonzero(as_tuple=True)[0]  # no shorter square kept the drawing
    if len(left):
        out[left] = _rewrite_kept(out[left], C.SQUARE_OF_RECTANGLE, longer, size=size, drawn=drawn[left])
    return out


def widen_tops_on_supports(blocks: torch.Tensor, *, size: int = C.GRID_SIZE,
                           drawn: torch.Tensor | None = None) -> torch.Tensor:
    """Write a square top standing on a square support whose footprint holds it as the
    square of the support's footprint, where other parts hide the ring that adds,
    keeping the drawing (a seat one voxel narrower than the support under it, off centre,
    whose missing ring the side boards and back draw: the seat the templates write as one
    top down to the floor of the support, which settling's merge of stacked parts then
    takes).  Plain draws only, not loops' copies.  (B, K, 3, 8) -> same."""
    heads = blocks[:, :, 0]  # (B, K, 8): a plain draw's row, or a loop's head
    top = heads[..., 0] == C.ID_TOP_SQUARE
    sup = heads[..., 0] == C.ID_SUPPORT_CUBOID
    if not (top.any(1) & sup.any(1)).any():
        return blocks.clone()
    b, t, u = (top[:, :, None] & sup[:, None, :]).nonzero(as_tuple=True)
    T, S = heads[b, t], heads[b, u]
    on = T[:, 1] == S[:, 1] + S[:, 4]  # the top's bottom face on the support's top face
    inside = ((T[:, 2:4] - S[:, 2:4]).abs() + T[:, 5:6] <= S[:, 5:6]).all(1)
    wider = (T[:, 5] < S[:, 5]) | (T[:, 2:4] != S[:, 2:4]).any(1)
    keep = on & inside & wider
    if not keep.any():
        return blocks.clone()
    b, t, S = b[keep], t[keep], S[keep]
    cand = blocks[b].clone()
    n = torch.arange(len(b), device=blocks.device)
    cand[n, t, 0, 2:4] = S[:, 2:4]
    cand[n, t, 0, 5] = S[:, 5]
    return _keep_first_same(blocks, cand, b, drawn, size=size)


def _rewrite_kept(blocks: torch.Tensor, ids: dict, edit, *, size: int, drawn,
                  where: torch.Tensor | None = None) -> torch.Tensor:
    """Rows of an ID in ``ids`` (and, given, where the (B, K * 3) mask ``where`` is set)
    get its value as ID and ``edit`` (in place on the (n, 8) rows, or None) to their
    arguments; the first such rewrite per shape that keeps the drawing is kept (two
    parts may hide each other: settling's next pass takes the others).
    (B, K, 3, 8) -> same."""
    from img2prog.executor.symbolic import execute

    B, K = blocks.shape[:2]
    blocks = blocks.clone()
    rows = blocks.view(B, -1, C.ROW_WIDTH)
    pick = _id_mask(rows[..., 0], ids)
    b, r = (pick if where is None else pick & where).nonzero(as_tuple=True)
    if not len(b):
        return blocks
    drawn = execute(blocks, size=size) if drawn is None else drawn
    table = torch.arange(C.VOCAB_SIZE, device=blocks.device)
    for old, new in ids.items():
        table[old] = new
    cand = rows[b].clone()
    n = torch.arange(len(b), device=blocks.device)
    row = cand[n, r]
    row[:, 0] = table[row[:, 0]]
    if edit is not None:
        edit(row)
    cand[n, r] = row
    cand = cand.view(-1, K, C.NUM_STEPS, C.ROW_WIDTH)
    won, pick = _first_same(cand, b, drawn[b], B, size=size)
    blocks[won] = cand[pick]
    return blocks


_SLABS = {"top": (0, 1, 1), "bottom": (0, 0, 1), "a1_start": (1, 0, 1), "a1_end": (1, 1, 1),
          "a2_start": (2, 0, 1), "a2_end": (2, 1, 1), "centred_end": (1, 1, 2)}
"""Per face: (axis, which end: 0 low / 1 high, voxels moved) -- the slab of the part a
move bares."""


def _part_boxes(blocks: torch.Tensor, coverers) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """The boxes of every drawn part of programs (B, K, 3, 8), every copy of a loop
    unrolled: (B, P, 6) boxes, (B, P) whether a part is a box that may cover (of
    ``coverers``, None: any), (B,) whether a part of no box (a segment) may cover."""
    from img2prog.executor.symbolic import unroll_blocks

    parts = unroll_blocks(blocks)
    pid = parts[..., 0]
    real = pid != C.ID_VACANT
    if coverers is not None:
        real &= _id_mask(pid, coverers)
    boxes = _id_mask(pid, _BOXES)
    return _tilted_bounds(parts), real & boxes, (real & ~boxes).any(1)


def _faces_overlapped(blocks: torch.Tensor, b: torch.Tensor, r: torch.Tensor, face: str, parts,
                      size: int) -> torch.Tensor:
    """Whether the slab a move of ``face`` of row ``r`` (of the flattened K * 3) of
    program ``b`` would bare overlaps the box of some other part of it: (n,) bool for
    (n,) ``b``, ``r``; ``parts`` from :func:`_part_boxes` (boxes taken before faces
    moved in are larger: still a necessary condition).  A necessary condition for the
    face to be hidden, by boxes alone; segments count as overlapping everything."""
    axis, end, width = _SLABS[face]
    v = width * C.GRID_SIZE / size  # reference units of the slab
    row = blocks.reshape(blocks.shape[0], -1, C.ROW_WIDTH)[b, r]  # (n, 8)
    rb = _tilted_bounds(row[:, None])[:, 0]  # (n, 6)
    slab = rb.clone()
    if end:
        slab[:, axis] = rb[:, 3 + axis] - v
    else:
        slab[:, 3 + axis] = rb[:, axis] + v
    pb, cover, loose = (x[b] for x in parts)
    over = ((pb[..., :3] < slab[:, None, 3:]) & (pb[..., 3:] > slab[:, None, :3])).all(-1)
    itself = (pb == rb[:, None]).all(-1)  # the part's own first copy
    hit = (over & ~itself & cover).any(1)
    return hit | loose | ~_id_mask(row[:, 0], _BOXES)


def _tilted_bounds(rows: torch.Tensor) -> torch.Tensor:
    """(B, R, 8) rows -> (B, R, 6) float64 boxes (:func:`row_bounds`): a disc's
    enclosing square, a tilted back's box widened along a1 to every layer's shift
    (``round(tilt * k / t)`` lies between 0 and the tilt)."""
    from img2prog.executor.symbolic import row_bounds

    B, R = rows.shape[:2]
    box = row_bounds(rows.reshape(-1, C.ROW_WIDTH)).view(B, R, 6).double()
    tilt = torch.where(rows[..., 0] == C.ID_BACK, rows[..., 7], 0).double()
    box[..., 1] += tilt.clamp(max=0)
    box[..., 4] += tilt.clamp(min=0)
    # a disc's row gives its a1 span only: its a2 span is the same about its a2 centre
    disc = _id_mask(rows[..., 0], C.DISCS)
    shift = (rows[..., 3] - rows[..., 2]).double()
    box[..., 2] = torch.where(disc, box[..., 1] + shift, box[..., 2])
    box[..., 5] = torch.where(disc, box[..., 4] + shift, box[..., 5])
    return box


def _move_hidden_faces(blocks, *, ids, face: str, coverers, size: int, rounds: int, drawn=None):
    """Move the top (``t - 1``), bottom (``h + 1, t - 1``), side (``s + 1, r - 1`` or
    ``r - 1`` along a1 or a2) or centred part's +a1 end (``a1 - 1, r1 - 1``) faces of the
    parts ``ids`` in (:data:`_FACE_EDITS`) while the drawing stays the same; only faces
    that a part of ``coverers`` (None: any) may hide are tried.  Returns the programs
    and their drawing."""
    from img2prog.executor.symbolic import execute

    B, K = blocks.shape[:2]
    dev = blocks.device
    blocks = blocks.clone()
    rows = blocks.view(B, -1, C.ROW_WIDTH)
    R = rows.shape[1]

    def table(members) -> torch.Tensor:
        return _id_mask(rows[..., 0], members)

    def move(x: torch.Tensor, b: torch.Tensor, r: torch.Tensor) -> None:
        for col, d in _FACE_EDITS[face]:
            x[b, r, col] += d

    # A face can hide only inside a part whose height range holds it.  Rows copied at
    # other heights (a loop with a vertical step) and free segments may reach any
    # height: they count as covering every layer, and their own faces are always tried.
    loop = blocks[..., 0] == C.ID_TRANSLATE  # (B, K, 3)
    climbs = (loop & (blocks[..., 2] != 0)).any(2, keepdim=True).expand(-1, -1, C.NUM_STEPS).reshape(B, R)
    looped = loop.any(2, keepdim=True).expand(-1, -1, C.NUM_STEPS).reshape(B, R)
    ext, draws = table(C.VERTICAL_EXTENTS), table(set(range(C.ID_LEG_CUBOID, C.ID_BACK_SUPPORT + 1)))
    if coverers is not None:
        draws &= table(coverers)
    wild = draws & (~ext | climbs)
    lo = torch.where(wild, C.ARG_MIN - C.GRID_SIZE, rows[..., 1])
    hi = torch.where(wild, C.ARG_MAX + C.GRID_SIZE, rows[..., 1] + rows[..., 4])
    col = _FACE_SIZE[face]
    cover_blocks = draws.view(B, K, C.NUM_STEPS).any(2)  # (B, K): blocks holding a coverer
    try_ = table(ids) & (rows[..., col] > 1)
    drawn = execute(blocks, size=size) if drawn is None else drawn
    parts = None  # the parts' boxes, taken once: faces only move in
    for _ in range(rounds):
        if _SLABS[face][0]:  # a face along a1 or a2: any layer of the part may be the hidden one
            ok = try_ & draws.any(1, keepdim=True)
        else:
            layer = (rows[..., 1] + (0 if face == "bottom" else rows[..., 4] - 1))[:, :, None]
            inside = draws[:, None, :] & (lo[:, None, :] <= layer) & (layer < hi[:, None, :])  # (B, i, j)
            inside &= ~torch.eye(R, dtype=torch.bool, device=dev) | looped[:, :, None]
            ok = try_ & (inside.any(2) | (wild & (coverers is None)))
        b, r = ok.nonzero(as_tuple=True)
        if len(b):  # by boxes first: no execution for a face no other part reaches
            parts = _part_boxes(blocks, coverers) if parts is None else parts
            near = _faces_overlapped(blocks, b, r, face, parts, size)
            b, r = b[near], r[near]
        if not len(b):
            break
        cand = rows[b].clone()
        move(cand, torch.arange(len(b), device=dev), r)
        if coverers is None:
            same = _draws_as(cand.view(-1, K, C.NUM_STEPS, C.ROW_WIDTH), drawn[b], size=size)
        else:  # what the move bares must be hidden by the coverers: compare with them alone
            keep = (cover_blocks[b] | (torch.arange(K, device=dev) == r[:, None] // C.NUM_STEPS))[:, :, None, None]
            old = execute(rows[b].view(-1, K, C.NUM_STEPS, C.ROW_WIDTH) * keep, size=size)
            same = _draws_as(cand.view(-1, K, C.NUM_STEPS, C.ROW_WIDTH) * keep, old, size=size)
        if not bool(same.any()):
            break
        b, r = b[same], r[same]
        trial = rows.clone()
        move(trial, b, r)
        # Each change alone keeps the drawing; together they may not (two parts hiding
        # each other's faces): shapes where the joint change fails take only their first.
        # (b is sorted: a shape with one change was checked already)
        hit, count = b.unique_consecutive(return_counts=True)
        hit = hit[count > 1]
        bad = hit[~_draws_as(trial[hit].view(-1, K, C.NUM_STEPS, C.ROW_WIDTH), drawn[hit], size=size)] \
            if len(hit) else hit
        keep = torch.ones(len(b), dtype=torch.bool, device=dev)
        if len(bad):
            first = torch.ones(len(b), dtype=torch.bool, device=dev)
            first[1:] = b[1:] != b[:-1]
            keep = ~torch.isin(b, bad) | first
            trial = rows.clone()
            move(trial, b[keep], r[keep])
        rows.copy_(trial)
        lo = torch.where(wild, lo, rows[..., 1])
        hi = torch.where(wild, hi, rows[..., 1] + rows[..., 4])
        # Moving a face in only takes cover away from the others: what could not move
        # before still cannot; only the rows just moved are tried again.
        try_ = torch.zeros_like(try_)
        try_[b[keep], r[keep]] = True
        try_ &= rows[..., col] > 1
    return blocks, drawn


def _grow_edits() -> dict[int, list[tuple[tuple[int, int], ...]]]:  # built once, as _GROW
    """Per statement ID, the edits ``((slot, delta), ...)`` that widen it on one side or
    on both, by one voxel, then by up to ``C.SETTLE_GROW`` (a bar reaching over the
    beams at both its ends, two voxels wide)."""
    out = {}
    for g in range(1, C.SETTLE_GROW + 1):
        for i in C.CORNER_CUBOIDS:
            out.setdefault(i, []).extend([((1, -g), (4, g)), ((4, g),), ((2, -g), (5, g)), ((5, g),),
                                          ((1, -g), (4, 2 * g)), ((2, -g), (5, 2 * g))])
        out.setdefault(C.ID_SIDEBOARD, []).extend([((4, g),), ((2, -g), (5, g)), ((5, g),), ((2, -g), (5, 2 * g))])
        for i in C.CENTRED_RECTANGLES:
            out.setdefault(i, []).extend([((4, g),), ((5, g),)])
        for i in C.CENTRED_SQUARES | C.DISCS:
            out.setdefault(i, []).append(((4, g),))
    return out


_GROW = _grow_edits()


def _grow_table() -> tuple[torch.Tensor, torch.Tensor]:  # built once, as _GROW_TABLE
    """:data:`_GROW` as tensors: (V, E, 2) argument slots (-1: none) and deltas of
    every ID's edits, padded."""
    E = max(len(v) for v in _GROW.values())
    slot = torch.full((C.VOCAB_SIZE, E, 2), -1, dtype=torch.long)
    delta = torch.zeros(C.VOCAB_SIZE, E, 2, dtype=torch.long)
    for i, edits in _GROW.items():
        for e, edit in enumerate(edits):
            for q, (sl, d) in enumerate(edit):
                slot[i, e, q], delta[i, e, q] = sl, d
    return slot, delta


_GROW_TABLE = _grow_table()


def _lower_and_recover(blocks, drawn, *, ids, size, rounds):
    """Second pass of :func:`lower_hidden_tops`: a part whose top pokes into a part that
    stops one voxel short of covering it (a chair beam running up into an arm bar
    that starts one voxel late) is cut to end where that part begins, while that part
    widens by one voxel, or a few, to cover what the cut bares; kept when the drawing
    is unchanged."""
    B, K = blocks.shape[:2]
    dev = blocks.device
    slot, delta = (x.to(dev) for x in _GROW_TABLE)  # (V, E, 2)
    E = slot.shape[1]
    blocks = blocks.clone()
    todo = torch.arange(B, device=dev)
    eye = torch.eye(K * C.NUM_STEPS, dtype=torch.bool, device=dev)
    for _ in range(rounds):
        rows = blocks[todo].view(len(todo), -1, C.ROW_WIDTH)
        tok, h, t = rows[..., 0], rows[..., 1], rows[..., 4]
        top = (h + t - 1)[:, :, None]
        # i's top pokes into j from below: i is cut to end where j begins, j widens
        poke = (_id_mask(tok, ids) & (t > 1))[:, :, None] & (slot[tok, 0, 0] >= 0)[:, None, :] & ~eye
        poke &= (h[:, :, None] < h[:, None, :]) & (h[:, None, :] <= top) & (top < (h + t)[:, None, :])
        s, i, j = poke.nonzero(as_tuple=True)
        e = torch.arange(E, device=dev).repeat(len(s))
        s, i, j = (x.repeat_interleave(E) for x in (s, i, j))
        tj = tok[s, j]
        ok = slot[tj, e, 0] >= 0
        s, i, j, e, tj = s[ok], i[ok], j[ok], e[ok], tj[ok]
        if not len(s):
            break
        n = torch.arange(len(s), device=dev)
        cand = rows[s].clone()
        cand[n, i, 4] = h[s, j] - h[s, i]
        for q in (0, 1):
            sl, d = slot[tj, e, q], delta[tj, e, q]
            on = sl >= 0
            cand[n[on], j[on], 1 + sl[on]] += d[on]
        cand = cand.view(-1, K, C.NUM_STEPS, C.ROW_WIDTH)
        won, pick = _first_same(cand, s, drawn[todo[s]], len(todo), size=size)  # the first that draws the same
        if not len(won):
            break
        blocks[todo[won]] = cand[pick]
        todo = todo[won]
    return blocks


@torch.no_grad()
def lower_shared_faces(blocks: torch.Tensor, *, size: int = C.GRID_SIZE,
                       rounds: int = C.SETTLE_ROUNDS, drawn: torch.Tensor | None = None) -> torch.Tensor:
    """Move the face two stacked parts share down while the drawing stays the same.

    A support standing on a base of its own footprint draws the same column wherever
    their shared face lies: no input can tell a 2-voxel base under a 6-voxel support
    from a 1-voxel base under a 7-voxel one.  Of those programs this picks the one
    with the lower part thinnest (``t = 1``).  Each round tries, per shape,
    ``(h_i - 1, t_i + 1, t_j - 1)`` for every part ``i`` standing on a part ``j`` with
    ``t_j > 1`` and keeps the first after which the program draws the same: where the
    footprints differ, other parts may hide the difference (a seat over a support
    between two side panels).

    Args:
        blocks: (B, K, 3, 8) int64 programs.
        size: N of the grid the drawings are compared on.
        rounds: at most this many voxels a face moves.
        drawn: the programs' drawing (B, N, N, N) when the caller has it.

    Returns:
        (B, K, 3, 8) int64.
    """
    from img2prog.executor.symbolic import execute

    B, K = blocks.shape[:2]
    dev = blocks.device
    blocks = blocks.clone()
    drawn = execute(blocks, size=size) if drawn is None else drawn
    todo = torch.arange(B, device=dev)
    for _ in range(rounds):
        rows = blocks[todo].view(len(todo), -1, C.ROW_WIDTH)
        s, i, j = (_stacked(rows) & (rows[:, None, :, 4] > 1)).nonzero(as_tuple=True)
        if not len(s):
            break
        cand = rows[s].clone()
        n = torch.arange(len(s), device=dev)
        cand[n, i, 1] -= 1
        cand[n, i, 4] += 1
        cand[n, j, 4] -= 1
        cand = cand.view(-1, K, C.NUM_STEPS, C.ROW_WIDTH)
        won, pick = _first_same(cand, s, drawn[todo[s]], len(todo), size=size)  # the first that draws the same
        if not len(won):
            break
        blocks[todo[won]] = cand[pick]
        todo = todo[won]
    return blocks


_BOXES = C.CORNER_CUBOIDS | C.CENTRED_RECTANGLES | C.CENTRED_SQUARES | C.DISCS | {C.ID_SIDEBOARD, C.ID_BACK}
"""Parts drawn as boxes (a disc in its square, a back when untilted): those
:func:`merge_stacked_parts` may merge."""


def _same_loops(sub: torch.Tensor, s: torch.Tensor, i: torch.Tensor, j: torch.Tensor) -> torch.Tensor:
    """Rows ``i``, ``j`` (flattened K * 3) of programs ``sub[s]`` (B, K, 3, 8) -> bool:
    in different blocks, at the same step, with the same loops around both (equal
    header rows before the body)."""
    ki, kj, step = i // C.NUM_STEPS, j // C.NUM_STEPS, i % C.NUM_STEPS
    steps = torch.arange(C.NUM_STEPS, device=sub.device)
    head = ((sub[s, ki] == sub[s, kj]).all(-1) | (steps[None, :] >= step[:, None])).all(1)
    return (ki != kj) & (step == j % C.NUM_STEPS) & head


@torch.no_grad()
def merge_stacked_parts(blocks: torch.Tensor, *, size: int = C.GRID_SIZE,
                        drawn: torch.Tensor | None = None) -> torch.Tensor:
    """Write two stacked parts that draw as one part as that one part, keeping the drawing.

    A support on a base of its own footprint, once :func:`lower_shared_faces` has
    thinned the base to one layer, still draws what the support alone would draw
    reaching one layer lower.  For every part ``i`` standing on a part ``j`` in blocks of
    the same loops, the program with ``j`` dropped and ``i`` reaching down over it, and
    the one with ``i`` dropped and ``j`` reaching up over it, are tried; of those
    drawing the same, the one keeping the part of lower statement ID (on a tie, the
    lower part) wins.  Repeats while a shape changes.

    Args:
        blocks: (B, K, 3, 8) int64 programs.
        size: N of the grid the drawings are compared on.
        drawn: the programs' drawing (B, N, N, N) when the caller has it.

    Returns:
        (B, K, 3, 8) int64.
    """
    from img2prog.executor.symbolic import execute

    B, K = blocks.shape[:2]
    dev = blocks.device
    blocks = blocks.clone()
    drawn = execute(blocks, size=size) if drawn is None else drawn
    todo = torch.arange(B, device=dev)
    for _ in range(K):
        sub = blocks[todo]
        rows = sub.view(len(todo), -1, C.ROW_WIDTH)
        s, i, j = _stacked(rows).nonzero(as_tuple=True)
        ok = _same_loops(sub, s, i, j)
        s, i, j = s[ok], i[ok], j[ok]
        ki, kj = i // C.NUM_STEPS, j // C.NUM_STEPS
        # only boxes within a voxel of each other's footprint can draw as one (a third
        # part may hide a one-voxel difference): the rest are not executed
        ri, rj = rows[s, i], rows[s, j]
        boxy = _id_mask(ri[:, 0], _BOXES) & _id_mask(rj[:, 0], _BOXES) & (ri[:, 7] == 0) & (rj[:, 7] == 0)
        near = ((_tilted_bounds(ri[:, None]) - _tilted_bounds(rj[:, None]))[:, 0, [1, 2, 4, 5]].abs() <= 1).all(1)
        ok = boxy & near
        s, i, j, ki, kj = s[ok], i[ok], j[ok], ki[ok], kj[ok]
        if not len(s):
            break
        n = torch.arange(len(s), device=dev)
        down = rows[s].clone()  # j dropped, i reaching down over it
        down[n, i, 1] -= rows[s, j, 4]
        down[n, i, 4] += rows[s, j, 4]
        up = rows[s].clone()  # i dropped, j reaching up over it
        up[n, j, 4] += rows[s, i, 4]
        # or with the parts standing on i reaching down to i's bottom too (side panels
        # on a seat that is one with its support: the panels cover the seat's rim)
        # (a back standing there keeps its bottom: its tilt runs from there)
        on_i = (_stacked(rows)[s, :, i] & (rows[s, :, 0] != C.ID_BACK)).long() * rows[s, i, 4][:, None]  # (n, R)
        follow = []
        for c in (down, up):
            c = c.clone()
            c[..., 1] -= on_i
            c[..., 4] += on_i
            follow.append(c)
        shape4 = (-1, K, C.NUM_STEPS, C.ROW_WIDTH)
        cand = torch.stack([_without(down.view(shape4), n, kj), _without(up.view(shape4), n, ki),
                            _without(follow[0].view(shape4), n, kj), _without(follow[1].view(shape4), n, ki)], 1)
        cand = cand.view(-1, *shape4[1:])
        owner = s.repeat_interleave(4)
        same = _draws_as(cand, drawn[todo[owner]], size=size)
        if not bool(same.any()):
            break
        idi, idj = rows[s, i, 0], rows[s, j, 0]
        prefer = torch.stack([idi < idj, idj <= idi] * 2, 1).float()
        prefer[:, :2] += 2  # parts standing on i follow only where nothing else draws the same
        first = first_best(same.float() * (1 + prefer.flatten()), owner, torch.zeros(len(todo), device=dev))
        won = (first < len(cand)).nonzero(as_tuple=True)[0]
        blocks[todo[won]] = cand[first[won]]
        todo = todo[won]
    return blocks


@torch.no_grad()
def merge_side_by_side_parts(blocks: torch.Tensor, *, size: int = C.GRID_SIZE,
                             drawn: torch.Tensor | None = None) -> torch.Tensor:
    """Write two parts side by side that draw as one part as that one part.

    A back three voxels thick draws as a back two thick and a back one thick beside
    it; an arm's bar as a shorter bar and a chair beam at its end.  For every two
    statements of one ID (or a bar and a chair beam: the bar) anchored at a corner
    along a1 or a2, in blocks of the same loops, with every argument equal but that axis's span, where
    the two spans touch or overlap: the earlier block's statement spans both and the
    later block goes, kept when the drawing is the same.  Repeats while a shape changes.

    Args:
        blocks: (B, K, 3, 8) int64 programs.
        size: N of the grid the drawings are compared on.
        drawn: the programs' drawing (B, N, N, N) when the caller has it.

    Returns:
        (B, K, 3, 8) int64.
    """
    K, dev = blocks.shape[1], blocks.device
    R = K * C.NUM_STEPS
    later = torch.ones(R, R, dtype=torch.bool, device=dev).triu(1)

    def propose(sub: torch.Tensor):
        rows = sub.view(len(sub), -1, C.ROW_WIDTH)
        cands, owner = [], []
        for axis, ids in ((1, C.START_FACES_A1), (2, C.START_FACES_A2)):
            s0, e0 = 1 + axis, 4 + axis  # columns of the start and the span
            other = torch.ones(C.ROW_WIDTH, dtype=torch.bool, device=dev)
            other[[0, s0, e0]] = False
            eq = (rows[:, :, None, other] == rows[:, None, :, other]).all(-1)
            idi, idj = rows[:, :, None, 0], rows[:, None, :, 0]
            bar = (idi == C.ID_HORIZONTAL_BAR) | (idj == C.ID_HORIZONTAL_BAR)
            eq &= (idi == idj) | (bar & ((idi == C.ID_CHAIR_BEAM) | (idj == C.ID_CHAIR_BEAM)))
            a, b = rows[..., s0], rows[..., s0] + rows[..., e0]
            touch = (a[:, :, None] <= b[:, None, :]) & (a[:, None, :] <= b[:, :, None])
            ok = eq & touch & _id_mask(rows[..., 0], ids)[:, :, None] & later
            s, i, j = ok.nonzero(as_tuple=True)
            keep = _same_loops(sub, s, i, j)
            s, i, j = s[keep], i[keep], j[keep]
            kj = j // C.NUM_STEPS
            if not len(s):
                continue
            n = torch.arange(len(s), device=dev)
            c = rows[s].clone()
            lo = torch.minimum(a[s, i], a[s, j])
            c[n, i, s0] = lo
            c[n, i, e0] = torch.maximum(b[s, i], b[s, j]) - lo
            c[n, i, 0] = torch.where(bar[s, i, j], C.ID_HORIZONTAL_BAR, c[n, i, 0])
            cands.append(_without(c.view(-1, K, C.NUM_STEPS, C.ROW_WIDTH), n, kj))
            owner.append(s)
        return (torch.cat(cands), torch.cat(owner)) if cands else None

    return _until_none_same(blocks, propose, size=size, drawn=drawn, rounds=K)


@torch.no_grad()
def merge_looped_boxes(blocks: torch.Tensor, *, size: int = C.GRID_SIZE,
                       drawn: torch.Tensor | None = None) -> torch.Tensor:
    """Write two loops of boxes of one ID that draw as one loop as that one loop.

    A chair's pair of arm panels, mirrored across the seat, draws as two such pairs:
    a thinner one outside, the rest inside it (or one low and one high, the seat
    hiding what lies between).  For every two ``[T(n), P]`` blocks of the same ``n``
    whose bodies are boxes of one ID (corner-anchored, or a sideboard), the box
    bounding both first copies and the one bounding both last copies, when of one
    size, give one loop: the earlier block becomes it and the later one goes, kept
    when the drawing is the same.  Repeats while a shape changes.

    Args:
        blocks: (B, K, 3, 8) int64 programs.
        size: N of the grid the drawings are compared on.
        drawn: the programs' drawing (B, N, N, N) when the caller has it.

    Returns:
        (B, K, 3, 8) int64.
    """
    K, dev = blocks.shape[1], blocks.device
    pair = torch.ones(K, K, dtype=torch.bool, device=dev).triu(1)

    def propose(sub: torch.Tensor):
        head, body = sub[:, :, 0], sub[:, :, 1]
        side = body[..., 0] == C.ID_SIDEBOARD
        loop = (head[..., 0] == C.ID_TRANSLATE) & (head[..., 1] >= 2) & (sub[:, :, 2, 0] == C.ID_VACANT)
        loop &= _id_mask(body[..., 0], C.CORNER_CUBOIDS) | side
        lo = body[..., 1:4].clone()  # first copy's low corner and size, (a0, a1, a2)
        ext = body[..., 4:7].clone()
        lo[..., 1] -= torch.where(side, body[..., 5], 0)  # a sideboard is centred along a1
        ext[..., 1] *= torch.where(side, 2, 1)
        last = lo + (head[..., 1:2] - 1) * head[..., 2:5]
        ok = loop[:, :, None] & loop[:, None, :] & pair
        ok &= (body[:, :, None, 0] == body[:, None, :, 0]) & (head[:, :, None, 1] == head[:, None, :, 1])
        ok &= body[:, :, None, 7] == body[:, None, :, 7]
        s, i, j = ok.nonzero(as_tuple=True)
        if not len(s):
            return None
        f_lo = torch.minimum(lo[s, i], lo[s, j])
        f_hi = torch.maximum(lo[s, i] + ext[s, i], lo[s, j] + ext[s, j])
        l_lo = torch.minimum(last[s, i], last[s, j])
        l_hi = torch.maximum(last[s, i] + ext[s, i], last[s, j] + ext[s, j])
        n1 = head[s, i, 1:2] - 1
        step = l_lo - f_lo
        fits = ((l_hi - l_lo) == (f_hi - f_lo)).all(-1) & (step % n1 == 0).all(-1)
        w1 = f_hi[:, 1] - f_lo[:, 1]
        fits &= ~side[s, i] | (w1 % 2 == 0)
        s, i, j, f_lo, f_hi, step = s[fits], i[fits], j[fits], f_lo[fits], f_hi[fits], (step // n1)[fits]
        if not len(s):
            return None
        c = sub[s].clone()
        n = torch.arange(len(s), device=dev)
        c[n, i, 0, 2:5] = step
        ext_new = f_hi - f_lo
        half = ext_new[:, 1] // 2
        c[n, i, 1, 1:4] = f_lo
        c[n, i, 1, 4:7] = ext_new
        c[n, i, 1, 2] += torch.where(side[s, i], half, 0)
        c[n, i, 1, 5] = torch.where(side[s, i], half, ext_new[:, 1])
        return _without(c, n, j), s

    return _until_none_same(blocks, propose, size=size, drawn=drawn, rounds=K)


@torch.no_grad()
def give_corners_to_a2_bars(blocks: torch.Tensor, *, size: int = C.GRID_SIZE,
                            drawn: torch.Tensor | None = None) -> torch.Tensor:
    """Write the corners of a frame of parts as the parts' that run along a2.

    A rectangle of four bars draws the same whichever pair holds the corners.  For
    every corner-anchored part ``j`` starting along a1 where a part ``i`` starts and
    along a2 where ``i`` ends (a bar across the end of another), ``i`` gives up its a1
    ends ``(s1 + w, r1 - 2 w)`` (or its start alone) to ``j``, which reaches over
    ``i``'s width ``v`` at both of its ends ``(s2 - v, r2 + 2 v)`` (or its start alone);
    kept when the drawing is the same.  The same for ``j`` across ``i``'s a1 end (both
    end along a1 where the other does): ``i`` gives up that end ``(r1 - w)``.  Tried
    in that order; the first that draws the same is kept.

    Args:
        blocks: (B, K, 3, 8) int64 programs.
        size: N of the grid the drawings are compared on.
        drawn: the programs' drawing (B, N, N, N) when the caller has it.

    Returns:
        (B, K, 3, 8) int64.
    """
    B, K = blocks.shape[:2]
    dev = blocks.device
    blocks = blocks.clone()
    rows = blocks.view(B, -1, C.ROW_WIDTH)
    corner = _id_mask(rows[..., 0], C.CORNER_CUBOIDS)
    s1, s2, r1, r2 = rows[..., 2], rows[..., 3], rows[..., 5], rows[..., 6]
    pair = corner[:, :, None] & corner[:, None, :]
    pair &= s2[:, None, :] == (s2 + r2)[:, :, None]  # (B, i, j): j starts along a2 where i ends
    cands, own = [], []
    # j across i's a1 start (i gives up its start, or both ends), or across its a1 end
    for at_end in (False, True):
        e1 = s1 + r1 if at_end else s1
        b, i, j = (pair & (e1[:, :, None] == e1[:, None, :])).nonzero(as_tuple=True)
        w, v = r1[b, j], r2[b, i]
        ok = r1[b, i] > (1 if at_end else 2) * w
        b, i, j, w, v = b[ok], i[ok], j[ok], w[ok], v[ok]
        n = torch.arange(len(b), device=dev)
        both = []
        for ends in (2, 1):  # j over both its ends, then over its start alone
            c = rows[b].clone()
            if at_end:
                c[n, i, 5] -= w
            else:
                c[n, i, 2] += w
                c[n, i, 5] -= ends * w
            c[n, j, 3] -= v
            c[n, j, 6] += ends * v
            both.append(c.view(-1, K, C.NUM_STEPS, C.ROW_WIDTH))
        cands.append(torch.stack(both, 1).flatten(0, 1))
        own.append(b.repeat_interleave(2))
    cand, own = torch.cat(cands), torch.cat(own)
    if not len(cand):
        return blocks
    return _keep_first_same(blocks, cand, own, drawn, size=size)


@torch.no_grad()
def split_bar_chains_at_legs(blocks: torch.Tensor, *, size: int = C.GRID_SIZE,
                             drawn: torch.Tensor | None = None) -> torch.Tensor:
    """Where a bar along a2 runs between the two copies of a looped pair of bars of its
    cross-section (a table's H-stretcher: the middle bar and the two end pieces between
    the legs), the chain draws the same wherever the bar meets the pieces; templates
    give the pieces the a2 width of the legs they join.  So each piece takes the a2
    width ``w`` of a corner part starting along a2 where the pair does (``r2 = w``, the
    pair's step less by the change), the bar between them what is left
    (``s2 + d, r2 - 2 d``); kept when the drawing is the same.  (B, K, 3, 8) -> same."""
    B, K = blocks.shape[:2]
    dev = blocks.device
    head, body = blocks[:, :, 0], blocks[:, :, 1]  # (B, K, 8)
    pair = ((head[..., 0] == C.ID_TRANSLATE) & (head[..., 1] == 2) & (head[..., 2] == 0) & (head[..., 3] == 0)
            & (head[..., 4] > 0) & _id_mask(body[..., 0], C.CORNER_CUBOIDS) & (blocks[:, :, 2, 0] == C.ID_VACANT))
    single = _id_mask(head[..., 0], C.CORNER_CUBOIDS)  # a draw heads only a block of its own
    same = (body[:, :, None][..., [1, 2, 4, 5]] == head[:, None][..., [1, 2, 4, 5]]).all(-1)  # (B, p, c)
    touch = (head[:, None, :, 3] == (body[..., 3] + body[..., 6])[:, :, None])
    touch &= (head[..., 3] + head[..., 6])[:, None, :] == (body[..., 3] + head[..., 4])[:, :, None]
    b, p, c = (pair[:, :, None] & single[:, None, :] & same & touch).nonzero(as_tuple=True)
    if not len(b):
        return blocks
    rows = blocks.view(B, -1, C.ROW_WIDTH)
    corner = _id_mask(rows[..., 0], C.CORNER_CUBOIDS)  # (B, R)
    owner = torch.arange(rows.shape[1], device=dev) // C.NUM_STEPS
    s2 = body[b, p, 3]
    near = corner[b] & (rows[b, :, 3] == s2[:, None]) & (owner != p[:, None]) & (owner != c[:, None])
    d = rows[b, :, 6] - body[b, p, 6][:, None]  # (n, R): the piece's change to width w
    near &= (d != 0) & (head[b, c, 6][:, None] - 2 * d >= 1)
    n, r = near.nonzero(as_tuple=True)
    if not len(n):
        return blocks
    b, p, c, d = b[n], p[n], c[n], d[n, r]
    cand = blocks[b].clone()
    i = torch.arange(len(b), device=dev)
    cand[i, p, 1, 6] += d
    cand[i, p, 0, 4] -= d
    cand[i, c, 0, 3] += d
    cand[i, c, 0, 6] -= 2 * d
    return _keep_first_same(blocks, cand, b, drawn, size=size)


@torch.no_grad()
def stand_legs_on_bars(blocks: torch.Tensor, *, size: int = C.GRID_SIZE,
                       drawn: torch.Tensor | None = None) -> torch.Tensor:
    """Write a leg that reaches down through the end of a bar as the leg standing on
    the bar, the bar running under it: where a leg and a bar start at one height, the
    leg the taller, and the bar starts along a1 or a2 where the leg ends (or ends where
    it starts), the leg's bottom rises by the bar's thickness and the bar takes in the
    leg's width at that end (or at both ends, for a bar between two copies of a leg
    loop); kept when the drawing is the same.  Templates stand their legs on the bars
    (a table's legs on a bottom frame), so no label changes by it.
    (B, K, 3, 8) -> same."""
    B, K = blocks.shape[:2]
    dev = blocks.device
    blocks = blocks.clone()
    rows = blocks.view(B, -1, C.ROW_WIDTH)
    tok, h, t = rows[..., 0], rows[..., 1], rows[..., 4]
    pair = ((tok == C.ID_LEG_CUBOID)[:, :, None] & (tok == C.ID_HORIZONTAL_BAR)[:, None, :]
            & (h[:, :, None] == h[:, None, :]) & (t[:, :, None] > t[:, None, :]))  # (B, leg, bar)
    cands, owner = [], []
    for axis in (1, 2):  # a1, a2: start column 1 + axis, extent column 4 + axis
        sl, rl = rows[..., 1 + axis], rows[..., 4 + axis]
        starts = pair & (sl[:, None, :] == (sl + rl)[:, :, None])  # the bar starts where the leg ends
        ends = pair & ((sl + rl)[:, None, :] == sl[:, :, None])  # the bar ends where the leg starts
        for hit, grow in ((starts, (1, 0)), (starts, (1, 1)), (ends, (0, 1))):  # (at the start, at the end)
            b, i, j = hit.nonzero(as_tuple=True)
            if not len(b):
                continue
            n = torch.arange(len(b), device=dev)
            c = rows[b].clone()
            w = rows[b, i, 4 + axis]
            c[n, i, 1] += rows[b, j, 4]
            c[n, i, 4] -= rows[b, j, 4]
            c[n, j, 1 + axis] -= grow[0] * w
            c[n, j, 4 + axis] += (grow[0] + grow[1]) * w
            cands.append(c.view(-1, K, C.NUM_STEPS, C.ROW_WIDTH))
            owner.append(b)
    if not cands:
        return blocks
    cand, own = torch.cat(cands), torch.cat(owner)
    cand[..., 1:] = cand[..., 1:].clamp(C.ARG_MIN, C.ARG_MAX)
    return _keep_first_same(blocks, cand, own, drawn, size=size)


@torch.no_grad()
def grid_rear_posts(blocks: torch.Tensor, *, size: int = C.GRID_SIZE,
                    drawn: torch.Tensor | None = None) -> torch.Tensor:
    """Write rear legs that run up as back posts, beside a back as wide as the gap
    between them, as the 2 x 2 grid of legs under a back as wide as the legs, keeping
    the drawing: where the posts are as thick as the back and end where it ends, the two
    chairs are the same voxels.

    For two loops ``[T, Leg]`` of one translation whose legs differ only in a1 and
    height, and a plain Back statement, the program with one grid block (the shorter
    legs, stepped along a1 to the other loop's) in place of the first loop, the second
    loop dropped, and the back widened to the legs' outer faces along a2 is tried; the
    first that draws the same is kept.  (B, K, 3, 8) -> same.
    """
    from img2prog.executor.symbolic import execute

    B, K = blocks.shape[:2]
    blocks = blocks.clone()
    tok = blocks[..., 0]
    loops = (tok[:, :, 0] == C.ID_TRANSLATE) & (tok[:, :, 1] == C.ID_LEG_CUBOID) & (tok[:, :, 2] == C.ID_VACANT)
    backs = (tok[:, :, 0] == C.ID_BACK) & (tok[:, :, 1] == C.ID_VACANT)
    shapes = ((loops.sum(1) >= 2) & backs.any(1)).nonzero(as_tuple=True)[0]
    if not len(shapes):
        return blocks
    drawn = execute(blocks[shapes], size=size) if drawn is None else drawn[shapes]
    cands, owner = [], []
    same_but = torch.tensor([1, 1, 0, 1, 0, 1, 1, 1], dtype=torch.bool)  # a1 and t may differ
    for q, b in enumerate(shapes.tolist()):
        prog = blocks[b]
        ks = loops[b].nonzero(as_tuple=True)[0].tolist()
        for x, f in enumerate(ks):
            for r in ks[x + 1:]:
                lf, lr = prog[f, 1], prog[r, 1]
                if not torch.equal(prog[f, 0], prog[r, 0]) or not torch.equal(lf[same_but], lr[same_but]):
                    continue
                if lf[2] == lr[2]:
                    continue
                leg = (lf if lf[4] <= lr[4] else lr).clone()
                leg[2] = min(lf[2], lr[2])
                step = abs(int(lf[2]) - int(lr[2]))
                du = int(prog[f, 0, 4])
                for kb in backs[b].nonzero(as_tuple=True)[0].tolist():
                    c = prog.clone()
                    c[f] = torch.stack([torch.tensor([C.ID_TRANSLATE, 2, 0, step, 0, 0, 0, 0]), prog[f, 0], leg])
                    c[kb, 0, 3], c[kb, 0, 6] = leg[3], du + leg[6]  # the back out to the legs' outer faces
                    cands.append(_without(c[None], torch.zeros(1, dtype=torch.long), torch.tensor([r]))[0])
                    owner.append(q)
    if not cands:
        return blocks
    cand = torch.stack(cands).to(blocks.device)
    own = torch.tensor(owner, device=blocks.device)
    ok = _draws_as(cand, drawn[own], size=size)
    first = first_best(ok.float(), own, torch.zeros(len(shapes), device=blocks.device))
    won = (first < len(cand)).nonzero(as_tuple=True)[0]
    blocks[shapes[won]] = cand[first[won]]
    return blocks


@torch.no_grad()
def square_discs(blocks: torch.Tensor, *, size: int = C.GRID_SIZE,
                 drawn: torch.Tensor | None = None) -> torch.Tensor:
    """Write a disc whose rim other parts hide (a circle base between side panels) as
    the square of its arguments (:data:`C.SQUARE_OF_DISC`), keeping the drawing: no
    input tells the two apart.  (B, K, 3, 8) -> same."""
    return _rewrite_kept(blocks, C.SQUARE_OF_DISC, None, size=size, drawn=drawn)


@torch.no_grad()
def nest_shifted_copies(blocks: torch.Tensor, *, size: int = C.GRID_SIZE,
                        drawn: torch.Tensor | None = None) -> torch.Tensor:
    """Write two blocks that draw the same part, or the same translation loop of it,
    one shifted along one axis from the other, as a translation loop of two copies over
    the lower one (two pairs of legs, one behind the other: the 2 x 2 grid of legs).
    The earlier block becomes the loop and the later one goes, kept when the drawing is
    the same; repeats while a shape changes.  (B, K, 3, 8) -> same."""
    K, dev = blocks.shape[1], blocks.device
    pair = torch.ones(K, K, dtype=torch.bool, device=dev).triu(1)

    def propose(sub: torch.Tensor):
        tok = sub[..., 0]
        part_id = (tok != C.ID_VACANT) & (tok != C.ID_TRANSLATE) & (tok != C.ID_ROTATE)
        plain = part_id[..., 0] & (tok[..., 1] == C.ID_VACANT)
        looped = (tok[..., 0] == C.ID_TRANSLATE) & part_id[..., 1] & (tok[..., 2] == C.ID_VACANT)
        part = torch.where(looped[..., None], sub[:, :, 1], sub[:, :, 0])  # (B, K, 8)
        head = torch.where(looped[..., None], sub[:, :, 0], 0)
        d = part[:, None, :, 1:4] - part[:, :, None, 1:4]  # (B, i, j, 3): j's position less i's
        seg = part[..., 0] == C.ID_LINE  # a segment's second end point moves too
        rest = part[:, :, None, 4:] == part[:, None, :, 4:]
        moved = (part[:, None, :, 4:7] - part[:, :, None, 4:7]) == d
        rest[..., :3] |= seg[:, :, None, None] & moved
        ok = (plain | looped)[:, :, None] & (plain | looped)[:, None, :] & pair
        ok &= (head[:, :, None] == head[:, None, :]).all(-1) & (part[:, :, None, 0] == part[:, None, :, 0])
        ok &= rest.all(-1) & ((d != 0).sum(-1) == 1)
        s, i, j = ok.nonzero(as_tuple=True)
        if not len(s):
            return None
        step = d[s, i, j]
        up = step.sum(-1) > 0  # the lower copy is the loop's first
        low = torch.where(up, i, j)
        n = torch.arange(len(s), device=dev)
        c = sub[s].clone()
        c[n, i] = 0
        c[n, i, 0, 0], c[n, i, 0, 1] = C.ID_TRANSLATE, 2
        c[n, i, 0, 2:5] = step.abs()
        lp = looped[s, i]
        c[n, i, 1] = torch.where(lp[:, None], head[s, i], part[s, low])
        c[n, i, 2] = torch.where(lp[:, None], part[s, low], 0)
        return _without(c, n, j), s

    return _until_none_same(blocks, propose, size=size, drawn=drawn, rounds=K)


@torch.no_grad()
def merge_touching_copies(blocks: torch.Tensor, *, size: int = C.GRID_SIZE,
                          drawn: torch.Tensor | None = None) -> torch.Tensor:
    """Write a translation loop whose copies touch or overlap, stepping along one axis
    either way, as the one part they draw (a back 19 wide and its copy one voxel on:
    the back 20 wide), where that draws the same: the part's extent along the axis
    grows by the loop's span, from a face (a corner-anchored extent, a height) or about
    its centre (a centred one).  Either step of a ``[T, T, P]`` block may be the one:
    the other stays, as ``[T, P, 0]``.  Templates step their loops' copies apart.
    (B, K, 3, 8) -> same."""
    from img2prog.executor.symbolic import execute

    B, K = blocks.shape[:2]
    blocks = blocks.clone()
    tok = blocks[..., 0]
    loop = tok == C.ID_TRANSLATE
    single = loop[..., 0] & (tok[..., 2] == C.ID_VACANT) & _id_mask(tok[..., 1], _BOXES)
    nested = loop[..., 0] & loop[..., 1] & _id_mask(tok[..., 2], _BOXES)
    # (b, k, s): step s of block k is the loop to merge; the part sits at step 1 or 2
    sb, sk = single.nonzero(as_tuple=True)
    nb, nk = nested.nonzero(as_tuple=True)
    b, k = torch.cat([sb, nb, nb]), torch.cat([sk, nk, nk])
    s = torch.cat([torch.zeros_like(sb), torch.zeros_like(nb), torch.ones_like(nb)])
    body = torch.where(tok[b, k, 2] == C.ID_VACANT, 1, 2)
    off = blocks[b, k, s, 2:5]
    one_axis = (off != 0).sum(-1) == 1
    b, k, s, body, off = b[one_axis], k[one_axis], s[one_axis], body[one_axis], off[one_axis]
    if not len(b):
        return blocks
    drawn = execute(blocks, size=size) if drawn is None else drawn
    n = torch.arange(len(b), device=blocks.device)
    axis = (off != 0).long().argmax(1)
    step = off.gather(1, axis[:, None])[:, 0]
    box = _tilted_bounds(blocks[b, k, body][:, None])[:, 0]  # (n, 6) the part's box, reference units
    extent = box[n, 3 + axis] - box[n, axis]
    touch = step.abs() <= extent  # not copies apart that other parts join
    b, k, s, body, axis, step = b[touch], k[touch], s[touch], body[touch], axis[touch], step[touch]
    n = n[:len(b)]
    if not len(b):
        return blocks
    span = (blocks[b, k, s, 1] - 1) * step  # (n - 1) * d, signed
    rest = blocks[b, k, 1 - s]  # a nested block's other step
    cands, owner = [], []
    for centred in (0, 1):
        part = blocks[b, k, body].clone()
        if centred:
            part[n, 1 + axis] += span // 2
            part[n, 4 + axis] += span.abs() // 2
        else:
            part[n, 1 + axis] += span.clamp(max=0)  # copies stepping down start lower
            part[n, 4 + axis] += span.abs()
        part[:, 1:] = part[:, 1:].clamp(C.ARG_MIN, C.ARG_MAX)
        cand = blocks[b].clone()
        cand[n, k] = 0
        lone = body == 1
        cand[n[lone], k[lone], 0] = part[lone]
        cand[n[~lone], k[~lone], 0] = rest[~lone]
        cand[n[~lone], k[~lone], 1] = part[~lone]
        keep = (span % 2 == 0) | (centred == 0)
        cands.append(cand[keep])
        owner.append(b[keep])
    cand, owner = torch.cat(cands), torch.cat(owner)
    won, pick = _first_same(cand, owner, drawn[owner], B, size=size)
    blocks[won] = cand[pick]
    return blocks


@torch.no_grad()
def straighten_steps(blocks: torch.Tensor, *, size: int = C.GRID_SIZE, rounds: int = C.SETTLE_ROUNDS,
                     drawn: torch.Tensor | None = None) -> torch.Tensor:
    """Write a translation loop stepping along two or three axes at once, where one of
    its components only moves ends that other parts hide, as the loop without that
    component: the part's extent along that axis is then the first copy's, the last
    one's, their overlap or their union (position and extent as the part's ID writes
    them: from a face or about its centre), whichever draws the same (a bar between
    legs, written one voxel longer at each end, the copies stepping along it by one).
    Templates step along one axis.  Either step of a ``[T, T, P]`` block may be the
    one.  (B, K, 3, 8) -> same."""
    # (position, extent) changes in half spans: the first copy, the last, their overlap
    # and their union, from a face stepping up or down, and about a centre
    moves = ((0, 0), (2, 0), (2, -2), (0, 2), (0, -2), (2, 2), (1, -1), (1, 1))
    used = torch.tensor(C.ARG_COUNTS, device=blocks.device)

    def propose(sub: torch.Tensor):
        tok = sub[..., 0]
        loop = tok[..., :2] == C.ID_TRANSLATE  # (M, K, 2): which steps are loops
        s, k, r = (loop & ((sub[..., :2, 2:5] != 0).sum(-1) >= 2)).nonzero(as_tuple=True)
        if not len(s):
            return None
        body = torch.where(tok[s, k, r + 1] == C.ID_TRANSLATE, r + 2, r + 1).clamp(max=C.NUM_STEPS - 1)
        pid = tok[s, k, body]
        ok = _id_mask(pid, _BOXES)
        s, k, r, body, pid = s[ok], k[ok], r[ok], body[ok], pid[ok]
        cands, owner = [], []
        for axis in range(3):
            span = (sub[s, k, r, 1] - 1) * sub[s, k, r, 2 + axis]  # the last copy's offset, signed
            sized = used[pid] >= 4 + axis  # the part has an extent slot of its own on this axis
            for dp, de in moves:
                keep = (span != 0) & ((span % 2 == 0) | (dp % 2 == 0))
                if de:
                    keep &= sized
                n = keep.nonzero(as_tuple=True)[0]
                c = sub[s[n]].clone()
                i = torch.arange(len(n), device=sub.device)
                c[i, k[n], r[n], 2 + axis] = 0
                c[i, k[n], body[n], 1 + axis] += dp * span[n] // 2
                c[i, k[n], body[n], 4 + axis] += de * span[n].abs() // 2
                c[..., 1:] = c[..., 1:].clamp(C.ARG_MIN, C.ARG_MAX)
                cands.append(c)
                owner.append(s[n])
        return torch.cat(cands), torch.cat(owner)

    return _until_none_same(blocks, propose, size=size, drawn=drawn, rounds=rounds)


@torch.no_grad()
def grid_diagonal_copies(blocks: torch.Tensor, *, size: int = C.GRID_SIZE,
                         drawn: torch.Tensor | None = None) -> torch.Tensor:
    """Write a loop of two copies stepping diagonally, ``u + v`` along two axes, with the
    same part drawn alone at the two other corners (``+u`` and ``+v``; for a
    corner-anchored box, any such box of its arguments), as the 2 x 2 grid of nested loops over the loop's part, where that
    draws the same (four chair beams written as a diagonal pair and two single beams;
    four legs as a diagonal pair and two beams: stream-25 shape 2410).  Templates write
    such grids as nested loops.
    (B, K, 3, 8) -> same."""
    K, dev = blocks.shape[1], blocks.device

    def propose(sub: torch.Tensor):
        tok = sub[..., 0]
        plain = (tok[..., 0] != C.ID_VACANT) & (tok[..., 0] < C.ID_TRANSLATE) & (tok[..., 1] == C.ID_VACANT)
        diag = (tok[..., 0] == C.ID_TRANSLATE) & (sub[..., 0, 1] == 2) & (tok[..., 2] == C.ID_VACANT)
        diag &= ((sub[..., 0, 2:5] != 0).sum(-1) == 2) & _id_mask(tok[..., 1], _BOXES)
        cands, owner = [], []
        for m, k in diag.nonzero().tolist():
            part, step = sub[m, k, 1], sub[m, k, 0, 2:5]
            axes = step.nonzero()[:, 0].tolist()
            u, v = torch.zeros(3, dtype=step.dtype, device=dev), torch.zeros(3, dtype=step.dtype, device=dev)
            u[axes[0]], v[axes[1]] = step[axes[0]], step[axes[1]]
            # a corner-anchored part's corners any such box of its arguments (legs written as beams)
            kin = (sub[m, :, 0, 0] == part[0]) | (_id_mask(sub[m, :, 0, 0], C.CORNER_CUBOIDS)
                                                  & (int(part[0]) in C.CORNER_CUBOIDS))
            same = plain[m] & kin & (sub[m, :, 0, 4:] == part[4:]).all(-1)
            at_u = same & (sub[m, :, 0, 1:4] == part[1:4] + u).all(-1)
            at_v = same & (sub[m, :, 0, 1:4] == part[1:4] + v).all(-1)
            if not (bool(at_u.any()) and bool(at_v.any())):
                continue
            i, j = int(at_u.nonzero()[0, 0]), int(at_v.nonzero()[0, 0])
            c = sub[m].clone()
            c[k] = 0
            c[k, 0, :2], c[k, 0, 2:5] = torch.tensor([C.ID_TRANSLATE, 2]), u
            c[k, 1, :2], c[k, 1, 2:5] = torch.tensor([C.ID_TRANSLATE, 2]), v
            c[k, 2] = part
            keep = [x for x in range(K) if x not in (i, j)]
            c = torch.cat([c[keep], torch.zeros(2, *c.shape[1:], dtype=c.dtype, device=dev)])
            cands.append(c)
            owner.append(m)
        if not cands:
            return None
        return torch.stack(cands), torch.tensor(owner, dtype=torch.long, device=dev)

    return _until_none_same(blocks, propose, size=size, drawn=drawn, rounds=2)


@torch.no_grad()
def long_beams_as_bars(blocks: torch.Tensor, *, size: int = C.GRID_SIZE,
                       drawn: torch.Tensor | None = None) -> torch.Tensor:
    """Write a chair beam :data:`C.LONG_BEAM` or more voxels long along a1 or a2 as the
    horizontal bar of the same box (templates draw beams 1-2 long: stream-27 shape 998).
    (B, K, 3, 8) -> same."""
    rows = blocks.view(blocks.shape[0], -1, C.ROW_WIDTH)
    long = torch.maximum(rows[..., 5], rows[..., 6]) >= C.LONG_BEAM
    return _rewrite_kept(blocks, {C.ID_CHAIR_BEAM: C.ID_HORIZONTAL_BAR}, None, size=size, drawn=drawn, where=long)


@torch.no_grad()
def thick_bars_as_sideboards(blocks: torch.Tensor, *, size: int = C.GRID_SIZE,
                             drawn: torch.Tensor | None = None) -> torch.Tensor:
    """Write a horizontal bar :data:`C.THICK_BAR` or more voxels thick as the sideboard of
    the same box, where one draws the same (a sideboard's a1 extent is centred, so an odd
    one takes in a hidden voxel at one end).  (B, K, 3, 8) -> same."""
    from img2prog.executor.symbolic import execute

    B, K = blocks.shape[:2]
    blocks = blocks.clone()
    rows = blocks.view(B, -1, C.ROW_WIDTH)
    b, r = ((rows[..., 0] == C.ID_HORIZONTAL_BAR) & (rows[..., 4] >= C.THICK_BAR)).nonzero(as_tuple=True)
    if not len(b):
        return blocks
    drawn = execute(blocks, size=size) if drawn is None else drawn
    cands, owner = [], []
    for grow_low in (0, 1):  # an odd extent [s1, s1 + r1) grows at its high end, or its low one
        cand = rows[b].clone()
        n = torch.arange(len(b), device=blocks.device)
        row = cand[n, r]
        odd = row[:, 5] % 2
        half = (row[:, 5] + odd) // 2
        row[:, 0] = C.ID_SIDEBOARD
        row[:, 2] = row[:, 2] - odd * grow_low + half
        row[:, 5] = half
        cand[n, r] = row
        keep = (odd == 1) | (grow_low == 0)  # an even extent has one form
        cands.append(cand[keep])
        owner.append(b[keep])
    cand = torch.cat(cands).view(-1, K, C.NUM_STEPS, C.ROW_WIDTH)
    owner = torch.cat(owner)
    won, pick = _first_same(cand, owner, drawn[owner], B, size=size)
    blocks[won] = cand[pick]
    return blocks


@torch.no_grad()
def seats_beside_arm_panels(blocks: torch.Tensor, *, size: int = C.GRID_SIZE,
                            drawn: torch.Tensor | None = None) -> torch.Tensor:
    """Split a thick centred square (a top square or a support cuboid, drawn alone)
    beside which a pair of arm panels (a sideboard in a loop of two copies along a2,
    mirrored about the square's centre) starts inside its height and sticks out past
    its a2 sides: below the panels' bottom it is the support, beside them the seat, a
    top rectangle as wide in a2 as the panels' outer faces, and the panels start on
    the seat -- where the drawing stays.  Templates build a club chair so (a seat wider
    than its support, arm panels from the seat up, once :func:`raise_hidden_bottoms`
    has run); a generator may write the support up through the seat and the panels
    down beside it.  Panels starting at the bottom of a top square above the floor,
    on no part as wide as they are, leave no support: the square is the seat (stream-24
    shape 930).  Else needs a vacant block.
    (B, K, 3, 8) -> same."""
    blocks = blocks.clone()
    head, body = blocks[:, :, 0], blocks[:, :, 1]  # (B, K, 8) each
    square = _id_mask(head[..., 0], {C.ID_TOP_SQUARE, C.ID_SUPPORT_CUBOID})
    pair = ((head[..., 0] == C.ID_TRANSLATE) & (head[..., 1] == 2) & (head[..., 2] == 0) & (head[..., 3] == 0)
            & (head[..., 4] > 0) & (body[..., 0] == C.ID_SIDEBOARD) & (blocks[:, :, 2, 0] == C.ID_VACANT))
    room = (head[..., 0] == C.ID_VACANT).any(1)
    b, i, j = (square[:, :, None] & pair[:, None, :]).nonzero(as_tuple=True)
    sq, arm, step = head[b, i], body[b, j], head[b, j, 4]
    top, outer = sq[:, 1] + sq[:, 4], sq[:, 3] - arm[:, 3]  # the panels' outer a2 faces, about the centre
    # no support below the panels (a seat on the floor or on a part as wide as the
    # panels, a sofa's cushion on its layer, is a template's with panels from its bottom)
    flush = (sq[:, 1] == arm[:, 1]) & (sq[:, 0] == C.ID_TOP_SQUARE)
    flush &= ~_on_floor_or_wide(blocks, b, sq[:, 1], 2, sq[:, 3] - outer, sq[:, 3] + outer)
    ok = ((((sq[:, 1] < arm[:, 1]) & room[b]) | flush) & (arm[:, 1] < top) & (arm[:, 1] + arm[:, 4] > top)
          & (outer > sq[:, 5]) & (arm[:, 3] + step + arm[:, 6] - sq[:, 3] == outer)  # mirrored
          & (arm[:, 3] + arm[:, 6] >= sq[:, 3] - sq[:, 5]))  # reaching the square's side
    b, i, j, sq, arm, top, outer, flush = (x[ok] for x in (b, i, j, sq, arm, top, outer, flush))
    if not len(b):
        return blocks
    low, seat, raised = sq.clone(), sq.clone(), arm.clone()
    low[:, 0], low[:, 4] = C.ID_SUPPORT_CUBOID, arm[:, 1] - sq[:, 1]
    seat[:, 0], seat[:, 1], seat[:, 4], seat[:, 6] = C.ID_TOP_RECTANGLE, arm[:, 1], top - arm[:, 1], outer
    raised[:, 1], raised[:, 4] = top, arm[:, 1] + arm[:, 4] - top
    cand = blocks[b].clone()
    n = torch.arange(len(b), device=blocks.device)
    cand[n, i, 0] = torch.where(flush[:, None], seat, low)
    split = (~flush).nonzero(as_tuple=True)[0]
    vacant = (cand[split, :, 0, 0] == C.ID_VACANT).long().argmax(1)  # the first vacant block
    cand[split, vacant, 0] = seat[split]
    cand[n, j, 1] = raised
    return _keep_first_same(blocks, cand, b, drawn, size=size)


@torch.no_grad()
def seats_under_backs_as_tops(blocks: torch.Tensor, *, size: int = C.GRID_SIZE,
                              drawn: torch.Tensor | None = None) -> torch.Tensor:
    """Write the one support drawn alone in a program with no top, whose top face a back
    stands on, as the top of the same arguments (:data:`C.TOP_OF_SUPPORT`): a thick seat
    between arm panels that a network wrote as a support (of 12,000 labels of six
    categories, none has a back on a support and no top).  (B, K, 3, 8) -> same."""
    rows = blocks.view(blocks.shape[0], -1, C.ROW_WIDTH)
    ids = rows[..., 0]
    sup = _id_mask(ids, C.TOP_OF_SUPPORT)
    no_top = ~_id_mask(ids, set(C.TOP_OF_SUPPORT.values()) | {C.ID_TOP_RECTANGLE}).any(1, keepdim=True)
    alone = (torch.arange(rows.shape[1], device=blocks.device) % C.NUM_STEPS == 0)[None]  # a block's first row
    back_bottom = torch.where(ids == C.ID_BACK, rows[..., 1], C.ARG_MAX + 1)  # (B, R)
    backed = ((rows[..., 1] + rows[..., 4])[..., None] == back_bottom[:, None]).any(-1)
    where = sup & alone & backed & no_top & (sup.sum(1, keepdim=True) == 1)
    return _rewrite_kept(blocks, C.TOP_OF_SUPPORT, None, size=size, drawn=drawn, where=where)


@torch.no_grad()
def backs_between_posts_as_one(blocks: torch.Tensor, *, size: int = C.GRID_SIZE,
                               drawn: torch.Tensor | None = None) -> torch.Tensor:
    """Write a back flanked by a pair of posts of its height and thickness as the one
    back they draw: a translation loop of two leg cuboids stepping along a2 only, each
    copy spanning the back's a0 and a1 extents, the copies touching or overlapping the
    untilted back's two a2 ends; the back widens to the three spans and the loop goes,
    kept when the drawing is the same (a back written as two posts and a narrower back:
    stream-12 shape 2004, stream-14 2596).  (B, K, 3, 8) -> same."""
    if not len(blocks):
        return blocks.clone()
    first, second = blocks[:, :, 0], blocks[:, :, 1]  # (B, K, 8)
    posts = ((first[..., 0] == C.ID_TRANSLATE) & (first[..., 1] == 2) & (first[..., 2] == 0) & (first[..., 3] == 0)
             & (first[..., 4] > 0) & (second[..., 0] == C.ID_LEG_CUBOID) & (blocks[:, :, 2, 0] == C.ID_VACANT))
    back = (first[..., 0] == C.ID_BACK) & (first[..., 7] == 0) & (second[..., 0] == C.ID_VACANT)
    leg, bk = second[:, :, None], first[:, None, :]  # (B, Kpost, 1, 8) against (B, 1, Kback, 8)
    same = (leg[..., [1, 2, 4, 5]] == bk[..., [1, 2, 4, 5]]).all(-1)  # h, a1 start, t, r1
    lo, r, step = leg[..., 3], leg[..., 6], first[:, :, None, 4]  # the first copy [lo, lo + r), the second + step
    b_lo, b_hi = bk[..., 3], bk[..., 3] + bk[..., 6]
    joined = (lo <= b_lo) & (b_lo <= lo + r) & (b_hi >= lo + step) & (b_hi <= lo + step + r)
    b, kp, kb = (posts[:, :, None] & back[:, None, :] & same & joined).nonzero(as_tuple=True)
    if not len(b):
        return blocks.clone()
    cand = blocks[b].clone()
    n = torch.arange(len(b), device=blocks.device)
    row = cand[n, kb, 0]
    row[:, 3] = second[b, kp, 3]
    row[:, 6] = first[b, kp, 4] + second[b, kp, 6]
    cand[n, kb, 0] = row
    cand = _without(cand, n, kp)
    return _keep_first_same(blocks, cand, b, drawn, size=size)


@torch.no_grad()
def rear_legs_up_as_posts(blocks: torch.Tensor, *, size: int = C.GRID_SIZE,
                          drawn: torch.Tensor | None = None) -> torch.Tensor:
    """Write a chair's rear legs, the back's two sides and a pair of beams on them as
    the pair of rear posts they draw: a 2 x 2 grid of leg cuboids (stepping along a1,
    then a2), a loop of two chair beams with the grid's a2 step standing over its rear
    legs (their a1, a2 and spans), and a plain untilted back of the rear legs' a1 and
    depth from the first rear leg's a2 start to the second's end, ending where the
    beams begin; the grid's rear copies become posts up to the beams' top, the beams
    go, and the back narrows to between the posts -- kept when the drawing is the same
    (held-out chairs 4874 of stream 35000003, 1841 and 2889 of 39000003, 1389 of
    40000003, budget pair).  (B, K, 3, 8) -> same."""
    if not len(blocks):
        return blocks.clone()
    first, second, third = blocks[:, :, 0], blocks[:, :, 1], blocks[:, :, 2]  # (B, K, 8)
    grid = ((first[..., 0] == C.ID_TRANSLATE) & (first[..., 1] == 2) & (first[..., 2] == 0) & (first[..., 3] > 0)
            & (first[..., 4] == 0) & (second[..., 0] == C.ID_TRANSLATE) & (second[..., 1] == 2)
            & (second[..., 2] == 0) & (second[..., 3] == 0) & (second[..., 4] > 0)
            & (third[..., 0] == C.ID_LEG_CUBOID))
    beams = ((first[..., 0] == C.ID_TRANSLATE) & (first[..., 1] == 2) & (first[..., 2] == 0) & (first[..., 3] == 0)
             & (second[..., 0] == C.ID_CHAIR_BEAM) & (third[..., 0] == C.ID_VACANT))
    back = (first[..., 0] == C.ID_BACK) & (first[..., 7] == 0) & (second[..., 0] == C.ID_VACANT)
    b, kg, km, kb = (grid[:, :, None, None] & beams[:, None, :, None] & back[:, None, None, :]).nonzero(as_tuple=True)
    if not len(b):
        return blocks.clone()
    leg, d, step = third[b, kg], first[b, kg, 3], second[b, kg, 4]
    beam, bk = second[b, km], first[b, kb]
    rear = leg[:, 2] + d
    ok = ((first[b, km, 4] == step) & (beam[:, 2] == rear) & (beam[:, 3] == leg[:, 3]) & (beam[:, 5] == leg[:, 5])
          & (beam[:, 6] == leg[:, 6]) & (beam[:, 1] > leg[:, 1] + leg[:, 4]) & (step > leg[:, 6])
          & (bk[:, 2] == rear) & (bk[:, 5] == leg[:, 5]) & (bk[:, 1] + bk[:, 4] == beam[:, 1])
          & (bk[:, 3] == leg[:, 3]) & (bk[:, 3] + bk[:, 6] == leg[:, 3] + step + leg[:, 6]))
    b, kg, km, kb, leg, beam, rear, step = (x[ok] for x in (b, kg, km, kb, leg, beam, rear, step))
    if not len(b):
        return blocks.clone()
    n = torch.arange(len(b), device=blocks.device)
    cand = blocks[b].clone()
    cand[n, kg] = torch.stack([second[b, kg], leg, torch.zeros_like(leg)], 1)  # the front legs
    post = leg.clone()
    post[:, 2], post[:, 4] = rear, beam[:, 1] + beam[:, 4] - leg[:, 1]
    cand[n, km, 1] = post
    cand[n, kb, 0, 3] = leg[:, 3] + leg[:, 6]
    cand[n, kb, 0, 6] = step - leg[:, 6]
    return _keep_first_same(blocks, cand, b, drawn, size=size)


_FLANK_IDS = frozenset(C.CORNER_CUBOIDS | {C.ID_SIDEBOARD})
"""The parts :func:`tops_between_flanks_as_one` takes as a seat's flanks."""


@torch.no_grad()
def tops_between_flanks_as_one(blocks: torch.Tensor, *, size: int = C.GRID_SIZE,
                               drawn: torch.Tensor | None = None) -> torch.Tensor:
    """Write a seat flanked by a pair of boxes of its height and depth as the one
    rectangle they draw: a plain square or rectangle top and a translation loop of two
    boxes (:data:`_FLANK_IDS`) stepping along a1 or a2 only, each copy within the top's
    extent across the step (a back may hide the rest: stream-25 shape 1169) and in a0
    spanning its top face and at least its bottom one, each copy touching or
    overlapping the top along the step, the three spanning an even length; the top
    becomes the rectangle of the three and the loop goes, or where the copies reach
    lower, ends at the seat's bottom face -- kept when the drawing is the same (a
    chair's seat written as a square and two side panels or bars: stream-4 shape 2401
    of a narrow generator pair; as a square between side panels standing up to its top
    face: stream-23 shapes 955, 3130 and 4395; as a square a bar narrower, a pair of
    bars with one copy inside it and one beside it: stream-22 shape 2937, stream-34
    shape 3022; templates put arms above the seat, never beside it).
    (B, K, 3, 8) -> same."""
    from img2prog.executor.symbolic import row_bounds

    if not len(blocks):
        return blocks.clone()
    B, K = blocks.shape[:2]
    first, second = blocks[:, :, 0], blocks[:, :, 1]  # (B, K, 8)
    top = ((first[..., 0] == C.ID_TOP_SQUARE) | (first[..., 0] == C.ID_TOP_RECTANGLE)) & (second[..., 0] == C.ID_VACANT)
    pair = ((first[..., 0] == C.ID_TRANSLATE) & (first[..., 1] == 2) & (first[..., 2] == 0)
            & ((first[..., 3] == 0) != (first[..., 4] == 0)) & _id_mask(second[..., 0], _FLANK_IDS)
            & (blocks[:, :, 2, 0] == C.ID_VACANT))
    b, kt, kp = (top[:, :, None] & pair[:, None, :]).nonzero(as_tuple=True)
    if not len(b):
        return blocks.clone()
    tb = row_bounds(first[b, kt])  # (n, 6) [lo0, lo1, lo2, hi0, hi1, hi2]
    pb = row_bounds(second[b, kp])
    axis = torch.where(first[b, kp, 3] != 0, 1, 2)  # the step's axis
    step = first[b, kp, 2 + axis]
    n = torch.arange(len(b), device=blocks.device)
    across = 3 - axis
    same = (pb[:, 0] <= tb[:, 0]) & (tb[:, 3] == pb[:, 3])
    # across the step within the top's extent: what else stands there may hide the rest
    same &= (tb[n, across] <= pb[n, across]) & (pb[n, 3 + across] <= tb[n, 3 + across])
    lo0, hi0 = pb[n, axis], pb[n, 3 + axis]  # the first copy; the second is shifted by step
    t_lo, t_hi = tb[n, axis], tb[n, 3 + axis]
    # each copy touches or overlaps the top along the step: the three span one interval
    joined = (step > 0) & (lo0 <= t_hi) & (t_lo <= hi0) & (lo0 + step <= t_hi) & (t_lo <= hi0 + step)
    u_lo, u_hi = torch.minimum(lo0, t_lo), torch.maximum(hi0 + step, t_hi)
    ok = (same & joined & ((u_hi - u_lo) % 2 == 0)).nonzero(as_tuple=True)[0]
    if not len(ok):
        return blocks.clone()
    b, kt, kp, axis, tb, pb, step = b[ok], kt[ok], kp[ok], axis[ok], tb[ok], pb[ok], step[ok]
    u_lo, u_hi = u_lo[ok], u_hi[ok]
    n = torch.arange(len(ok), device=blocks.device)
    lo, hi = tb[:, :3] - C.CENTER, tb[:, 3:] - C.CENTER  # the three's box: the top's, along the step theirs
    lo[n, axis] = u_lo - C.CENTER
    hi[n, axis] = u_hi - C.CENTER
    row = torch.zeros(len(ok), C.ROW_WIDTH, dtype=blocks.dtype, device=blocks.device)
    row[:, 0], row[:, 1], row[:, 4] = C.ID_TOP_RECTANGLE, lo[:, 0], hi[:, 0] - lo[:, 0]
    row[:, 2], row[:, 5] = (lo[:, 1] + hi[:, 1]) // 2, (hi[:, 1] - lo[:, 1]) // 2
    row[:, 3], row[:, 6] = (lo[:, 2] + hi[:, 2]) // 2, (hi[:, 2] - lo[:, 2]) // 2
    cand = blocks[b].clone()
    cand[n, kt, 0] = row
    below = pb[:, 0] < tb[:, 0]  # copies reaching under the seat keep that part
    cand[n[below], kp[below], 1, 4] = (tb[below, 0] - pb[below, 0]).to(blocks.dtype)
    gone = (~below).nonzero(as_tuple=True)[0]
    cand[gone] = _without(cand, gone, kp[gone])
    return _keep_first_same(blocks, cand, b, drawn, size=size)


@torch.no_grad()
def bars_between_beams_as_one(blocks: torch.Tensor, *, size: int = C.GRID_SIZE,
                              drawn: torch.Tensor | None = None) -> torch.Tensor:
    """Write a bar with a pair of beams at its two ends as the one bar they draw: a
    corner-anchored box (drawn alone or in a loop) and a block of chair beams with the
    same loops and one more, two copies stepping along a1 or a2 only, each copy of
    the bar's extent in a0 and across the step, each touching or overlapping the bar
    along the step and one reaching past it; the bar spans the three and the beams
    go, kept when the drawing is the same (an arm's bar between the seat's beams
    written as a shorter bar and the beams at its ends: stream-22 shape 3547,
    stream-23 852; with one beam inside it: stream-27 2536).  (B, K, 3, 8) -> same."""
    from img2prog.executor.symbolic import row_bounds

    if not len(blocks):
        return blocks.clone()
    tok = blocks[..., 0]  # (B, K, 3)
    loop = tok == C.ID_TRANSLATE
    n_loops = loop.long().sum(2)
    body = blocks.gather(2, n_loops[..., None, None].expand(-1, -1, 1, C.ROW_WIDTH))[:, :, 0]  # (B, K, 8)
    boxy = _id_mask(body[..., 0], C.CORNER_CUBOIDS) & (loop.long().cumsum(2)[..., -1] == n_loops)
    # beams only: templates write a bar between two bars of a frame (a table's stretcher)
    bar, beams = boxy & (n_loops <= 1), (body[..., 0] == C.ID_CHAIR_BEAM) & (n_loops >= 1)
    b, kb, km = (bar[:, :, None] & beams[:, None, :] & (n_loops[:, None, :] == n_loops[:, :, None] + 1)).nonzero(
        as_tuple=True)
    if not len(b):
        return blocks.clone()
    dev = blocks.device
    # the beams' step x (0 or 1) is the pair; their other step, if any, is the bar's loop
    x = torch.arange(2, device=dev).repeat(len(b))
    b, kb, km = b.repeat_interleave(2), kb.repeat_interleave(2), km.repeat_interleave(2)
    looped = n_loops[b, kb] == 1
    pair = blocks[b, km, x]
    same = torch.where(looped, (blocks[b, km, 1 - x] == blocks[b, kb, 0]).all(-1), x == 0)
    u = pair[:, 2:5]
    axis = torch.where(u[:, 1] != 0, 1, 2)  # the step's axis
    n = torch.arange(len(b), device=dev)
    step = u[n, axis]
    ok = same & (pair[:, 0] == C.ID_TRANSLATE) & (pair[:, 1] == 2) & (u[:, 0] == 0) & ((u[:, 1:] != 0).sum(1) == 1)
    ok &= step > 0
    tb, mb = row_bounds(body[b, kb]), row_bounds(body[b, km])
    across = 3 - axis
    ok &= (tb[:, 0] == mb[:, 0]) & (tb[:, 3] == mb[:, 3])
    ok &= (tb[n, across] == mb[n, across]) & (tb[n, 3 + across] == mb[n, 3 + across])
    lo, hi, t_lo, t_hi = mb[n, axis], mb[n, 3 + axis], tb[n, axis], tb[n, 3 + axis]
    # each copy touching or overlapping the bar, one of them reaching past it
    ok &= (lo <= t_hi) & (hi >= t_lo) & (lo + step <= t_hi) & (hi + step >= t_lo) & ((lo < t_lo) | (hi + step > t_hi))
    ok = ok.nonzero(as_tuple=True)[0]
    if not len(ok):
        return blocks.clone()
    b, kb, km, axis, step = b[ok], kb[ok], km[ok], axis[ok], step[ok]
    new_lo, new_hi = torch.minimum(lo[ok], t_lo[ok]), torch.maximum(hi[ok] + step, t_hi[ok])
    n = torch.arange(len(ok), device=dev)
    cand = blocks[b].clone()
    i = n_loops[b, kb]
    cand[n, kb, i, 1 + axis] = body[b, kb, 1 + axis] + new_lo - t_lo[ok]  # the start face moves as the bounds do
    cand[n, kb, i, 4 + axis] = new_hi - new_lo
    cand = _without(cand, n, km)
    owner = b
    return _keep_first_same(blocks, cand, owner, drawn, size=size)


def _on_floor_or_wide(blocks: torch.Tensor, b: torch.Tensor, bottom: torch.Tensor, axis: int,
                      lo: torch.Tensor, hi: torch.Tensor) -> torch.Tensor:
    """(n,) bool: whether a face at a0 ``bottom`` (reference units, (n,)) of program ``b``
    of ``blocks`` (B, K, 3, 8) is the program's floor, or has a part standing under it
    (its top face there) that spans ``[lo, hi)`` along ``axis`` (1 or 2): where templates
    stand a seat with its back or arm panels beside it (a bed's mattress on the floor,
    a sofa's cushion on its layer), as their own programs."""
    from img2prog.executor.symbolic import row_bounds

    rows = blocks.view(blocks.shape[0], -1, C.ROW_WIDTH)[b]  # (n, R, 8)
    part = _id_mask(rows[..., 0], C.VERTICAL_EXTENTS)
    floor = torch.where(part, rows[..., 1], C.ARG_MAX + 1).amin(1)
    rb = row_bounds(rows.reshape(-1, C.ROW_WIDTH)).view(*rows.shape[:2], 6) - C.CENTER
    wide = part & (rb[..., 3] == bottom[:, None]) & (rb[..., axis] <= lo[:, None]) & (rb[..., 3 + axis] >= hi[:, None])
    return (bottom <= floor) | wide.any(1)


@torch.no_grad()
def seats_under_backs(blocks: torch.Tensor, *, size: int = C.GRID_SIZE,
                      drawn: torch.Tensor | None = None) -> torch.Tensor:
    """Write a back that starts at a seat's bottom face beside the seat's a1 end as a
    back standing on the seat, the seat reaching under it: a plain top square or
    rectangle and a back drawn alone of the same bottom face, taller than the seat,
    within its a2 extent, touching or overlapping one a1 end of it and reaching past;
    the seat's a1 extent grows to the back's far face (an even length: the seat is
    centred) and the back starts on the seat, kept when the drawing is the same (a
    seat stopping short of a back drawn down beside it: stream-26 shape 2513, stream-25
    1169).  Templates stand a chair's back on the seat; not a seat on the floor or on
    a part reaching under the back (:func:`_on_floor_or_wide`).  (B, K, 3, 8) -> same."""
    from img2prog.executor.symbolic import row_bounds

    if not len(blocks):
        return blocks.clone()
    dev = blocks.device
    head, alone = blocks[:, :, 0], blocks[:, :, 1, 0] == C.ID_VACANT
    top = alone & ((head[..., 0] == C.ID_TOP_SQUARE) | (head[..., 0] == C.ID_TOP_RECTANGLE))
    back = alone & (head[..., 0] == C.ID_BACK)
    b, kt, kb = (top[:, :, None] & back[:, None, :]).nonzero(as_tuple=True)
    if not len(b):
        return blocks.clone()
    seat, bk = head[b, kt], head[b, kb]
    tb = row_bounds(seat) - C.CENTER
    s1, hi1 = bk[:, 2], bk[:, 2] + bk[:, 5]
    ok = (bk[:, 1] == seat[:, 1]) & (bk[:, 4] > seat[:, 4])
    ok &= (tb[:, 2] <= bk[:, 3]) & (bk[:, 3] + bk[:, 6] <= tb[:, 5])
    high = (tb[:, 1] < s1) & (s1 <= tb[:, 4]) & (tb[:, 4] < hi1)  # the back at the seat's far a1 end
    low = (s1 < tb[:, 1]) & (tb[:, 1] <= hi1) & (hi1 < tb[:, 4])
    lo = torch.where(high, tb[:, 1], s1)
    hi = torch.where(high, hi1, tb[:, 4])
    ok &= (high | low) & ((hi - lo) % 2 == 0)
    ok &= ~_on_floor_or_wide(blocks, b, seat[:, 1], 1, s1, hi1)
    ok = ok.nonzero(as_tuple=True)[0]
    if not len(ok):
        return blocks.clone()
    b, kt, kb, seat, bk, tb, lo, hi = (x[ok] for x in (b, kt, kb, seat, bk, tb, lo, hi))
    r2 = tb[:, 5] - seat[:, 3]  # the seat's a2 radius
    new = seat.clone()
    new[:, 2], new[:, 5] = (lo + hi) // 2, (hi - lo) // 2
    square = new[:, 5] == r2
    new[:, 0] = torch.where(square, C.ID_TOP_SQUARE, C.ID_TOP_RECTANGLE)
    new[:, 6] = torch.where(square, 0, r2)
    raised = bk.clone()
    raised[:, 1], raised[:, 4] = bk[:, 1] + seat[:, 4], bk[:, 4] - seat[:, 4]
    cand = blocks[b].clone()
    n = torch.arange(len(b), device=dev)
    cand[n, kt, 0], cand[n, kb, 0] = new, raised
    return _keep_first_same(blocks, cand, b, drawn, size=size)


@torch.no_grad()
def order_column_roles(blocks: torch.Tensor, *, size: int = C.GRID_SIZE,
                       drawn: torch.Tensor | None = None) -> torch.Tensor:
    """Give the parts of a seat column their roles top down: where tops, supports and
    bases drawn alone (:data:`_COLUMN_KINDS`) stand in another order than top over
    support over base, the same roles go to them in that order, each as the ID of its
    shape (a disc stays a disc), kept when the drawing is the same (a base square
    written as the seat and the seat as a support over it: stream-25 shape 232; a
    support and the base under it with their IDs swapped: stream-26 4603).  Templates
    stack the column so.  (B, K, 3, 8) -> same."""
    if not len(blocks):
        return blocks.clone()
    dev = blocks.device
    head = blocks[:, :, 0]
    col = (blocks[:, :, 1, 0] == C.ID_VACANT) & _id_mask(head[..., 0], _COLUMN_IDS)
    role_of, kind_of, table = (t.to(dev) for t in (_COLUMN_ROLE, _COLUMN_KIND, _COLUMN_TABLE))
    ids = head[..., 0].clamp(0, C.VOCAB_SIZE - 1)
    role, bottom = role_of[ids], head[..., 1]
    # a pair out of order: the one of the higher role (nearer the top) standing lower
    bad = (col[:, :, None] & col[:, None, :] & (role[:, :, None] < role[:, None, :])
           & (bottom[:, :, None] < bottom[:, None, :])).flatten(1).any(1)
    cands, owner = [], []
    for b in bad.nonzero(as_tuple=True)[0].tolist():
        k = col[b].nonzero(as_tuple=True)[0]
        if not bool(((head[b, k, 2] == head[b, k[0], 2]) & (head[b, k, 3] == head[b, k[0], 3])).all()):
            continue  # one axis only
        by_height = k[torch.argsort(bottom[b, k], descending=True, stable=True)]
        new = table[kind_of[ids[b, by_height]], torch.sort(role[b, k]).values]
        if bool((new == 0).any()):
            continue  # a rectangle can only be a top
        cand = blocks[b].clone()
        cand[by_height, 0, 0] = new
        cands.append(cand)
        owner.append(b)
    if not cands:
        return blocks.clone()
    return _keep_first_same(blocks, torch.stack(cands), torch.tensor(owner, device=dev), drawn, size=size)


@torch.no_grad()
def thin_supports_as_bases(blocks: torch.Tensor, *, size: int = C.GRID_SIZE,
                           drawn: torch.Tensor | None = None) -> torch.Tensor:
    """Write a support drawn alone (not in a loop), :data:`C.THIN_SUPPORT` voxels thick
    or less, whose bottom is the program's lowest, as the base of the same arguments
    (:data:`C.BASE_OF_SUPPORT`) where the program has no base: a disc on the floor under
    a seat, which templates write as a base.  (B, K, 3, 8) -> same."""
    rows = blocks.view(blocks.shape[0], -1, C.ROW_WIDTH)
    ids = rows[..., 0]
    floor = torch.where(_id_mask(ids, C.VERTICAL_EXTENTS), rows[..., 1], C.ARG_MAX + 1).amin(1, keepdim=True)
    no_base = ~_id_mask(ids, {*C.BASE_OF_SUPPORT.values(), C.ID_BASE_LINE}).any(1, keepdim=True)
    alone = (torch.arange(rows.shape[1], device=blocks.device) % C.NUM_STEPS == 0)[None]  # a block's first row
    thin = (rows[..., 4] <= C.THIN_SUPPORT) & (rows[..., 1] == floor)
    return _rewrite_kept(blocks, C.BASE_OF_SUPPORT, None, size=size, drawn=drawn, where=thin & no_base & alone)


@torch.no_grad()
def trim_hidden_copies(blocks: torch.Tensor, *, size: int = C.GRID_SIZE, rounds: int = C.SETTLE_ROUNDS,
                       drawn: torch.Tensor | None = None) -> torch.Tensor:
    """Make translation loops one copy shorter while the drawing stays the same: a
    last copy outside the grid, or hidden in other parts, draws nothing.
    (B, K, 3, 8) -> same."""
    def propose(sub: torch.Tensor):
        rows = sub.view(len(sub), -1, C.ROW_WIDTH)
        s, r = ((rows[..., 0] == C.ID_TRANSLATE) & (rows[..., 1] > 1)).nonzero(as_tuple=True)
        if not len(s):
            return None
        cand = rows[s].clone()
        cand[torch.arange(len(s), device=sub.device), r, 1] -= 1
        return cand.view(-1, *sub.shape[1:]), s

    return _until_none_same(blocks, propose, size=size, drawn=drawn, rounds=rounds)


_SPAN_COLUMNS = ((1, 4, C.VERTICAL_EXTENTS), (2, 5, C.START_FACES_A1), (3, 6, C.START_FACES_A2))
"""Per axis a0, a1, a2: the columns of a part's start and span ``[s, s + r)`` along it,
and the statements written so."""


@torch.no_grad()
def retract_hidden_pair_ends(blocks: torch.Tensor, *, size: int = C.GRID_SIZE, rounds: int = C.SETTLE_ROUNDS,
                             drawn: torch.Tensor | None = None) -> torch.Tensor:
    """Pull in, both at once, the outer (or the inner) faces of a translation loop's two
    copies of a part, stepping along the axis of the part's span, where other parts hide
    them, keeping the drawing: two lockers reaching one voxel into the sideboards beside
    them.  Moving a face of the part alone moves it in both copies, and one of the two
    is bare; the step changes with it: ``(s + 1, r - 1)`` and ``u - 1`` pull in the outer
    faces of copies stepping up (``r - 1``, ``u + 1`` the inner ones; mirrored for copies
    stepping down).  Either loop of a ``[T, T, P]`` block may be the pair.
    (B, K, 3, 8) -> same."""
    def propose(sub: torch.Tensor):
        rows = sub.view(len(sub), -1, C.ROW_WIDTH)
        cands, owner = [], []
        for a, b, lr, br in _first_copies(sub):
            loop, part = rows[b, lr], rows[b, br]
            sc, rc, ids = _SPAN_COLUMNS[a]
            # two copies stepping along this axis alone, under translation loops only
            ok = (loop[:, 1] == 2) & ((loop[:, 2:5] != 0).sum(1) == 1) & (rows[b, br - br % C.NUM_STEPS, 0] == C.ID_TRANSLATE)
            ok &= _id_mask(part[:, 0], ids) & (part[:, rc] >= 2)
            d = loop[:, 2 + a]
            for outer in (True, False):
                moves_start = (d > 0) == outer  # the lower copy's low face: the start moves with it
                dd = torch.where(moves_start, d - 1, d + 1)
                on = ok & (dd != 0) & (dd >= C.ARG_MIN) & (dd <= C.ARG_MAX) & (part[:, sc] + moves_start.long() <= C.ARG_MAX)
                idx = on.nonzero(as_tuple=True)[0]
                cand = rows[b[idx]].clone()
                n = torch.arange(len(idx), device=sub.device)
                cand[n, br[idx], sc] += moves_start[idx].long()
                cand[n, br[idx], rc] -= 1
                cand[n, lr[idx], 2 + a] = dd[idx]
                cands.append(cand)
                owner.append(b[idx])
        if not sum(len(o) for o in owner):
            return None
        return torch.cat(cands).view(-1, *sub.shape[1:]), torch.cat(owner)

    return _until_none_same(blocks, propose, size=size, drawn=drawn, rounds=rounds)


@torch.no_grad()
def shrink_hidden_centred(blocks: torch.Tensor, *, size: int = C.GRID_SIZE, rounds: int = C.SETTLE_ROUNDS,
                          drawn: torch.Tensor | None = None) -> torch.Tensor:
    """Make a centred rectangle (:data:`C.CENTRED_RECTANGLES`) one voxel narrower on both
    sides of a1 or a2 (``r - 1``) while the drawing stays the same: a layer reaching
    into the sideboards at both its ends.  Its faces move in pairs, about its centre,
    so the one-face moves of :func:`retract_hidden_ends` never reach it.
    (B, K, 3, 8) -> same."""
    def propose(sub: torch.Tensor):
        rows = sub.view(len(sub), -1, C.ROW_WIDTH)
        rect = _id_mask(rows[..., 0], C.CENTRED_RECTANGLES)
        cands, owner = [], []
        for col in (5, 6):
            m, r = (rect & (rows[..., col] >= 2)).nonzero(as_tuple=True)
            cand = rows[m].clone()
            cand[torch.arange(len(m), device=sub.device), r, col] -= 1
            cands.append(cand)
            owner.append(m)
        if not sum(len(o) for o in owner):
            return None
        return torch.cat(cands).view(-1, *sub.shape[1:]), torch.cat(owner)

    return _until_none_same(blocks, propose, size=size, drawn=drawn, rounds=rounds)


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


def settle_programs(blocks: torch.Tensor, *, size: int = C.GRID_SIZE, order: bool = True) -> torch.Tensor:
    """Write programs one way without changing their drawings: the canonical form that
    template labels are given (:func:`img2prog.data.programs.sample_blocks`) and that
    inference ends with, so that programs drawing the same voxels compare equal where
    no input could tell them apart.  :func:`drop_hidden_blocks`, :func:`straighten_steps`,
    :func:`grid_diagonal_copies`,
    :func:`lower_hidden_tops`, :func:`raise_hidden_bottoms`, :func:`raise_tilted_bottoms`,
    :func:`square_hidden_rectangles`, :func:`seats_beside_arm_panels`, :func:`retract_hidden_ends`,
    :func:`retract_hidden_pair_ends`, :func:`shrink_hidden_centred`,
    :func:`lower_shared_faces`, :func:`merge_stacked_parts`,
    :func:`merge_side_by_side_parts`, :func:`backs_between_posts_as_one`, :func:`rear_legs_up_as_posts`,
    :func:`tops_between_flanks_as_one`, :func:`bars_between_beams_as_one`, :func:`seats_under_backs`,
    :func:`merge_looped_boxes`,
    :func:`merge_touching_copies`, :func:`nest_shifted_copies`, :func:`give_corners_to_a2_bars`,
    :func:`split_bar_chains_at_legs`,
    :func:`stand_legs_on_bars`, :func:`grid_rear_posts`, :func:`square_discs`,
    :func:`order_column_roles`, :func:`thin_supports_as_bases`, :func:`seats_under_backs_as_tops`,
    :func:`long_beams_as_bars`, :func:`thick_bars_as_sideboards`, :func:`trim_hidden_copies`,
    :func:`unwrap_single_loops`, :func:`order_nested_steps`, :func:`stack_ids_upward`,
    :func:`start_rotations_first`, and with ``order``,
    :func:`sort_blocks` (before each pass too: where a step keeps the earlier of two
    blocks, the order decides).  ``order=False`` keeps the blocks in the order written
    (what ``evaluate generator`` reports as ``exact_in_order``).  (B, K, 3, 8) -> same."""
    from img2prog.executor.symbolic import execute

    if not len(blocks):
        return blocks.clone()
    blocks = sort_blocks(blocks) if order else blocks.clone()
    drawn = execute(blocks, size=size, packed=True)  # what every step keeps (packed: compared eight times cheaper)
    todo = torch.arange(len(blocks), device=blocks.device)
    for _ in range(C.SETTLE_PASSES):
        before = blocks[todo]
        b, d = drop_hidden_blocks(before, size=size), drawn[todo]
        b = straighten_steps(b, size=size, drawn=d)
        b = grid_diagonal_copies(b, size=size, drawn=d)
        b = lower_hidden_tops(b, size=size, drawn=d)
        b = raise_hidden_bottoms(b, size=size, drawn=d)
        b = raise_tilted_bottoms(b, size=size, drawn=d)
        # after bottoms rise: panels starting inside a seat stand on it, and a seat's
        # sides are square only where what stands beside it hides them
        b = square_hidden_rectangles(b, size=size, drawn=d)
        b = widen_tops_on_supports(b, size=size, drawn=d)
        b = seats_beside_arm_panels(b, size=size, drawn=d)
        b = retract_hidden_ends(b, size=size, drawn=d)
        b = retract_hidden_pair_ends(b, size=size, drawn=d)
        b = shrink_hidden_centred(b, size=size, drawn=d)
        b = lower_shared_faces(b, size=size, drawn=d)
        b = merge_stacked_parts(b, size=size, drawn=d)
        b = merge_side_by_side_parts(b, size=size, drawn=d)
        b = backs_between_posts_as_one(b, size=size, drawn=d)
        b = rear_legs_up_as_posts(b, size=size, drawn=d)
        b = tops_between_flanks_as_one(b, size=size, drawn=d)
        b = bars_between_beams_as_one(b, size=size, drawn=d)
        b = seats_under_backs(b, size=size, drawn=d)
        b = merge_looped_boxes(b, size=size, drawn=d)
        b = merge_touching_copies(b, size=size, drawn=d)
        b = nest_shifted_copies(b, size=size, drawn=d)
        b = give_corners_to_a2_bars(b, size=size, drawn=d)
        b = split_bar_chains_at_legs(b, size=size, drawn=d)
        b = stand_legs_on_bars(b, size=size, drawn=d)
        b = grid_rear_posts(b, size=size, drawn=d)
        b = square_discs(b, size=size, drawn=d)
        b = order_column_roles(b, size=size, drawn=d)
        b = thin_supports_as_bases(b, size=size, drawn=d)
        b = seats_under_backs_as_tops(b, size=size, drawn=d)
        b = long_beams_as_bars(b, size=size, drawn=d)
        b = thick_bars_as_sideboards(b, size=size, drawn=d)
        b = trim_hidden_copies(b, size=size, drawn=d)
        b = start_rotations_first(stack_ids_upward(order_nested_steps(unwrap_single_loops(b))), size=size)
        if order:
            b = sort_blocks(b)
        blocks[todo] = b
        todo = todo[(b != before).flatten(1).any(1)]
        if not len(todo):
            break
    return blocks
