"""Canonical form: parts and loops that draw as one part written as that one part
(stacked or side-by-side boxes, looped boxes, touching or shifted copies, a back between
posts, a seat between flanks, a bar between beams)."""
from __future__ import annotations

import torch

from img2prog.core import constants as C
from img2prog.search.common import (_BOXES, _draws_as, _first_same, _id_mask, _keep_first_same, _stacked, _tilted_bounds, _until_none_same, _without, first_best)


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
