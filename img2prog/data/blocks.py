"""Single-block training data for the neural program executor, drawn on the fly.

The executor learns to draw ONE block (a statement, or a For loop around one) at a
time, as the reference's does: its training samples are single blocks taken from the
template programs, plus a share of empty (vacant) blocks, with noised inputs (soft
one-hot tokens, arguments +-0.3).  Targets come from the symbolic executor:
``execute(blocks[:, None], size=N)``.

Kinds (see :func:`img2prog.dsl.encoding.block_kinds`): a *single statement* is
``[P, 0, 0]``; a *compound* block is a loop, ``[T, P, 0]``, ``[T, T, P]`` or
``[R, P, 0]``; an *empty* block is all zeros.
"""
from __future__ import annotations

import numpy as np
import torch

from img2prog.core import constants as C
from img2prog.core.errors import Img2ProgError, ShapeError

DEFAULT_MIX = {"chair": 0.4, "table": 0.3, "bed": 0.075, "bench": 0.075, "sofa": 0.075, "cabinet": 0.075}
"""Category weights of the training blocks (the generator's mix)."""

TOKEN_CONFIDENCE: tuple[float, float] = (0.7, 1.0)
"""Noised inputs: the true token's probability is drawn from this range."""

ARG_NOISE: float = 0.3
"""Noised inputs: used argument slots move by U(-ARG_NOISE, ARG_NOISE) voxels (never
across a rounding boundary, so the target stays the clean block's)."""


def _seed_list(seed) -> list[int]:
    out = [int(v) for v in np.atleast_1d(seed)]
    if any(v < 0 for v in out):
        raise Img2ProgError(f"seed: expected non-negative ints, got {seed!r}")
    return out


def sample_training_blocks(count: int, seed, *, mix: dict | None = None, empty_share: float = 0.1,
                           per_program: int = 1, jitter: float = 0.0) -> np.ndarray:
    """Draw ``count`` single blocks ``(count, 3, 8)`` int64.

    Each non-empty block is a random non-vacant block of a random template program of
    a random category (weights ``mix``, default :data:`DEFAULT_MIX`); a share
    ``empty_share`` of the blocks (drawn per block) is all zeros.

    Args:
        count: number of blocks.
        seed: an int or a sequence of non-negative ints; program j is drawn from
            ``default_rng([*seed, 1, j])``, the empty / jitter choices from
            ``default_rng([*seed, 0])``: the same arguments give the same blocks.
        mix: category -> weight.
        empty_share: probability of an empty block.
        per_program: take up to this many distinct blocks from each program drawn
            (1: every block from its own program; more: cheaper, the blocks of one
            program sit side by side in the output).
        jitter: probability of moving a block's primitive by a random integer offset
            in [-2, 2] on each axis (its first three arguments); widens the training
            set beyond the templates' exact positions.

    Returns:
        (count, 3, 8) int64 blocks.

    Example:
        >>> b = sample_training_blocks(8, 0, empty_share=0.0)
        >>> b.shape, bool((b[:, 0, 0] != 0).all())
        ((8, 3, 8), True)
    """
    from img2prog.data.programs import category_mix
    from img2prog.data.sampling import sample_program
    from img2prog.dsl.encoding import block_kinds, to_blocks

    if isinstance(count, bool) or not isinstance(count, (int, np.integer)) or count < 0:
        raise Img2ProgError(f"count: expected a non-negative int, got {count!r}")
    if not 0.0 <= float(empty_share) <= 1.0:
        raise Img2ProgError(f"empty_share: expected a value in [0, 1], got {empty_share!r}")
    if isinstance(per_program, bool) or not isinstance(per_program, (int, np.integer)) or per_program < 1:
        raise Img2ProgError(f"per_program: expected a positive int, got {per_program!r}")
    seed = _seed_list(seed)
    cats, p = category_mix(mix or DEFAULT_MIX)
    master = np.random.default_rng(seed + [0])
    empty = master.random(count) < empty_share
    shift = master.integers(-2, 3, size=(count, 3))
    moved = master.random(count) < jitter
    out = np.zeros((count, C.NUM_STEPS, C.ROW_WIDTH), dtype=np.int64)
    slots = np.flatnonzero(~empty)
    j, pos = 0, 0
    while pos < len(slots):
        rng = np.random.default_rng(seed + [1, j])
        j += 1
        cat = cats[int(rng.choice(len(cats), p=p))]
        prog, _ = sample_program(cat, rng)
        blocks = to_blocks(prog)
        live = np.flatnonzero(block_kinds(blocks[..., 0]) > 0)
        take = rng.choice(live, size=min(per_program, len(live), len(slots) - pos), replace=False)
        out[slots[pos:pos + len(take)]] = blocks[take]
        pos += len(take)
    if jitter > 0:
        kinds = block_kinds(out[..., 0])
        step = np.where(kinds == 3, 2, np.where(kinds >= 2, 1, 0))
        rows = np.flatnonzero(moved & (kinds > 0))
        out[rows, step[rows], 1:4] += shift[rows]
    return out


def block_kind_names(blocks) -> np.ndarray:
    """``(M, 3, 8)`` blocks -> ``(M,)`` str: ``"empty"``, ``"single"``, ``"compound"``
    (or ``"invalid"`` for a non-empty block that fits no block form)."""
    kinds = _kinds(blocks)
    empty = ~np.asarray(blocks).reshape(len(kinds), -1).any(1)
    names = np.where(kinds == 1, "single", np.where(kinds >= 2, "compound", "invalid"))
    return np.where(empty, "empty", names)


