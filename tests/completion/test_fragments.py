"""Synthetic fragments: thin parts found and dropped, deterministic draws, valid grids."""
import torch

from img2prog.completion.fragments import FragmentConfig, make_fragments, part_grids, thin_parts
from img2prog.dsl.encoding import to_blocks
from img2prog.dsl.text import parse_program
from img2prog.executor.symbolic import execute

TABLE = """Draw(Top, Rectangle, P=(7, 0, 0), G=(2, 10, 12))
For(2, Translation, u=(0, 0, 20))
  For(2, Translation, u=(0, 16, 0))
    Draw(Leg, Cuboid, P=(-16, -9, -11), G=(23, 2, 2))
  EndFor
EndFor
"""


def _table():
    return torch.from_numpy(to_blocks(parse_program(TABLE)))[None]


def test_thin_parts_are_the_legs_not_the_top():
    parts = part_grids(_table(), size=32)
    assert parts.shape == (1, 10, 32, 32, 32)
    assert torch.equal(parts.any(1), execute(_table(), size=32))  # the parts draw the whole shape
    thin = thin_parts(parts)[0]
    assert thin.tolist() == [False, True] + [False] * 8  # the top board is thin along one axis only


def test_dropping_thin_parts_leaves_the_top():
    only_drop = FragmentConfig(drop_thin=1.0, drop_share=1.0, carve=0.0, noise=0.0, morph=0.0, soften=0.0)
    frag = make_fragments(_table(), size=32, generator=torch.Generator().manual_seed(0), cfg=only_drop)
    top = part_grids(_table(), size=32)[0, 0]
    assert frag.shape == (1, 1, 32, 32, 32)
    assert torch.equal(frag[0, 0] > 0.5, top)


def test_cut_short_legs_keep_their_upper_part():
    cut = FragmentConfig(drop_thin=1.0, drop_share=0.0, carve=0.0, noise=0.0, morph=0.0, soften=0.0)
    frag = make_fragments(_table(), size=32, generator=torch.Generator().manual_seed(0), cfg=cut)[0, 0] > 0.5
    legs = part_grids(_table(), size=32)[0, 1]
    kept = frag & legs
    assert 0 < kept.sum() < legs.sum()
    a0 = kept.nonzero()[:, 0]
    assert a0.max() == legs.nonzero()[:, 0].max()  # the top end of the legs stays, the floor end goes


def test_fragments_are_deterministic_probabilities_and_never_empty():
    from img2prog.data.programs import sample_blocks

    blocks = torch.from_numpy(sample_blocks({"chair": 1, "table": 1}, 12, [3], settle=False)[0])
    a = make_fragments(blocks, size=32, generator=torch.Generator().manual_seed(5))
    b = make_fragments(blocks, size=32, generator=torch.Generator().manual_seed(5))
    c = make_fragments(blocks, size=32, generator=torch.Generator().manual_seed(6))
    assert torch.equal(a, b) and not torch.equal(a, c)
    assert a.dtype == torch.float32 and 0 <= a.min() and a.max() <= 1
    assert (a.flatten(1).amax(1) > 0).all()
    # fragments lose some of the shape, on average
    full = execute(blocks, size=32)
    lost = (full & ~(a[:, 0] >= 0.5)).flatten(1).sum(1).float() / full.flatten(1).sum(1)
    assert lost.mean() > 0.1
