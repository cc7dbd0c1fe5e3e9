"""Tilted backs (ID 15) drawn voxel for voxel as the reference's renderer draws them.

The reference (``render_one_step_new`` in shape2prog's ``misc.py``, which calls
``draw_tilt_back`` in ``programs/utils.py``) draws a back layer by layer: for each
a0 index ``16 + h + k``, k in [0, t), it stops at index 32, clamps the index into
[0, 32] (a layer below the grid is drawn on a0 = 0, not dropped), and fills a1 from
``16 + rint(g / t * k + s1)`` (float64, half to even, ``s1`` inside the rounding) for
``r1`` voxels, each slice bound clamped to [0, 32]; a2 is the plain ``[s2, s2 + r2)``.
:func:`reference_back` below is that loop, written out here; the fast executor must
agree with it on the templates' backs and on every argument the reference's chair
samplers give a back.
"""
import itertools

import numpy as np
import pytest
import torch

from img2prog.core import constants as C
from img2prog.data.sampling import sample_programs
from img2prog.executor import draw_primitives, execute, unroll

N = 32


def _cut(v: int) -> int:
    return min(max(v, 0), N)


def reference_back(grid: np.ndarray, row) -> None:
    """Draw one ID 15 row on a 32^3 grid by the reference's loop, one layer at a time."""
    sid, h, s1, s2, t, r1, r2, g = (int(v) for v in row)
    assert sid == C.ID_BACK
    amount = np.float64(g) if t == 0 else np.float64(g) / np.float64(t)
    for layer in range(16 + h, 16 + h + t):
        if layer == N:
            break
        assert layer < N, "the reference indexes past the grid here (IndexError)"
        start = 16 + int(np.rint(amount * np.float64(layer - 16 - h) + np.float64(s1)))
        grid[_cut(layer), _cut(start):_cut(start + r1), _cut(16 + s2):_cut(16 + s2 + r2)] = True


def _reference(rows) -> np.ndarray:
    """(R, 8) back rows -> (R, 32, 32, 32) bool, each row drawn alone."""
    out = np.zeros((len(rows), N, N, N), dtype=bool)
    for grid, row in zip(out, rows):
        reference_back(grid, row)
    return out


def _fast(rows) -> np.ndarray:
    """(R, 8) back rows -> (R, 32, 32, 32) bool from the executor, each row drawn alone."""
    return draw_primitives(torch.as_tensor(np.asarray(rows, dtype=np.int64))[:, None, :]).numpy()


def _mismatches(rows, chunk: int = 512) -> list:
    rows = np.asarray(rows, dtype=np.int64)
    bad = []
    for i in range(0, len(rows), chunk):
        part = rows[i:i + chunk]
        diff = (_fast(part) != _reference(part)).any((1, 2, 3))
        bad += part[diff].tolist()
    return bad


def test_reference_back_spells_out_the_rounding():
    # the worked cases that tell the rounding apart: a half shift rounds to the even start
    g = np.zeros((N, N, N), dtype=bool)
    reference_back(g, [C.ID_BACK, 0, 5, 0, 8, 2, 1, 2])  # g / t * 2 = 0.5: rint(5.5) = 6
    assert g[18, 22:24, 16].all() and not g[18, 21, 16]
    g[:] = False
    reference_back(g, [C.ID_BACK, 0, 4, 0, 8, 2, 1, 2])  # rint(4.5) = 4
    assert g[18, 20:22, 16].all() and not g[18, 22, 16]
    g[:] = False
    reference_back(g, [C.ID_BACK, -18, 0, 0, 4, 1, 1, 4])  # layers -2..1: three land on a0 = 0
    assert g[0, 16:19, 16].all() and g[1, 19, 16] and int(g.sum()) == 4


def _template_backs(category: str, count: int, seed: int):
    """Every ID 15 row (loops unrolled) of ``count`` seeded samples of ``category``,
    by program: [(program, back rows)], programs with a back only."""
    out = []
    for program, _ in sample_programs(category, count, seed=seed):
        rows = unroll(program)
        backs = rows[rows[:, 0] == C.ID_BACK]
        if len(backs):
            out.append((program, backs))
    return out