def _kinds(blocks) -> np.ndarray:
    from img2prog.dsl.encoding import block_kinds

    b = np.asarray(blocks.cpu() if isinstance(blocks, torch.Tensor) else blocks)
    if b.ndim != 3 or b.shape[1:] != (C.NUM_STEPS, C.ROW_WIDTH):
        raise ShapeError(f"blocks: expected shape (M, {C.NUM_STEPS}, {C.ROW_WIDTH}), got {tuple(b.shape)}")
    return block_kinds(np.rint(b[..., 0]).astype(np.int64))


def is_compound(blocks) -> np.ndarray:
    """``(M, 3, 8)`` blocks -> ``(M,)`` bool: True for loops (``[T, P, 0]``,
    ``[T, T, P]``, ``[R, P, 0]``), False for single statements and empty blocks.

    Example:
        >>> b = np.zeros((2, 3, 8), dtype=np.int64)
        >>> b[0, 0, 0] = 1; b[1, 0, 0] = 19; b[1, 1, 0] = 1
        >>> is_compound(b).tolist()
        [False, True]
    """
    return _kinds(blocks) >= 2


def _torch_generator(rng) -> torch.Generator:
    if isinstance(rng, torch.Generator):
        return rng
    if isinstance(rng, np.random.Generator):
        g = torch.Generator()
        g.manual_seed(int(rng.integers(0, 2 ** 62)))
        return g
    if isinstance(rng, (int, np.integer)) and not isinstance(rng, bool):
        g = torch.Generator()
        g.manual_seed(int(rng))
        return g
    raise Img2ProgError(f"rng: expected a torch.Generator, numpy Generator or int seed, got {type(rng).__name__}")


def clean_inputs(blocks) -> tuple[torch.Tensor, torch.Tensor]:
    """Blocks ``(..., 3, 8)`` -> exact inputs: tokens ``(..., 3)`` int64 and
    arguments ``(..., 3, 7)`` float32 (voxel units)."""
    b = torch.as_tensor(blocks)
    if b.dim() < 2 or tuple(b.shape[-2:]) != (C.NUM_STEPS, C.ROW_WIDTH):
        raise ShapeError(f"blocks: expected shape (..., {C.NUM_STEPS}, {C.ROW_WIDTH}), got {tuple(b.shape)}")
    return b[..., 0].round().long(), b[..., 1:].float()


def noisy_inputs(blocks, rng, *, confidence: tuple[float, float] = TOKEN_CONFIDENCE,
                 arg_noise: float = ARG_NOISE) -> tuple[torch.Tensor, torch.Tensor]:
    """The training inputs of the executor for blocks ``(M, 3, 8)``.

    Tokens become soft one-hots: the true ID gets probability ``U(*confidence)``, the
    rest is spread over the other 21 IDs with random (Dirichlet(1)) shares.  The used
    argument slots of each step (per its true ID) move by ``U(-arg_noise, arg_noise)``;
    unused slots stay 0.

    Args:
        blocks: (M, 3, 8) int blocks (numpy or torch).
        rng: a ``torch.Generator``, a ``numpy.random.Generator`` or an int seed.

    Returns:
        ``probs`` (M, 3, 22) float32 (rows sum to 1) and ``args`` (M, 3, 7) float32,
        on the blocks' device (CPU for numpy).

    Example:
        >>> b = sample_training_blocks(4, 0)
        >>> p, a = noisy_inputs(b, 0)
        >>> p.shape, a.shape, bool(torch.allclose(p.sum(-1), torch.ones(4, 3)))
        (torch.Size([4, 3, 22]), torch.Size([4, 3, 7]), True)
    """
    from img2prog.dsl.encoding import arg_mask

    b = torch.as_tensor(blocks)
    if b.dim() != 3 or tuple(b.shape[1:]) != (C.NUM_STEPS, C.ROW_WIDTH):
        raise ShapeError(f"blocks: expected shape (M, {C.NUM_STEPS}, {C.ROW_WIDTH}), got {tuple(b.shape)}")
    g = _torch_generator(rng)
    tok, args = clean_inputs(b)
    if tok.numel() and (int(tok.min()) < 0 or int(tok.max()) >= C.VOCAB_SIZE):
        raise ShapeError(f"blocks: statement IDs must lie in [0, {C.VOCAB_SIZE - 1}]")
    M = tok.shape[0]
    lo, hi = confidence
    top = lo + (hi - lo) * torch.rand(M, C.NUM_STEPS, 1, generator=g)
    rest = -torch.log(torch.rand(M, C.NUM_STEPS, C.VOCAB_SIZE, generator=g).clamp_min(1e-12))  # Exp(1)
    onehot = torch.nn.functional.one_hot(tok.cpu(), C.VOCAB_SIZE).float()
    rest = rest * (1 - onehot)
    rest = rest / rest.sum(-1, keepdim=True).clamp_min(1e-12)
    probs = onehot * top + rest * (1 - top)
    noise = (torch.rand(M, C.NUM_STEPS, C.MAX_ARGS, generator=g) * 2 - 1) * arg_noise
    args = args.cpu() + noise * arg_mask(tok.cpu()).float()
    return probs.to(b.device), args.to(b.device)


__all__ = ["DEFAULT_MIX", "block_kind_names", "clean_inputs", "is_compound", "noisy_inputs",
           "sample_training_blocks"]
