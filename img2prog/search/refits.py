"""Refits of programs still not drawing their target after polishing.

Each changes several arguments of one kind of part together, where one-voxel edits
cannot reach: a tilted back's tilt, height and bottom (:func:`refit_backs`), a segment's
end points (:func:`refit_lines`), a part repeated where the target has its copies
(:func:`refit_loops`), stars (:func:`refit_spokes`, :func:`add_missed_stars`), a seat
column (:func:`refit_columns`), rear posts and pairs, bars on beams, and parts the
program misses altogether (:func:`missed_parts`).  Each keeps a candidate only where it
draws the target better."""
from __future__ import annotations

import functools

import torch

from img2prog.core import constants as C
from img2prog.search.common import (_COLUMN_IDS, _COLUMN_KINDS, _bits, _dilate, _id_mask, _keep_best, _stacked, _without)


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

    A tilted back's layers shift by ``rint(tilt / t * k + s1) - s1``: its tilt, height and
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
