"""Template programs as block tensors for training and evaluation, drawn on the fly."""
from __future__ import annotations

import numpy as np

from img2prog.core import constants as C


def category_mix(weights: dict[str, float]) -> tuple[list[str], np.ndarray]:
    from img2prog.core.errors import Img2ProgError
    from img2prog.data.sampling import CATEGORIES

    cats = list(weights)
    for c in cats:
        if c not in CATEGORIES:
            raise Img2ProgError(f"unknown category {c!r}: expected one of {', '.join(CATEGORIES)}")
    p = np.asarray([weights[c] for c in cats], dtype=float)
    return cats, p / p.sum()


def sample_blocks(weights: dict[str, float], count: int, seed, *,
                  settle: bool = True) -> tuple[np.ndarray, list[str]]:
    """``count`` template programs in block form ``(count, 10, 3, 8)`` int64, and their
    categories.  Sample i is drawn from ``default_rng([*seed, i])``: any subset can be
    made again alone.

    With ``settle`` (the labels networks learn and are scored on) each program is put
    in the canonical form of :func:`img2prog.search.settle_programs`: the
    same shape, and of the programs drawing it the one inference writes.  A template
    samples, say, a base's thickness under a support of the same footprint, which no
    drawing shows; labels that keep it could not be matched by any method."""
    from img2prog.data.sampling import sample_program
    from img2prog.dsl.encoding import to_blocks

    cats, p = category_mix(weights)
    seed = list(np.atleast_1d(seed))
    out = np.zeros((count, C.NUM_BLOCKS, C.NUM_STEPS, C.ROW_WIDTH), dtype=np.int64)
    names = []
    for i in range(count):
        rng = np.random.default_rng(seed + [i])
        cat = cats[int(rng.choice(len(cats), p=p))]
        prog, _ = sample_program(cat, rng)
        out[i] = to_blocks(prog)
        names.append(cat)
    if settle and count:
        import torch

        from img2prog.search import settle_programs

        out = settle_programs(torch.from_numpy(out)).numpy()
    return out, names
