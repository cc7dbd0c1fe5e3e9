"""What the search's steps share: ID masks, drawing checks, first-best choices,
bit-packed grids and block surgery (drop, stack, copy).  Internal to :mod:`img2prog.search`."""
from __future__ import annotations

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


def _rest_bits(each: torch.Tensor) -> torch.Tensor:
    """(B, K, W) packed drawings of each block -> (B, K, W): the OR of every block but k."""
    K = each.shape[1]
    before, after = torch.zeros_like(each), torch.zeros_like(each)  # OR of the blocks before / after k
    for j in range(1, K):
        before[:, j] = before[:, j - 1] | each[:, j - 1]
        after[:, K - 1 - j] = after[:, K - j] | each[:, K - j]
    return before | after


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


def _tilted_bounds(rows: torch.Tensor) -> torch.Tensor:
    """(B, R, 8) rows -> (B, R, 6) float64 boxes (:func:`row_bounds`): a disc's
    enclosing square, a tilted back's box widened along a1 to every layer's shift
    (``rint(tilt / t * k + s1) - s1`` lies between 0 and the tilt)."""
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


_BOXES = C.CORNER_CUBOIDS | C.CENTRED_RECTANGLES | C.CENTRED_SQUARES | C.DISCS | {C.ID_SIDEBOARD, C.ID_BACK}
"""Parts drawn as boxes (a disc in its square, a back when untilted): those
:func:`merge_stacked_parts` may merge."""
