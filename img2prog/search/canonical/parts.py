"""Canonical form: parts written with the ID and shape a template would use (bars
and beams, sideboards, bases, seats beside arm panels and under backs, rear posts, the
roles of a seat column, steps of loops along one axis), the drawing kept."""
from __future__ import annotations

import torch

from img2prog.core import constants as C
from img2prog.search.canonical.hidden import _rewrite_kept
from img2prog.search.common import (_BOXES, _COLUMN_IDS, _COLUMN_KIND, _COLUMN_ROLE, _COLUMN_TABLE, _draws_as, _first_same, _id_mask, _keep_first_same, _until_none_same, _without, first_best)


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
