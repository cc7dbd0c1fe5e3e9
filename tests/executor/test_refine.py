"""Execution-guided refinement: proposals are kept only when they raise the IoU."""
import torch

from img2prog.core import constants as C
from img2prog.executor import execute
from img2prog.executor.refine import refine_blocks


def leg_loop(s1=-8, r1=2):
    b = torch.zeros(1, 3, 8, dtype=torch.long)
    b[0, 0] = torch.tensor([C.ID_TRANSLATE, 2, 0, 12, 0, 0, 0, 0])
    b[0, 1] = torch.tensor([C.ID_LEG_CUBOID, -16, s1, -8, 12, r1, 2, 0])
    return b


def top():
    b = torch.zeros(1, 3, 8, dtype=torch.long)
    b[0, 0] = torch.tensor([C.ID_TOP_SQUARE, -4, 0, 0, 2, 10, 0, 0])
    return b


def run(target_blocks, canvas_blocks, block, moves):
    target = execute(target_blocks[None])
    canvas = execute(canvas_blocks[None]) if canvas_blocks is not None else torch.zeros_like(target)
    return refine_blocks(target, canvas, block, torch.tensor([moves]))


def test_the_right_value_is_taken_and_a_wrong_one_is_not():
    truth = torch.cat([top(), leg_loop()])
    off = leg_loop(s1=-7)
    # step 1 (the leg), slot 1 (s1): proposals -9 (worse) and -8 (right)
    got = run(truth, top(), off, [[1, 1, -9], [1, 1, -8]])
    assert torch.equal(got, leg_loop())
    got = run(truth, top(), leg_loop(), [[1, 1, -9], [1, 1, -7]])
    assert torch.equal(got, leg_loop())  # already right: nothing moves


def test_two_moves_in_one_block_and_padding():
    truth = torch.cat([top(), leg_loop()])
    off = leg_loop(s1=-7, r1=3)
    got = run(truth, top(), off, [[-1, 0, 0], [1, 4, 2], [1, 1, -8]])
    assert torch.equal(got, leg_loop())


def test_ties_keep_the_network_value():
    # the top is drawn already: a leg one voxel taller hides inside it, so no proposal wins
    truth = torch.cat([top(), leg_loop()])
    tall = leg_loop()
    tall[0, 1, 4] = 13
    got = run(truth, top(), tall, [[1, 3, 12]])
    assert torch.equal(got, tall)


def test_vacant_blocks_and_batches():
    truth = torch.cat([top(), leg_loop()])
    target = execute(torch.stack([truth, truth]))
    canvas = execute(torch.stack([top(), top()]))
    block = torch.cat([torch.zeros(1, 3, 8, dtype=torch.long), leg_loop(s1=-7)])
    moves = torch.tensor([[[1, 1, -8]], [[1, 1, -8]]])
    got = refine_blocks(target, canvas, block, moves)
    assert torch.equal(got[0], block[0]) and torch.equal(got[1], leg_loop()[0])
