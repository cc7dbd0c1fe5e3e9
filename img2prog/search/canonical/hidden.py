"""Canonical form: hidden blocks dropped and hidden faces moved to where parts meet
(tops lowered, bottoms raised, ends retracted, shared faces lowered), the drawing kept
voxel for voxel."""
from __future__ import annotations

import torch

from img2prog.core import constants as C
from img2prog.search.common import (_BOXES, _bits, _draws_as, _first_copies, _first_same, _id_mask, _keep_first_same, _rest_bits, _stacked, _tilted_bounds, _until_none_same, _without)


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
    back's per-layer shift ``rint(g / t * k + s1) - s1``; ``d`` layers off the bottom with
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