def test_chair_template_backs_draw_as_the_reference():
    """The chair templates (the reference's samplers, ported): every back of 400 seeded
    chairs, tilted or not, drawn alone and in its whole program."""
    progs = _template_backs("chair", 400, seed=15)
    rows = np.concatenate([b for _, b in progs])
    assert (rows[:, 7] != 0).sum() > 200 and len(set(rows[:, 7].tolist())) == 5  # tilts 0..4, all of them
    bad = _mismatches(rows)
    assert not bad, f"{len(bad)} of {len(rows)} backs differ from the reference, e.g. {bad[:3]}"
    # in whole programs too, through the program path: each program's voxels minus
    # everything but its backs are the reference's backs
    drawn = execute([p for p, _ in progs]).numpy()
    for (p, backs), got in zip(progs, drawn):
        want = _reference(backs).any(0)
        rest = unroll(p)
        others = draw_primitives(torch.from_numpy(rest[rest[:, 0] != C.ID_BACK][None]))[0].numpy()
        assert np.array_equal(got, want | others)


@pytest.mark.parametrize("category", ["bed", "bench", "sofa"])
def test_other_template_backs_draw_as_the_reference(category):
    rows = np.concatenate([b for _, b in _template_backs(category, 150, seed=15)])
    bad = _mismatches(rows)
    assert not bad, f"{len(bad)} of {len(rows)} backs differ from the reference, e.g. {bad[:3]}"


def test_every_sampler_back_draws_as_the_reference():
    """Exhaustive over the arguments the reference's chair samplers give a back (tilt
    0-4, thickness 1-4, height 5-18, a1 start about -6..12, in both parities), on a
    grid wide enough that nothing clips; then the grid's edges."""
    rows = [[C.ID_BACK, h, s1, -8, t, r1, 16, g]
            for h, s1, t, r1, g in itertools.product((-6, -5), range(-7, 13), range(1, 21), range(1, 5), range(5))]
    bad = _mismatches(rows)
    assert not bad, f"{len(bad)} of {len(rows)} backs differ from the reference, e.g. {bad[:3]}"


def test_backs_at_the_grid_edges_draw_as_the_reference():
    """Backs leaving the grid: below a0 = 0 (drawn on a0 = 0), past a0 = 31, past
    either a1 end, negative tilts and empty sizes."""
    rows = [[C.ID_BACK, h, s1, s2, t, r1, r2, g]
            for h, s1, (s2, r2), t, r1, g in itertools.product(
                (-24, -20, -17, -16, -15, 0, 9, 13, 15, 16), (-19, -17, -4, 3, 4, 13, 14),
                ((-8, 16), (-20, 6), (14, 5)), (0, 1, 2, 5, 7, 12, 19), (0, 1, 3), range(-4, 5))]
    bad = _mismatches(rows)
    assert not bad, f"{len(bad)} of {len(rows)} backs differ from the reference, e.g. {bad[:3]}"


def test_backs_in_blocks_and_packed_draw_as_the_reference():
    """The blocks path (a back in a translation loop) and the packed output agree."""
    blocks = torch.zeros(3, C.NUM_BLOCKS, C.NUM_STEPS, C.ROW_WIDTH, dtype=torch.long)
    blocks[0, 0, 0] = torch.tensor([C.ID_BACK, 3, 5, -5, 8, 2, 10, 2])
    blocks[1, 0, :2] = torch.tensor([[C.ID_TRANSLATE, 3, 0, 1, 0, 0, 0, 0], [C.ID_BACK, -2, 5, -6, 14, 2, 4, 1]])
    blocks[2, 0, :2] = torch.tensor([[C.ID_TRANSLATE, 2, -3, 0, 4, 0, 0, 0], [C.ID_BACK, -15, 3, -8, 10, 3, 4, 3]])
    want = np.zeros((3, N, N, N), dtype=bool)
    want_rows = [[[C.ID_BACK, 3, 5, -5, 8, 2, 10, 2]],
                 [[C.ID_BACK, -2, 5 + c, -6, 14, 2, 4, 1] for c in range(3)],
                 [[C.ID_BACK, -15 - 3 * c, 3, -8 + 4 * c, 10, 3, 4, 3] for c in range(2)]]
    for grid, rows in zip(want, want_rows):
        for row in rows:
            reference_back(grid, row)
    assert np.array_equal(execute(blocks).numpy(), want)
    packed = execute(blocks, packed=True).numpy()
    assert np.array_equal(np.unpackbits(packed, axis=-1, bitorder="little")[..., :N].astype(bool), want)
