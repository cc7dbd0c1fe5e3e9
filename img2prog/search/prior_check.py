"""The prior check: exact programs no template would write, rewritten.

A program can draw its input voxel for voxel and still be one no template writes (a part
with another's ID, a part cut in two, a back written as pieces).  :func:`reconsider`
rewrites such programs in stages, cheap first, and keeps, of the exact rewrites whose
canonical form the template prior (:mod:`img2prog.data.prior`) finds plausible, the most
common one; :func:`exact_share` is the score every stage of the search uses to prefer a
plausible exact program.
"""
from __future__ import annotations

import torch

from img2prog.core import constants as C
from img2prog.dsl.encoding import mask_unused

_PART_IDS = tuple(i for i in range(C.ID_LEG_CUBOID, C.ID_TRANSLATE) if i != C.ID_LINE)
"""The statement IDs a part's box can be rewritten as (a segment's arguments are no box)."""




_BOX_IDS = tuple(sorted(C.CORNER_CUBOIDS | C.CENTRED_RECTANGLES | C.CENTRED_SQUARES | {C.ID_SIDEBOARD, C.ID_BACK}))
"""The statement IDs that draw a plain box, each with its own way of writing it (a back
untilted)."""


def reconsider(model, target, blocks, *, polish: int, settled: bool, order: bool = True,
                redecode=None) -> torch.Tensor:
    """The prior check of :func:`decode`: programs (B, K, 3, 8) drawing their target
    exactly whose canonical form (``blocks`` itself when ``settled``) is
    implausible under the template prior are rewritten, in stages, the second
    only for the shapes the earlier ones found nothing for: (1) each part's
    statement ID changed, its arguments kept or rewritten to draw the same box
    (``_box_swaps``), and each part with a height cut in two at every layer, one
    half with any ID; (2) two parts' IDs changed so; (3) each block dropped, the
    tilted backs refitted (a back written as pieces) and the rest polished; (4) each
    plain part grown into voxels the program draws anyway and written as every box ID
    (``_grows``: a part cut short where another hides the rest); (5) those grown
    programs, settled, with one part's ID changed as in (1) (a desk's panel grown
    over its locker, written as a panel, and the locker's beam written as a
    locker); (6) with ``redecode`` (``margin`` (B, K) and ``others`` (B, K, R) of the first decoding:
    how sure each block's first token was and the network's next R choices;
    ``refine``), new decodings, R per decoded block, its first token forced to
    one of those, polished (a layer the network wrote as bars).  Of a
    stage's exact programs with a plausible canonical form, the one whose multiset
    of block kinds templates write most often (the first of those) replaces the
    shape's (settled when ``settled``).  Rewrites first: a decoding costs a network
    pass per block, and few shapes get this far.  (B, K, 3, 8) -> same."""
    from img2prog.data.prior import load_prior
    from img2prog.search import first_best, nest_shifted_copies, polish_programs, refit_backs, settle_programs
    from img2prog.search.common import _draws_as, _drops
    from img2prog.executor.symbolic import execute
    from img2prog.metrics.shape import iou_batch

    tgt = target[:, 0] > 0.5
    N, dev = tgt.shape[-1], blocks.device
    exact = _draws_as(blocks, tgt, size=N)
    odd = exact & (exact_share(blocks, tgt, settled=settled, drawn_exact=exact) == 0)
    odd = odd.nonzero(as_tuple=True)[0]
    blocks = blocks.clone()

    def exact_forms(alt, owner, odd, *, ranged_first: bool):  # rewrites (M, K, 3, 8) of shapes
        # odd[owner] that draw them, settled, within the prior's ranges: of the rewrite itself
        # (a cheap filter first, for the larger sets), or once copies are nested (two loops
        # of one pair of beams, one written as bars, are one nested loop)
        prior = load_prior()
        if ranged_first:
            fits = torch.from_numpy(prior.in_range(alt)).to(dev)
            alt, owner = alt[fits], owner[fits]
        same = _draws_as(alt, tgt[odd[owner]], size=N)
        alt, owner = alt[same], owner[same]
        if not ranged_first:
            fits = torch.from_numpy(prior.in_range(nest_shifted_copies(alt, size=N))).to(dev)
            alt, owner = alt[fits], owner[fits]
        return (settle_programs(alt, size=N, order=order) if settled else alt), odd[owner]

    def rewrites(odd):  # a locker written as a bar or as a sideboard; a seat and the base under it as one base
        (sw, so), (bx, bo), (sp, po) = _id_swaps(blocks[odd]), _box_swaps(blocks[odd]), _splits(blocks[odd])
        mg, mo = _back_merges(blocks[odd])  # a back as two
        a, sa = exact_forms(torch.cat([sw, bx, mg]), torch.cat([so, bo, mo]), odd, ranged_first=False)
        b, sb = exact_forms(sp, po, odd, ranged_first=True)  # every layer, every ID: many
        return torch.cat([a, b]), torch.cat([sa, sb])

    def twice(odd):  # two parts at once: a back written as a panel, the back support under it as a beam
        (sw, so), (bx, bo) = _id_swaps(blocks[odd]), _box_swaps(blocks[odd])
        one, owner = torch.cat([sw, bx]), torch.cat([so, bo])
        # the first change must bring a block the prior's ranges do not hold into them
        prior = load_prior()
        outside = torch.from_numpy((~prior.blocks_in_range(blocks[odd])).sum(1)).to(dev)
        fewer = torch.from_numpy((~prior.blocks_in_range(one)).sum(1)).to(dev) < outside[owner]
        one, owner = one[fewer], owner[fewer]
        same = _draws_as(one, tgt[odd[owner]], size=N)
        one, owner = one[same], owner[same]
        (sw, so), (bx, bo) = _id_swaps(one), _box_swaps(one)
        return exact_forms(torch.cat([sw, bx]), owner[torch.cat([so, bo])], odd, ranged_first=True)

    def drawing(alt, shape):  # of programs (M, K, 3, 8) of shapes ``shape``, those drawing them,
        # settled when asked (the rest score 0: settling costs a pass of every rule)
        same = _draws_as(alt, tgt[shape], size=N)
        alt, shape = alt[same], shape[same]
        return (settle_programs(alt, size=N, order=order) if settled else alt), shape

    def drops(odd):  # a part written twice over, once as templates would not; a back as pieces
        dropped, owner = _drops(blocks[odd])
        goal = tgt[odd[owner]]
        fixed = polish_programs(goal, refit_backs(goal, dropped), rounds=min(polish, C.PRIOR_DROP_ROUNDS))
        return drawing(fixed, odd[owner])

    def grows(odd):  # a part cut short where another hides the rest: a desk's side panel read as a beam
        alt, owner = _grows(blocks[odd], tgt[odd], size=N)  # each draws its shape, by making
        # the block changed must lie in the prior's ranges; the others may not yet (a face
        # the grown part now hides still where the network put it, until settled)
        changed = (alt != blocks[odd[owner]]).flatten(2).any(2)
        fits = torch.from_numpy(load_prior().blocks_in_range(alt)).to(dev)
        keep = (fits | ~changed).all(1)
        alt, owner = alt[keep], owner[keep]
        canon = settle_programs(alt, size=N, order=order)
        grown.update(alt=canon, shape=odd[owner])  # for the next stage
        return (canon if settled else alt), odd[owner]

    def grows_twice(odd):  # and another part's ID changed: a desk's panel grown, the locker it hid a panel
        mine = torch.isin(grown["shape"], odd)
        alt, owner = grown["alt"][mine], torch.searchsorted(odd, grown["shape"][mine])  # odd is sorted
        (sw, so), (bx, bo) = _id_swaps(alt), _box_swaps(alt)
        return exact_forms(torch.cat([sw, bx]), owner[torch.cat([so, bo])], odd, ranged_first=True)

    def decodings(odd):  # a part written as another the network thought second likeliest
        margin, others, refine = redecode
        K, R = others.shape[1:]
        shape, k, r = torch.isfinite(margin[odd])[..., None].expand(-1, -1, R).nonzero(as_tuple=True)
        shape = odd[shape]
        force = torch.full((len(shape), K), -1, dtype=torch.long, device=dev)
        force[torch.arange(len(shape), device=dev), k] = others[shape, k, r]
        alt = model.infer(target[shape], refine=refine, settle=False, refit=False, sidestep=0,
                         append=False, force=force)["blocks"]
        goal = tgt[shape]
        # polished only where already close, as retries are (most forced tokens lead far off)
        near = iou_batch(goal, execute(alt, size=N)) >= C.RETRY_MIN_IOU
        return drawing(polish_programs(goal[near], alt[near], rounds=polish), shape[near])

    grown = {}
    stages = (rewrites, twice, drops, grows, grows_twice) + ((decodings,) if redecode is not None else ())
    for stage in stages:  # cheap first
        if not len(odd):
            break
        alt, shape = stage(odd)
        share = exact_share(alt, tgt[shape], settled=settled)
        first = first_best(share, shape, share.new_zeros(len(tgt)))
        won = (first < len(alt)).nonzero(as_tuple=True)[0]
        blocks[won] = alt[first[won]]
        odd = odd[(first[odd] == len(alt))]
    return blocks


