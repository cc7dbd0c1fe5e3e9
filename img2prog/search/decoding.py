"""Decoding with search: the generator's greedy decoding and the search around it.

:func:`decode` is what :meth:`img2prog.models.generator.ProgramGenerator.infer` runs:
greedy decoding with the symbolic executor drawing the canvas and refinement of each
block (:mod:`img2prog.search.refinement`), then polishing, retries from the least
certain blocks and appending (:func:`_retry`), the refits, the sidestep and the second
append (:func:`_finish`), the rescue of shapes drawn worse than ``C.RETRY_MIN_IOU``
(:func:`_rescue`), the canonical form and a second pass over what it rewrote
(:func:`_settled_again`), and the prior check (:func:`img2prog.search.prior_check.reconsider`).
:func:`infer_pair` is :class:`~img2prog.models.generator.GeneratorPair`'s: the second
generator's program where the first's search left a shape not drawn exactly.
The network itself lives in :mod:`img2prog.models.generator`.
"""
from __future__ import annotations

import torch

from img2prog.core import constants as C
from img2prog.dsl.encoding import arg_mask, mask_unused
from img2prog.models.generator import expected_args
from img2prog.search.prior_check import exact_share, reconsider


def decode(model, target: torch.Tensor, *, soft: bool = False, refine: int = 0,
          polish: int = 0, retry: int = 0, settle: bool = True, order: bool = True, refit: bool = True,
          sidestep: int = C.SIDESTEP_WIDTH, append: bool = True, force: torch.Tensor | None = None,
          extend: torch.Tensor | None = None, refine_rows: torch.Tensor | None = None) -> dict[str, torch.Tensor]:
    """Greedy decoding with the symbolic executor drawing the canvas.

    Args:
        target: (B, 1, N, N, N) float occupancy.
        soft: also return the token probabilities and unrounded arguments
            (what guided adaptation feeds the neural executor).
        refine: for up to this many of each block's least certain argument slots,
            try the second-choice value and keep those that raise the IoU of the
            canvas with the target (:func:`img2prog.search.refine_blocks`);
            0 is the network alone.
        polish: then up to this many whole-program edits per shape, each kept
            when it raises the IoU with the target
            (:func:`img2prog.search.polish_programs`); ``probs`` and
            ``args`` stay the network's.
        retry: shapes still not drawn exactly with an IoU of at least
            ``C.RETRY_MIN_IOU`` are decoded again, once for each of their
            ``retry`` least certain blocks (up to the first vacant one; every
            such block, up to ``C.RETRY_ALL_BLOCKS``, for shapes drawn with an
            IoU of at least ``C.RETRY_ALL_MIN_IOU``) with that block's first
            token set to the network's second choice (a block
            missed, a block added where the program should stop, a wrong part),
            refined and polished alike; the best drawing is kept when it raises
            the IoU.  Shapes not drawn exactly whose first decoding refinement
            changed are also decoded and polished without it, at any IoU
            (``C.RETRY_UNREFINED``): refining judges a block before the later
            ones are drawn, and can grow it over their voxels.
        settle: end with the canonical form of the program, the drawing
            unchanged (:func:`img2prog.search.settle_programs`): how
            template labels write the same voxels.  With ``retry`` and
            ``polish``, a program drawing its input exactly that no template
            would write (:mod:`img2prog.data.prior`) is rewritten (a part's ID
            changed, a part cut in two, a block dropped; ``C.PRIOR_RECHECK``); of
            the exact programs templates would write, the most common replaces
            it.  With ``polish`` and ``refit``, settled programs still not
            drawing their input are searched once more (:func:`_settled_again`).
        order: with ``settle``, the blocks sorted as labels are; ``False``:
            settled in the order decoded (``evaluate generator`` scores both:
            sorted, ``settle_programs`` of these gives what ``order=True`` does).
        refit: with ``polish``, the tilted backs and the segments of shapes
            still not drawn exactly are refitted, parts drawn once are tried
            in translation loops (:func:`img2prog.search.refit_backs`,
            :func:`img2prog.search.refit_lines`,
            :func:`img2prog.search.refit_loops`) and the programs
            polished again (a retry's decodings are not: it keeps the search
            affordable).
        sidestep: with ``polish``, shapes still not drawn exactly are polished
            again from up to this many edits each that keep their IoU
            (:func:`img2prog.search.sidestep_programs`; not in a
            retry's decodings either).
        append: with ``polish``, shapes not drawn exactly are also decoded on
            from their whole program, one more block forced to draw (see
            ``extend``), refined and polished in the same batch as the retries
            (a part the network stopped before); the best drawing is kept.  With
            ``refit`` too, shapes still not drawn exactly within
            ``C.RETRY_MIN_IOU`` are decoded on again after the refits, and
            refitted.
        force: (B, K) int64 first tokens to decode block k with (-1: the
            network's choice, -2: its best choice that is not vacant).
        extend: (B, K, 3, 8) int64 programs to go on from: their non-vacant
            leading blocks are taken as written, and the block after them is
            decoded with a first token that is not vacant (a block the program
            missed; the token ``force`` gives there, if any), the rest as usual.
        refine_rows: (B,) bool, the shapes to refine (default: all of them).

    Returns:
        ``blocks`` (B, K, 3, 8) int64 (rounded arguments), and with ``soft``
        ``probs`` (B, K, 3, 22) and ``args`` (B, K, 3, 7), the expected argument
        values under the predicted distributions.
    """
    from img2prog.core.check import check_shape
    from img2prog.search import polish_programs, refine_blocks, settle_programs, sort_blocks
    from img2prog.executor.symbolic import execute

    g = str(model.cfg.grid)
    check_shape(target, ["B", "1", g, g, g], name="target")
    B, N, dev = target.shape[0], target.shape[-1], target.device
    if refine_rows is not None:
        check_shape(refine_rows, [str(B)], name="refine_rows")
    K = model.cfg.blocks
    blocks = torch.zeros(B, K, C.NUM_STEPS, C.ROW_WIDTH, dtype=torch.long, device=dev)
    probs = target.new_zeros(B, K, C.NUM_STEPS, C.VOCAB_SIZE)
    raw = target.new_zeros(B, K, C.NUM_STEPS, C.MAX_ARGS)
    touched = torch.zeros(B, dtype=torch.bool, device=dev)  # refine changed a block
    margin = target.new_full((B, K), float("inf"))  # how sure each block's first token was
    second = torch.zeros(B, K, dtype=torch.long, device=dev)  # and the runner-up
    third = torch.zeros_like(second)  # (for the prior's check)
    # the shapes still drawing, and their state: a finished program's later blocks
    # stay vacant, and its rows leave these tensors (gathered once, not every block)
    idx = torch.arange(B, device=dev)
    # the target's half of the first convolution is the same for every block
    encoder = model.encoder if model.training else model.encoder.folded()
    tstem = encoder.stem_conv(target.contiguous(memory_format=torch.channels_last_3d), 0, 1, bias=True)
    cnv = torch.zeros_like(target)
    tgt_on = target[:, 0] > 0.5
    h = target.new_zeros(B, model.cfg.hidden)
    c = torch.zeros_like(h)
    if extend is not None:  # the given blocks, then one forced to draw
        given = (extend[:, :, 0, 0] != C.ID_VACANT).long().cumprod(1).sum(1)  # (B,) leading blocks
        force = torch.full((B, K), -1, dtype=torch.long, device=dev) if force is None else force.clone()
        sel = (given > 0) & (given < K)  # rows without given blocks decode as usual
        at = force[sel, given[sel]]
        force[sel, given[sel]] = torch.where(at >= 0, at, -2)  # a token given stays
    for k in range(K):
        n = len(idx)
        part = encoder.stem_conv(cnv.contiguous(memory_format=torch.channels_last_3d), 1, 2, bias=False)
        feat = encoder.head(encoder.stem_rest(part + tstem)).to(h.dtype)
        hk, ck = h, c = model.block_lstm(feat, (h, c))
        prev_tok = torch.full((n,), C.VOCAB_SIZE, dtype=torch.long, device=dev)
        prev_args = target.new_zeros(n, C.MAX_ARGS)
        state = None
        alt_p = target.new_zeros(n, C.NUM_STEPS, C.MAX_ARGS)  # second choices, for refine
        alt_v = torch.zeros(n, C.NUM_STEPS, C.MAX_ARGS, dtype=torch.long, device=dev)
        blk = torch.zeros(n, C.NUM_STEPS, C.ROW_WIDTH, dtype=torch.long, device=dev)
        for s in range(C.NUM_STEPS):
            logits, state = model.step_logits(hk, prev_tok, prev_args, state)
            tok = logits.argmax(-1)
            if s == 0:
                top = logits.float().softmax(-1).topk(3, -1)
                margin[idx, k] = (top.values[:, 0] - top.values[:, 1]).to(margin.dtype)
                second[idx, k], third[idx, k] = top.indices[:, 1], top.indices[:, 2]
                if force is not None:
                    f = force[idx, k]
                    tok = torch.where(f >= 0, f, tok)
                    tok = torch.where(f == -2, logits[:, 1:C.ID_END].argmax(-1) + 1, tok)
            alog = model.arg_logits(state[0], tok).float()
            a = alog.argmax(-1) + C.ARG_MIN
            if refine:
                top = alog.softmax(-1).topk(2, -1)
                alt_p[:, s] = top.values[..., 1] * arg_mask(tok)
                alt_v[:, s] = top.indices[..., 1] + C.ARG_MIN
            blk[:, s, 0], blk[:, s, 1:] = tok, a
            if soft:
                probs[idx, k, s] = logits.softmax(-1).to(probs.dtype)
                raw[idx, k, s] = expected_args(alog).to(raw.dtype)
            prev_tok, prev_args = tok, a.to(target.dtype)
        blk = mask_unused(blk)
        blk[blk[:, 0, 0] == C.ID_VACANT] = 0  # a vacant first token stops the program: the block is empty
        if refine:
            p, i = alt_p.flatten(1).topk(min(refine, C.NUM_STEPS * C.MAX_ARGS), 1)
            moves = torch.stack([torch.where(p >= C.REFINE_MIN_P, i // C.MAX_ARGS, -1), i % C.MAX_ARGS,
                                 alt_v.flatten(1).gather(1, i)], -1)
            if refine_rows is not None:
                moves[~refine_rows[idx], :, 0] = -1  # step -1: no proposal
            new = refine_blocks(tgt_on, cnv[:, 0] > 0.5, blk, moves)
            touched[idx] |= (new != blk).flatten(1).any(1)
            blk = new
        if extend is not None:
            kept = given[idx] > k
            blk[kept] = extend[idx[kept], k]
        blocks[idx, k] = blk
        go = blk[:, 0, 0] != C.ID_VACANT
        if not bool(go.any()):
            break
        if not bool(go.all()):
            go = go.nonzero(as_tuple=True)[0]
            idx, tgt_on, cnv, tstem, h, c, blk = (x[go] for x in (idx, tgt_on, cnv, tstem, h, c, blk))
        # a program draws the union of its blocks: the canvas gains block k's drawing
        cnv = cnv.maximum(execute(blk[:, None], size=N).unsqueeze(1).to(target.dtype))
    blocks = mask_unused(blocks)
    if polish:
        blocks = polish_programs(target[:, 0] > 0.5, blocks, rounds=polish)
    if retry or (append and polish):
        blocks = _retry(model, target, blocks, margin, second, touched, retry=retry,
                             append=append and bool(polish), refine=refine, polish=polish)
    if polish:
        blocks = _finish(model, target, blocks, refine=refine, polish=polish, refit=refit, sidestep=sidestep,
                              append=append)
    if retry and polish and C.RESCUE_BLOCKS:
        blocks = _rescue(model, target, blocks, refine=refine, polish=polish, refit=refit, sidestep=sidestep,
                              append=append)
    if settle:
        searched = blocks
        blocks = settle_programs(blocks, size=N, order=order)
        if polish and refit:  # edits the settled form offers (parts written twice over hide them)
            searched = sort_blocks(searched) if order else searched  # sorting alone is no rewrite
            blocks = _settled_again(model, target, blocks, refine=refine, polish=polish, sidestep=sidestep,
                                         append=append, order=order,
                                         changed=(blocks != searched).flatten(1).any(1))
    if retry and polish and C.PRIOR_RECHECK:
        blocks = reconsider(model, target, blocks, polish=polish, settled=settle, order=order,
                                  redecode=(margin, torch.stack([second, third], -1), refine))
    out = {"blocks": blocks}
    if soft:
        out.update(probs=probs, args=raw)
    return out


def _finish(model, target, blocks, *, refine: int, polish: int, refit: bool, sidestep: int,
            append: bool) -> torch.Tensor:
    """The steps of :func:`decode` after the retries, for shapes not drawn exactly:
    refits, the sidestep, the second append and the refits again, missed parts.
    (B, 1, N, N, N), (B, K, 3, 8) -> (B, K, 3, 8)."""
    from img2prog.search import sidestep_programs

    tgt = target[:, 0] > 0.5
    if refit:  # the tilted backs and segments no edit so far could fix
        blocks = fitted = _refit(tgt, blocks, polish=polish)
    if sidestep:  # fixes that have to pass a plateau first
        blocks = sidestep_programs(tgt, blocks, width=sidestep, rounds=min(polish, C.SIDESTEP_ROUNDS))
    if append and refit:  # a part missed, now that the rest is right
        blocks = _append_again(model, target, blocks, refine=refine, polish=polish)
        # and the refits again where the steps since changed a shape still not drawn
        # (a loop whose part the sidestep or the append placed right only now)
        blocks = _refit(tgt, blocks, polish=polish, rows=(blocks != fitted).flatten(1).any(1).nonzero(as_tuple=True)[0])
    if refit:  # small parts nothing so far drew
        blocks = _add_missed(tgt, blocks, polish=polish)
    return blocks


def _rescue(model, target, blocks, *, refine: int, polish: int, refit: bool, sidestep: int,
            append: bool) -> torch.Tensor:
    """The last search step of :func:`decode`, for shapes drawn worse than
    ``C.RETRY_MIN_IOU``: the network misread them from an early block on, and
    every retry went on from the misreading (a seat 12 voxels thick read as a thin
    seat on a tall support).  Each is decoded again once for every statement ID as
    the first token of each of its first ``C.RESCUE_BLOCKS`` blocks, however
    unlikely the network found it (measured: the IDs that recover such shapes rank
    7th to 20th), and refined; of these, the one drawn best is polished and kept
    where it raises the IoU, and searched on (:func:`_finish`) where it is then
    drawn within ``C.RETRY_MIN_IOU`` (of exact drawings, one whose canonical form
    templates write, as in the retries).  (B, 1, N, N, N), (B, K, 3, 8) -> (B, K, 3, 8)."""
    from img2prog.search import first_best, polish_programs
    from img2prog.executor.symbolic import execute
    from img2prog.metrics.shape import iou_batch

    tgt = target[:, 0] > 0.5
    N, K, dev = tgt.shape[-1], blocks.shape[1], blocks.device
    cur = iou_batch(tgt, execute(blocks, size=N))
    low = ((cur < C.RETRY_MIN_IOU) & tgt.flatten(1).any(1)).nonzero(as_tuple=True)[0]  # (an empty input: a warm-up)
    if not len(low):
        return blocks
    tokens = torch.arange(1, C.ID_END, device=dev)
    shape, k, tok = (g.flatten() for g in torch.meshgrid(
        low, torch.arange(min(C.RESCUE_BLOCKS, K), device=dev), tokens, indexing="ij"))
    force = torch.full((len(shape), K), -1, dtype=torch.long, device=dev)
    force[torch.arange(len(shape), device=dev), k] = tok
    alt = torch.cat([model.infer(target[shape[i:i + C.RESCUE_CHUNK]], refine=refine, settle=False, refit=False,
                                sidestep=0, append=False, force=force[i:i + C.RESCUE_CHUNK])["blocks"]
                     for i in range(0, len(shape), C.RESCUE_CHUNK)])
    score = iou_batch(tgt[shape], execute(alt, size=N))
    if C.PRIOR_RECHECK:  # of exact drawings, one a template would write
        exact = score >= 1
        score[exact] += C.PRIOR_BONUS * (exact_share(alt[exact], tgt[shape[exact]], drawn_exact=exact[exact]) > 0)
    first = first_best(score, shape, torch.zeros_like(cur))
    won = (first < len(alt)).nonzero(as_tuple=True)[0]
    if not len(won):
        return blocks
    fixed = polish_programs(tgt[won], alt[first[won]], rounds=polish)
    got = iou_batch(tgt[won], execute(fixed, size=N))
    better = got > cur[won]
    won, fixed, got = won[better], fixed[better], got[better]
    blocks = blocks.clone()
    blocks[won] = fixed
    on = won[got >= C.RETRY_MIN_IOU]
    if len(on):
        blocks[on] = _finish(model, target[on], blocks[on], refine=refine, polish=polish, refit=refit,
                                  sidestep=sidestep, append=append)
    return blocks


def _settled_again(model, target, blocks, *, refine: int, polish: int, sidestep: int,
                   append: bool, order: bool = True, changed: torch.Tensor | None = None) -> torch.Tensor:
    """The second pass of :func:`decode`: settled programs (B, K, 3, 8) still not
    drawing their target, of those settling rewrote (``changed`` (B,) bool, default
    all; it is the same search again on the rest), are polished again and go through
    :func:`_finish` once more, settled, and kept where that raises the IoU.
    Settling writes parts the search drew twice over, or as overlapping pieces, as
    one, and only then does a single edit reach some fixes (a seat one layer too
    thick over a support one layer too short, drawn as two pieces of seat).
    (B, K, 3, 8) -> same."""
    from img2prog.search import polish_programs, settle_programs
    from img2prog.executor.symbolic import execute
    from img2prog.metrics.shape import iou_batch

    tgt = target[:, 0] > 0.5
    N = tgt.shape[-1]
    cur = iou_batch(tgt, execute(blocks, size=N))
    rows = ((cur < 1) & (True if changed is None else changed)).nonzero(as_tuple=True)[0]
    if not len(rows):
        return blocks
    alt = polish_programs(tgt[rows], blocks[rows], rounds=polish)
    alt = settle_programs(_finish(model, target[rows], alt, refine=refine, polish=polish, refit=True,
                                       sidestep=sidestep, append=append), size=N, order=order)
    better = iou_batch(tgt[rows], execute(alt, size=N)) > cur[rows]
    blocks = blocks.clone()
    blocks[rows[better]] = alt[better]
    return blocks


def _retry(model, target, blocks, margin, second, touched, *, retry: int, append: bool, refine: int,
           polish: int) -> torch.Tensor:
    """The ``retry`` and ``append`` steps of :func:`decode`, decoded in one batch:
    (B, K, 3, 8) -> same."""
    from img2prog.search import first_best
    from img2prog.executor.symbolic import execute
    from img2prog.metrics.shape import iou_batch

    tgt = target[:, 0] > 0.5
    K, dev = margin.shape[1], blocks.device
    cur = iou_batch(tgt, execute(blocks, size=tgt.shape[-1]))
    near = ((cur < 1) & (cur >= C.RETRY_MIN_IOU)).nonzero(as_tuple=True)[0] if retry else cur.new_zeros(0).long()
    # a very near miss retries every block it decoded: a small part missed anywhere
    most = min(max(retry, C.RETRY_ALL_BLOCKS), K) if retry else 0
    m, k = margin[near].topk(most, 1, largest=False)
    shape = near[:, None].expand_as(k)
    count = torch.where(cur[near] >= C.RETRY_ALL_MIN_IOU, most, min(retry, K))
    ok = torch.isfinite(m) & (torch.arange(most, device=dev)[None] < count[:, None])  # up to the first vacant one
    shape, k = shape[ok], k[ok]
    force = torch.full((len(shape), K), -1, dtype=torch.long, device=dev)
    force[torch.arange(len(shape), device=dev), k] = second[shape, k]
    extend = torch.zeros(len(shape), *blocks.shape[1:], dtype=blocks.dtype, device=dev)
    if append:  # every shape not drawn exactly, with room for a block, goes on from its program
        more = ((cur < 1) & (blocks[:, -1, 0, 0] == C.ID_VACANT)).nonzero(as_tuple=True)[0]
        # first: of two drawings as good, the one going on from the program wins
        shape = torch.cat([more, shape])
        force = torch.cat([torch.full((len(more), K), -1, dtype=torch.long, device=dev), force])
        extend = torch.cat([blocks[more], extend])
    # the network's own decoding where refining changed it; first: of two drawings as
    # good, the network's wins
    plain = touched & (cur < 1) if retry and refine and C.RETRY_UNREFINED else torch.zeros_like(touched)
    plain = plain.nonzero(as_tuple=True)[0]
    shape = torch.cat([plain, shape])
    force = torch.cat([torch.full((len(plain), K), -1, dtype=torch.long, device=dev), force])
    extend = torch.cat([torch.zeros(len(plain), *blocks.shape[1:], dtype=blocks.dtype, device=dev), extend])
    if not len(shape):
        return blocks
    rows = torch.ones(len(shape), dtype=torch.bool, device=dev)
    rows[:len(plain)] = False
    alt = model.infer(target[shape], refine=refine, polish=polish, settle=False, refit=False,
                     sidestep=0, append=False, force=force, extend=extend, refine_rows=rows)["blocks"]
    sc = iou_batch(tgt[shape], execute(alt, size=tgt.shape[-1]))
    if C.PRIOR_RECHECK:  # of two exact drawings or more, one a template would write
        exact = sc >= 1
        tied = torch.zeros(len(tgt), dtype=torch.long, device=dev).index_add_(0, shape, exact.long())[shape] > 1
        tied &= exact
        if bool(tied.any()):
            sc[tied] += C.PRIOR_BONUS * (exact_share(alt[tied], tgt[shape[tied]], drawn_exact=exact[tied]) > 0)
    first = first_best(sc, shape, cur)
    won = (first < len(sc)).nonzero(as_tuple=True)[0]
    blocks = blocks.clone()
    blocks[won] = alt[first[won]]
    return blocks


def _append_again(model, target, blocks, *, refine: int, polish: int) -> torch.Tensor:
    """The second append of :func:`decode`: shapes still not drawn exactly, within
    ``C.RETRY_MIN_IOU``, are decoded on from their program as it stands after the
    refits (a part the first append could not place while others were wrong),
    refined, polished and refitted; kept when it raises the IoU.
    (B, K, 3, 8) -> same."""
    from img2prog.search import first_best
    from img2prog.executor.symbolic import execute
    from img2prog.metrics.shape import iou_batch

    tgt = target[:, 0] > 0.5
    cur = iou_batch(tgt, execute(blocks, size=tgt.shape[-1]))
    room = blocks[:, -1, 0, 0] == C.ID_VACANT
    rows = ((cur < 1) & (cur >= C.RETRY_MIN_IOU) & room).nonzero(as_tuple=True)[0]
    if not len(rows):
        return blocks
    alt = model.infer(target[rows], refine=refine, polish=polish, settle=False, sidestep=0, append=False,
                     extend=blocks[rows])["blocks"]
    sc = iou_batch(tgt[rows], execute(alt, size=tgt.shape[-1]))
    first = first_best(sc, rows, cur)
    won = (first < len(sc)).nonzero(as_tuple=True)[0]
    blocks = blocks.clone()
    blocks[won] = alt[first[won]]
    return blocks


def _refit(target: torch.Tensor, blocks: torch.Tensor, *, polish: int, rows: torch.Tensor | None = None):
    """The refits of :meth:`ProgramGenerator.infer` (seat columns, tilted backs, missed
    stars, stars, segments, loops, bars on beams, rear posts, rear pairs), each
    program they move polished again; only the shapes ``rows`` when given.  Each refit
    keeps a change only where it raises the IoU, so shapes drawn exactly are left out
    from the start (most of a batch: each refit would score them again).
    (B, N, N, N) bool, (B, K, 3, 8) -> (B, K, 3, 8)."""
    from img2prog.search.common import _draws_as

    blocks = blocks.clone()
    rows = torch.arange(len(blocks), device=blocks.device) if rows is None else rows
    if len(rows):
        rows = rows[~_draws_as(blocks[rows], target[rows], size=target.shape[-1])]
    if len(rows):
        blocks[rows] = _refit_all(target[rows], blocks[rows], polish=polish)
    return blocks


def _refit_all(target: torch.Tensor, blocks: torch.Tensor, *, polish: int) -> torch.Tensor:
    """:func:`_refit`'s chain on every shape.  (B, N, N, N) bool, (B, K, 3, 8) -> same."""
    from img2prog.search import (add_missed_stars, polish_programs, refit_backs, refit_bars_on_beams, refit_columns, refit_lines, refit_loops, refit_rear_pairs, refit_rear_posts, refit_spokes, unwrap_single_loops)

    blocks = blocks.clone()
    plain = unwrap_single_loops(blocks)  # a part in loops of one copy is a part the loop refit may wrap
    fit = refit_backs(target, refit_columns(target, plain))
    fit = refit_lines(target, refit_spokes(target, add_missed_stars(target, fit)))
    fit = refit_rear_posts(target, refit_bars_on_beams(target, refit_loops(target, fit)))
    fit = refit_rear_pairs(target, fit)
    moved = (fit != plain).flatten(1).any(1).nonzero(as_tuple=True)[0]
    if len(moved):
        blocks[moved] = polish_programs(target[moved], fit[moved], rounds=polish)
    return blocks


def _add_missed(target: torch.Tensor, blocks: torch.Tensor, *, polish: int) -> torch.Tensor:
    """The missed-part step of :meth:`ProgramGenerator.infer`: for shapes drawn at least
    ``C.MISSED_MIN_IOU`` well, the best of :func:`~img2prog.search.missed_parts`
    (of exact ones, one a template would write first), polished, where it raises the
    IoU; a program with no room for a block is settled first (parts written twice
    over, loops written as copies).  Up to ``C.MISSED_ROUNDS`` times, each after the
    first only for the shapes the one before gained a part for and did not make exact
    (two parts missed: an arm's beams and the back support).
    (B, N, N, N) bool, (B, K, 3, 8) -> (B, K, 3, 8)."""
    rows = torch.arange(len(blocks), device=blocks.device)
    blocks = blocks.clone()
    for _ in range(C.MISSED_ROUNDS):
        new, gained = _add_missed_once(target[rows], blocks[rows], polish=polish)
        blocks[rows] = new
        rows = rows[gained]
        if not len(rows):
            break
    return blocks


def _add_missed_once(target: torch.Tensor, blocks: torch.Tensor, *, polish: int):
    """One round of :func:`_add_missed`: the programs and (B,) bool, those that gained a
    part and still do not draw their shape exactly."""
    from img2prog.search import first_best, missed_parts, polish_programs, settle_programs
    from img2prog.executor.symbolic import execute
    from img2prog.metrics.shape import iou_batch

    N = target.shape[-1]
    none = torch.zeros(len(blocks), dtype=torch.bool, device=blocks.device)
    cur = iou_batch(target, execute(blocks, size=N))
    rows = ((cur < 1) & (cur >= C.MISSED_MIN_IOU)).nonzero(as_tuple=True)[0]
    if not len(rows):
        return blocks, none
    base = blocks[rows]
    full = base[:, -1, 0, 0] != C.ID_VACANT  # settled, a program often takes fewer blocks
    if bool(full.any()):
        base[full] = settle_programs(base[full], size=N)
    cand, own = missed_parts(target[rows], base)
    if not len(cand):
        return blocks, none
    shape = rows[own]
    sc = iou_batch(target[shape], execute(cand, size=N))
    exact = sc >= 1
    if C.PRIOR_RECHECK and bool(exact.any()):
        sc[exact] += C.PRIOR_BONUS * (exact_share(cand[exact], target[shape[exact]], drawn_exact=exact[exact]) > 0)
    first = first_best(sc, shape, cur)
    won = (first < len(sc)).nonzero(as_tuple=True)[0]
    blocks = blocks.clone()
    if len(won):
        blocks[won] = polish_programs(target[won], cand[first[won]], rounds=polish)
    gained = none.clone()
    gained[won] = iou_batch(target[won], execute(blocks[won], size=N)) < 1
    return blocks, gained


def infer_pair(pair, target: torch.Tensor, **search) -> dict[str, torch.Tensor]:
    """:meth:`ProgramGenerator.infer` of the first, the second's where it does better."""
    from img2prog.executor.symbolic import execute
    from img2prog.metrics.shape import iou_batch

    out = pair.first.infer(target, **search)
    internal = search.get("soft") or any(search.get(k) is not None for k in ("force", "extend", "refine_rows"))
    if internal or not (search.get("retry") and search.get("polish")):
        return out
    blocks, tgt = out["blocks"], target[:, 0] > 0.5
    N, settled = tgt.shape[-1], search.get("settle", True)
    iou = iou_batch(tgt, execute(blocks, size=N))
    share = exact_share(blocks, tgt, settled=settled, drawn_exact=iou == 1)
    again = (((iou < 1) | (share == 0)) & tgt.flatten(1).any(1)).nonzero(as_tuple=True)[0]
    if not len(again):
        return out
    alt = pair.second.infer(target[again], **search)["blocks"]
    iou2 = iou_batch(tgt[again], execute(alt, size=N))
    share2 = exact_share(alt, tgt[again], settled=settled, drawn_exact=iou2 == 1)
    better = (iou2 > iou[again]) | ((iou2 == 1) & (iou[again] == 1) & (share2 > 0))
    blocks = blocks.clone()
    blocks[again[better]] = alt[better]
    return {"blocks": blocks}
