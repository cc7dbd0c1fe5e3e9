"""Helpers for tests: random valid programs and a hypothesis strategy of them.

Kept in the package (like kornia's ``testing``) so that every test module, and
users fuzzing their own code, draw programs the same way.
"""
from __future__ import annotations

import numpy as np

from img2prog.core import constants as C
from img2prog.dsl.program import Draw, For, Program, geometry_count


def random_draw(rng: np.random.Generator, *, rotatable: bool = False, span: int = 12) -> Draw:
    """A random valid Draw with values in [-span, span] (sizes in [0, span])."""
    ids = sorted(C.ROTATABLE) if rotatable else sorted(C.DRAW_NAMES)
    sid = int(rng.choice(ids))
    sem, shape = C.DRAW_NAMES[sid]
    P = tuple(int(v) for v in rng.integers(-span, span + 1, 3))
    G = [int(v) for v in rng.integers(0, span + 1, geometry_count(sid))]
    if sid == C.ID_LINE:
        G = [int(v) for v in rng.integers(-span, span + 1, 3)] + [int(rng.integers(1, 3))]
    if sid == C.ID_BACK:
        G[3] = int(rng.integers(-4, 5))
    return Draw(sem, shape, P, tuple(G))


def random_program(rng: np.random.Generator, *, max_statements: int = 6, max_depth: int = 2,
                   blocks_only: bool = False) -> Program:
    """A random valid program; ``blocks_only`` keeps to what the block form holds."""

    def statement(depth: int):
        r = rng.random()
        if depth >= max_depth or r < 0.5:
            return random_draw(rng)
        n = int(rng.integers(1, 5))
        if r < 0.65:
            return For(n, "Rotation", (random_draw(rng, rotatable=True),), k=int(rng.integers(-2, 3)))
        u = tuple(int(v) for v in rng.integers(-6, 7, 3))
        if blocks_only:  # For(Draw) or, at the top, For(For(Draw))
            body = (random_draw(rng),)
            if depth == 0 and rng.random() < 0.4:
                body = (For(int(rng.integers(1, 4)), "Translation", body,
                            u=tuple(int(v) for v in rng.integers(-6, 7, 3))),)
            return For(n, "Translation", body, u=u)
        body = tuple(statement(depth + 1) for _ in range(int(rng.integers(1, 3))))
        return For(n, "Translation", body, u=u)

    limit = min(max_statements, C.NUM_BLOCKS) if blocks_only else max_statements
    return tuple(statement(0) for _ in range(int(rng.integers(0, limit + 1))))


def programs(*, blocks_only: bool = False, max_statements: int = 6):
    """A hypothesis strategy of valid programs (drawn from a seeded generator)."""
    from hypothesis import strategies as st

    return st.integers(0, 2**32 - 1).map(
        lambda s: random_program(np.random.default_rng(s), blocks_only=blocks_only,
                                 max_statements=max_statements))


def held_out_shape(index: int, *, seed: int = C.EVAL_SEED):
    """Shape ``index`` of ``evaluate generator``'s held-out stream (tables and chairs):
    its canonical label (1, K, 3, 8) and its voxels as an input (1, 1, N, N, N) float."""
    import torch

    from img2prog.data.programs import sample_blocks
    from img2prog.search import settle_programs
    from img2prog.executor.symbolic import execute

    raw = sample_blocks({"table": 1.0, "chair": 1.0}, index + 1, [seed], settle=False)[0]
    truth = settle_programs(torch.from_numpy(raw[index:]))
    return truth, execute(truth).unsqueeze(1).float()