def exact_share(programs: torch.Tensor, target: torch.Tensor, *, settled: bool = False,
                drawn_exact: torch.Tensor | None = None) -> torch.Tensor:
    """(M, K, 3, 8) programs and (M, N, N, N) bool targets -> (M,) float: for programs
    drawing the target exactly (``drawn_exact`` (M,) bool, if known already), the
    template prior's share of their canonical form (the programs themselves when
    ``settled``; :meth:`img2prog.data.prior.TemplatePrior.share`); 0 for the rest and
    for implausible ones."""
    from img2prog.data.prior import load_prior
    from img2prog.search import settle_programs
    from img2prog.executor.symbolic import execute
    from img2prog.metrics.shape import same_grids

    N = target.shape[-1]
    ok = same_grids(execute(programs, size=N), target) if drawn_exact is None else drawn_exact
    out = torch.zeros(len(programs), device=programs.device)
    if bool(ok.any()):
        canon = programs[ok] if settled else settle_programs(programs[ok], size=N)
        out[ok] = torch.from_numpy(load_prior().share(canon)).float().to(out.device)
    return out


def _id_swaps(blocks: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Every program of ``blocks`` (B, K, 3, 8) with one part's statement ID (a draw, or
    a loop's body) replaced by another draw ID, the arguments kept: (S, K, 3, 8) and
    their shape indices (S,)."""
    tok = blocks[..., 0]
    part = (tok != C.ID_VACANT) & (tok != C.ID_TRANSLATE) & (tok != C.ID_ROTATE)
    b, k, st = part.nonzero(as_tuple=True)
    ids = torch.tensor(_PART_IDS, device=blocks.device)
    b, k, st = (x.repeat_interleave(len(ids)) for x in (b, k, st))
    new = ids.repeat(len(b) // len(ids))
    keep = new != tok[b, k, st]
    b, k, st, new = b[keep], k[keep], st[keep], new[keep]
    out = blocks[b].clone()
    out[torch.arange(len(b), device=blocks.device), k, st, 0] = new
    return mask_unused(out), b


def _box_swaps(blocks: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Every program of ``blocks`` (B, K, 3, 8) with one part drawing a plain box
    (``_BOX_IDS``) written as another such ID drawing the same box, its arguments
    rewritten for that ID: a corner and a span, or a centre and a half span, which
    needs an even span, and a square's two equal ones (a locker written as the
    sideboard of its box; a back untilted).  A tilted back counts as the box of its
    layers before the first shift, the rest of it dropped (a back support written as
    a back tilted by one, its shifted layers hidden in the back above).  (S, K, 3, 8)
    and their shape indices (S,)."""
    from img2prog.search.common import _id_mask
    from img2prog.executor.symbolic import row_bounds

    tok = blocks[..., 0]
    rows = blocks.clone()
    tilted = (tok == C.ID_BACK) & (blocks[..., 7] != 0)
    if bool(tilted.any()):  # its leading layers: rint(tilt / t * k + s1) == s1, as the executor shifts them
        t = rows[..., 4].clamp(min=1)
        layer = torch.arange(C.GRID_SIZE, device=blocks.device)
        s1 = rows[..., 2, None].double()
        shift = torch.round(rows[..., 7, None].double() / t[..., None].double() * layer + s1) - s1
        lead = ((shift == 0) & (layer < t[..., None])).long().cumprod(-1).sum(-1)
        tilted &= (lead > 0) & (lead < rows[..., 4])
        rows[..., 4] = torch.where(tilted, lead, rows[..., 4])
        rows[..., 7] = torch.where(tilted, 0, rows[..., 7])
    boxes = _id_mask(tok, _BOX_IDS) & ((tok != C.ID_BACK) | (blocks[..., 7] == 0) | tilted)
    b, k, st = boxes.nonzero(as_tuple=True)
    box = row_bounds(rows[b, k, st]) - C.CENTER  # (n, 6) [lo0, lo1, lo2, hi0, hi1, hi2]
    lo, span = box[:, :3], box[:, 3:] - box[:, :3]
    out, owner = [], []
    for new in _BOX_IDS:
        row = torch.zeros(len(b), C.ROW_WIDTH, dtype=blocks.dtype, device=blocks.device)
        row[:, 0], row[:, 1], row[:, 4] = new, lo[:, 0], span[:, 0]
        ok = (tok[b, k, st] != new) | tilted[b, k, st]
        centred = [new in C.CENTRED_RECTANGLES | C.CENTRED_SQUARES | C.CENTRED_A1_PANELS,
                   new in C.CENTRED_RECTANGLES | C.CENTRED_SQUARES]
        for j in (1, 2):  # a1, a2
            if centred[j - 1]:
                ok &= span[:, j] % 2 == 0
                row[:, 1 + j], row[:, 4 + j] = lo[:, j] + span[:, j] // 2, span[:, j] // 2
            else:
                row[:, 1 + j], row[:, 4 + j] = lo[:, j], span[:, j]
        if new in C.CENTRED_SQUARES:
            ok &= span[:, 1] == span[:, 2]
            row[:, 6] = 0
        ok &= (row[:, 1:] >= C.ARG_MIN).all(1) & (row[:, 1:] <= C.ARG_MAX).all(1)
        prog = blocks[b[ok]].clone()
        prog[torch.arange(int(ok.sum()), device=blocks.device), k[ok], st[ok]] = row[ok]
        out.append(prog)
        owner.append(b[ok])
    return torch.cat(out), torch.cat(owner)


def _grows(blocks: torch.Tensor, drawn: torch.Tensor, *, size: int) -> tuple[torch.Tensor, torch.Tensor]:
    """Every program of ``blocks`` (B, K, 3, 8) with one part drawing a plain box
    (``_BOX_IDS``, not in a rotation) grown into voxels the program draws anyway (its
    drawing ``drawn`` (B, N, N, N) unchanged): written as a corner cuboid of its box,
    each face pushed out while the drawing stays, all six faces in turn, and also each
    face alone; then that part as every box ID drawing the grown box (``_box_swaps``).
    Settling only ever pulls hidden faces in, so a part the network cut short where
    another hid the rest (a desk's side panel read as a beam, the locker beside it
    reaching over the panel's place) needs this to be written as templates write it.
    (S, K, 3, 8) and their shape indices (S,)."""
    from img2prog.search.canonical.hidden import _FACE_EDITS
    from img2prog.search.common import _draws_as, _id_mask
    from img2prog.executor.symbolic import row_bounds

    # a corner cuboid's face moved out by one: settling's move in, inverted
    edits = {f: tuple((col, -d) for col, d in e) for f, e in _FACE_EDITS.items() if f != "centred_end"}
    tok = blocks[..., 0]
    boxes = _id_mask(tok, _BOX_IDS) & ((tok != C.ID_BACK) | (blocks[..., 7] == 0))
    boxes &= (tok[..., :1] != C.ID_ROTATE)  # a rotation's copies are no boxes of one frame
    b, k, st = boxes.nonzero(as_tuple=True)
    if not len(b):
        return blocks[:0], b
    box = row_bounds(blocks[b, k, st]) - C.CENTER
    corner = torch.zeros(len(b), C.ROW_WIDTH, dtype=blocks.dtype, device=blocks.device)
    corner[:, 0] = C.ID_LOCKER
    corner[:, 1:4], corner[:, 4:7] = box[:, :3], box[:, 3:] - box[:, :3]
    base = blocks[b].clone()
    n = torch.arange(len(b), device=blocks.device)
    base[n, k, st] = corner
    half = C.GRID_SIZE // 2

    faces = list(edits)
    slot = torch.full((len(faces), 2), 0, dtype=torch.long, device=blocks.device)  # (face, pair): column
    delta = torch.zeros_like(slot)
    for f, face in enumerate(faces):
        for q, (col, d) in enumerate(edits[face]):
            slot[f, q], delta[f, q] = col, d

    def push(progs: torch.Tensor, face: torch.Tensor) -> torch.Tensor:
        """Programs (M, K, 3, 8), each ``base``'s program ``j % len(base)`` with its part
        (k, st) given face ``face[j]`` pushed out, as far as the drawing stays the same and
        the box inside the grid."""
        live = torch.arange(len(progs), device=blocks.device)
        for _ in range(C.GRID_SIZE):
            if not len(live):
                break
            j = live % len(n)  # the part's program
            cand = progs[live].clone()
            m = torch.arange(len(live), device=blocks.device)
            row = cand[m, k[j], st[j]]
            for q in (0, 1):  # a face's edit: one or two (column, delta) pairs (a zero delta: none)
                row[m, slot[face[live], q]] += delta[face[live], q]
            inside = ((row[:, 1:4] >= -half) & (row[:, 1:4] + row[:, 4:7] <= half)).all(1)
            inside &= (row[:, 1:7] >= C.ARG_MIN).all(1) & (row[:, 1:7] <= C.ARG_MAX).all(1)
            cand[m, k[j], st[j]] = row
            same = inside.clone()
            if bool(inside.any()):
                same[inside] = _draws_as(cand[inside], drawn[b[j[inside]]], size=size)
            live, cand = live[same], cand[same]
            progs[live] = cand
        return progs

    every = base.clone()  # all faces in turn
    for f in range(len(faces)):
        every = push(every, torch.full((len(n),), f, dtype=torch.long, device=blocks.device))
    # each face alone, all faces at once
    each = push(base.repeat(len(faces), 1, 1, 1), torch.arange(len(faces), device=blocks.device).repeat_interleave(len(n)))
    grown = torch.cat([every, each])
    part = n.repeat(len(edits) + 1)
    moved = (grown != base[part]).flatten(1).any(1)
    # one candidate per distinct (program, part): all faces and one face often agree
    uniq = torch.unique(torch.cat([grown[moved].flatten(1), part[moved, None]], 1), dim=0)
    grown, part = uniq[:, :-1].reshape(-1, *blocks.shape[1:]), uniq[:, -1]
    swaps, of = _box_swaps(grown)
    # of the swaps, those of the grown part only (the others are other rewrites' work)
    other = (swaps != grown[of]).any(-1)  # (S, K, 3): rows changed
    mine = torch.zeros_like(other)
    mine[torch.arange(len(of), device=blocks.device), k[part[of]], st[part[of]]] = True
    only = ~(other & ~mine).flatten(1).any(1)
    swaps, of = swaps[only], of[only]
    return torch.cat([grown, swaps]), b[part[torch.cat([torch.arange(len(grown), device=blocks.device), of])]]


def _splits(blocks: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Every program of ``blocks`` (B, K, 3, 8) with room for a block, with one plain part
    that has a height (``C.VERTICAL_EXTENTS``) cut in two at every layer, one half keeping
    its statement ID and the other any draw ID, their other arguments kept (a seat and
    the base under it written as one thick base): (S, K, 3, 8) and their shape
    indices (S,)."""
    from img2prog.search.common import _id_mask

    dev = blocks.device
    tok = blocks[..., 0]
    plain = _id_mask(tok[..., 0], C.VERTICAL_EXTENTS) & (tok[..., 1] == C.ID_VACANT) & (blocks[..., 0, 4] >= 2)
    plain &= (tok[:, -1:, 0] == C.ID_VACANT)  # room for the second half
    b, k = plain.nonzero(as_tuple=True)
    if not len(b):
        return blocks[:0], b
    t = blocks[b, k, 0, 4]
    ids = torch.tensor(_PART_IDS, device=dev)
    # every (cut, new ID, which half, part) with the cut inside the part, in that order
    cut, new, low, part = (x.flatten() for x in torch.meshgrid(
        torch.arange(1, int(t.max()), device=dev), ids, torch.arange(2, device=dev),
        torch.arange(len(b), device=dev), indexing="ij"))
    ok = t[part] > cut
    cut, new, low, part = cut[ok], new[ok], low[ok], part[ok]
    bb, kk = b[part], k[part]
    row = blocks[bb, kk, 0]
    lower, upper = row.clone(), row.clone()
    lower[:, 4] = cut
    upper[:, 1] += cut
    upper[:, 4] -= cut
    upper[:, 0] = torch.where(low == 0, new, upper[:, 0])
    lower[:, 0] = torch.where(low == 1, new, lower[:, 0])
    prog = blocks[bb].clone()
    n = torch.arange(len(bb), device=dev)
    prog[n, kk, 0] = lower
    prog[n, -1] = 0
    prog[n, -1, 0] = upper
    return mask_unused(prog), bb


def _back_merges(blocks: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Every program of ``blocks`` (B, K, 3, 8) with two plain backs of one a1 width
    and one a2 span, one starting below the other and ending below its top face,
    written as one back from the lower's bottom face to the upper's top face at the
    lower's a1 start, with every tilt the back refit tries (``C.BACK_REFIT``); the upper's
    block goes (a tilted back written as two, each tilted less: stream-35 chair 3861
    of the budget pair).  (S, K, 3, 8) and their shape indices (S,)."""
    from img2prog.search.common import _without

    dev = blocks.device
    first = blocks[:, :, 0]  # (B, K, 8)
    back = (first[..., 0] == C.ID_BACK) & (blocks[:, :, 1, 0] == C.ID_VACANT)

    def same(c):
        return first[:, :, None, c] == first[:, None, :, c]

    top = first[..., 1] + first[..., 4]
    pair = back[:, :, None] & back[:, None, :] & same(3) & same(5) & same(6)
    pair &= (first[:, :, None, 1] < first[:, None, :, 1]) & (top[:, :, None] < top[:, None, :])  # i below j
    b, i, j = pair.nonzero(as_tuple=True)
    if not len(b):
        return blocks[:0], b
    tilts = torch.arange(C.BACK_REFIT[2] + 1, device=dev)
    p, tilt = (x.flatten() for x in torch.meshgrid(torch.arange(len(b), device=dev), tilts, indexing="ij"))
    b, i, j = b[p], i[p], j[p]
    n = torch.arange(len(b), device=dev)
    prog = blocks[b].clone()
    prog[n, i, 0, 4] = top[b, j] - first[b, i, 1]
    prog[n, i, 0, 7] = tilt
    return _without(prog, n, j), b
