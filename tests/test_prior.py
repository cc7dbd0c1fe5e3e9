"""The template prior: ranges against a plain loop, held-out labels plausible, programs no
template writes implausible, clean errors, and inference choosing by it."""
import json

import numpy as np
import pytest

from img2prog.core import constants as C
from img2prog.core.errors import Img2ProgError
from img2prog.data.prior import KindRanges, TemplatePrior, block_codes, build_prior, load_prior


def _slow_ranges(labels):
    """Per block kind, argument minima and maxima by a plain loop over blocks."""
    lo, hi = {}, {}
    for prog in labels:
        for blk in prog:
            if blk[0, 0] == C.ID_VACANT:
                continue
            key = tuple(int(t) for t in blk[:, 0])
            a = blk[:, 1:].reshape(-1)
            lo[key] = np.minimum(lo[key], a) if key in lo else a.copy()
            hi[key] = np.maximum(hi[key], a) if key in hi else a.copy()
    return lo, hi


def _labels(count, seed, cats=("chair", "table")):
    from img2prog.data.programs import sample_blocks

    return sample_blocks({c: 1.0 for c in cats}, count, seed)[0]


def test_ranges_match_a_plain_loop_and_merge():
    a, b = _labels(40, 11), _labels(40, 12)
    lo, hi = _slow_ranges(np.concatenate([a, b]))
    r = KindRanges.from_labels(a).merged(KindRanges.from_labels(b))
    V = C.VOCAB_SIZE
    keys = sorted(lo, key=lambda k: (k[0] * V + k[1]) * V + k[2])
    assert r.codes.tolist() == [(k[0] * V + k[1]) * V + k[2] for k in keys]
    assert np.array_equal(r.lo, np.stack([lo[k] for k in keys])) and np.array_equal(r.hi, np.stack([hi[k] for k in keys]))
    assert (r.share(np.concatenate([a, b])) > 0).all()


def test_block_codes():
    blk = np.zeros((2, 3, 8), dtype=np.int64)
    blk[0, 0, 0] = C.ID_TRANSLATE
    blk[0, 1, 0] = C.ID_LEG_CUBOID
    assert block_codes(blk).tolist() == [(C.ID_TRANSLATE * C.VOCAB_SIZE + C.ID_LEG_CUBOID) * C.VOCAB_SIZE, 0]


def test_shipped_prior_holds_held_out_labels():
    prior = load_prior()
    assert set(prior.categories) >= {"chair", "table"} and prior.meta["count_per_category"] >= 10000
    labels = _labels(300, 1_000_003)  # the evaluation's stream, never in the prior
    assert prior.plausible(labels).mean() >= 0.99


def test_programs_no_template_writes_are_implausible():
    prior = load_prior()
    labels = _labels(60, 5)
    assert prior.plausible(labels).all()
    odd = labels.copy()
    legs = odd[..., 0] == C.ID_LEG_CUBOID
    assert legs.any()
    odd[..., 4][legs] = 40  # legs 40 voxels long: more than the grid
    bad = legs.any((1, 2))
    assert not prior.plausible(odd)[bad].any() and prior.plausible(odd)[~bad].all()
    # the same blocks twice over: a multiset of kinds no program has
    many = labels[:1].copy()
    n = int((many[0, :, 0, 0] != C.ID_VACANT).sum())
    many[0, n:2 * n] = many[0, :n]
    assert not prior.plausible(many)[0]


def test_build_save_load_round_trip(tmp_path):
    from img2prog.data.prior import save_prior

    prior = build_prior(12, seed=3, chunk=5)
    path = tmp_path / "prior.json"
    save_prior(prior, path)
    again = load_prior(str(path))
    assert again.meta == {"count_per_category": 12, "seed": 3}
    labels = _labels(20, 4)
    assert np.array_equal(again.plausible(labels), prior.plausible(labels))
    assert set(again.categories) == set(prior.categories)


def test_building_in_processes_gives_the_same_prior():
    one = build_prior(6, seed=5, chunk=4)
    assert build_prior(6, seed=5, chunk=4, workers=2).to_json() == one.to_json()


def test_bad_prior_files_give_one_line_errors(tmp_path):
    missing = tmp_path / "none.json"
    with pytest.raises(Img2ProgError, match="no template prior"):
        load_prior(str(missing))
    bad = tmp_path / "bad.json"
    bad.write_text("{not json")
    with pytest.raises(Img2ProgError, match="not a template prior"):
        load_prior(str(bad))
    foreign = tmp_path / "foreign.json"
    foreign.write_text(json.dumps({"weights": [1, 2]}))
    with pytest.raises(Img2ProgError, match="not a template prior") as e:
        load_prior(str(foreign))
    assert "\n" not in str(e.value)


def test_prior_accepts_torch_blocks():
    import torch

    labels = _labels(10, 6)
    prior = TemplatePrior({"x": KindRanges.from_labels(labels)}, {})
    assert prior.plausible(torch.from_numpy(labels)).all()


_SHIPPED = __import__("img2prog.inference", fromlist=["x"]).shipped_weights("generator").is_file()


@pytest.mark.skipif(not _SHIPPED, reason="no shipped generator weights")
@pytest.mark.parametrize("index", [1157])
def test_shipped_generator_prefers_programs_templates_write(monkeypatch, index):
    # held-out shape 1157: a square base under a round support; the first decoding draws it
    # exactly as a taller support with bars at the base's corners, which no template writes
    # (the network's unrefined decoding writes the label).  (4097, a seat's side panels
    # drawn as a panel and two loops of bars, was here too: settling now straightens a
    # loop that steps along two axes and the label comes without the prior)
    import torch

    from img2prog.executor import execute
    from img2prog.inference import load_generator
    from img2prog.testing import held_out_shape

    model = load_generator()
    truth, target = held_out_shape(index)
    got = model.infer(target, refine=6, polish=8, retry=4)["blocks"]
    assert torch.equal(got, truth)
    monkeypatch.setattr(C, "PRIOR_RECHECK", False)
    other = model.infer(target, refine=6, polish=8, retry=4)["blocks"]
    assert not torch.equal(other, truth) and torch.equal(execute(other), execute(truth))
    assert not load_prior().plausible(other)[0]


def test_box_swaps_keep_the_box():
    import torch

    from img2prog.executor import execute
    from img2prog.search.prior_check import _box_swaps

    b = torch.zeros(2, 10, 3, 8, dtype=torch.long)
    b[:, 0, 0] = torch.tensor([C.ID_TOP_RECTANGLE, 5, 0, 0, 1, 6, 12, 0])
    b[0, 1, :2] = torch.tensor([[C.ID_TRANSLATE, 2, 0, 0, 19, 0, 0, 0], [C.ID_SIDEBOARD, -6, -1, -11, 11, 5, 3, 0]])
    b[1, 1, 0] = torch.tensor([C.ID_LOCKER, -6, -5, -11, 11, 9, 3, 0])  # an odd span: no centred form
    alt, owner = _box_swaps(b)
    assert torch.equal(execute(alt), execute(b)[owner])  # every rewrite draws its box
    locker = torch.tensor([C.ID_LOCKER, -6, -6, -11, 11, 10, 3, 0])
    assert (alt[owner == 0][:, 1, 1] == locker).all(1).any()
    assert not (alt[owner == 1][:, 1, 0, 0] == C.ID_SIDEBOARD).any()
    assert (alt[owner == 1][:, 1, 0, 0] == C.ID_LEG_CUBOID).any()
    assert not (alt[..., 0] == b[owner][..., 0]).all((1, 2)).any()  # each changes one ID
    # a back untilted is a box; a tilted one, the box of its layers before the first shift
    panel = torch.zeros(2, 10, 3, 8, dtype=torch.long)
    panel[0, 0, 0] = torch.tensor([C.ID_SIDEBOARD, 0, 9, -10, 13, 1, 20, 0])
    panel[1, 0, 0] = torch.tensor([C.ID_BACK, 0, 8, -10, 13, 2, 20, 3])
    alt, owner = _box_swaps(panel)
    assert (alt[owner == 0][:, 0, 0] == torch.tensor([C.ID_BACK, 0, 8, -10, 13, 2, 20, 0])).all(1).any()
    lead = alt[owner == 1]  # round(3 k / 13) is 0 for k < 3
    assert len(lead) and (lead[:, 0, 0] == torch.tensor([C.ID_BACK, 0, 8, -10, 3, 2, 20, 0])).all(1).any()
    want = execute(panel[1:])[0]
    want[C.CENTER + 3:] = False
    assert (execute(lead) == want).all()


def test_prior_check_unwrites_a_back_support_tilted_into_the_back():
    # held-out shape 3347 of stream 33000003, read by the budget pair (1.67 CPU-hours) as
    # two tilted backs: the back support written as a back tilted by one whose shifted
    # layers the back above hides. Its leading box, as a back support, draws the same
    # voxels, is plausible, and settles to the label. (The back above is 3 deep, not 2:
    # from the odd a1 start 5, the reference's rint(g / t * k + s1) shifts the 6-layer
    # back's exact half at layer 3, whose far voxel a 2-deep back above leaves seen.)
    import torch

    from img2prog.dsl import parse_program, to_blocks
    from img2prog.executor import execute
    from img2prog.search import settle_programs
    from img2prog.search.prior_check import _box_swaps, exact_share

    legs = ("Draw(Top, Rectangle, P=(-1, -2, 0), G=(3, 8, 10))\n"
            "For(2, Translation, u=(0, 15, 0))\n For(2, Translation, u=(0, 0, 19))\n"
            "  Draw(Leg, Cuboid, P=(-11, -10, -10), G=(10, 1, 1))\n EndFor\nEndFor\n"
            "For(2, Translation, u=(0, 0, 10))\n Draw(HorizontalBar, Cuboid, P=(5, -7, -6), G=(2, 12, 2))\nEndFor\n"
            "For(2, Translation, u=(0, 0, 19))\n Draw(HorizontalBar, Cuboid, P=(-8, -9, -10), G=(2, 14, 1))\nEndFor\n"
            "Draw(Back, Cuboid, P=(5, 5, -7), G=(7, 3, 14, 4))\n")

    def blocks(src):
        return torch.from_numpy(to_blocks(parse_program(src)))[None]

    truth = settle_programs(blocks(legs + "Draw(BackSupport, Cuboid, P=(2, 5, -4), G=(3, 2, 8))"))
    read = blocks(legs + "Draw(Back, Cuboid, P=(2, 5, -4), G=(6, 2, 8, 1))")
    target = execute(truth)
    assert torch.equal(execute(read), target) and exact_share(read, target) == 0
    alt, _ = _box_swaps(read)
    same = alt[(execute(alt) == target).flatten(1).all(1)]
    share = exact_share(same, target.expand(len(same), -1, -1, -1))
    assert (share > 0).any()
    assert (settle_programs(same[share > 0]) == truth).flatten(1).all(1).all()


@pytest.mark.skipif(not _SHIPPED, reason="no shipped generator weights")
@pytest.mark.parametrize("index,seed", [(432, 4_000_003), (2024, 2_000_003),
                                        (4392, 5_000_003), (3161, 7_000_003)])
def test_shipped_generator_rewrites_parts_for_the_prior(monkeypatch, index, seed):
    # held-out shape 432 of the fourth stream: a table's lockers, drawn exactly as side
    # boards of the same boxes, which no template writes; 2024 of the second: a back
    # written as a side board and its back support as a chair beam (two parts at once);
    # 4392 of the fifth: a 2 x 2 grid of chair beams written as a loop of beams and a
    # loop of bars (plausible only once settled into one nested loop); 3161 of the
    # seventh: a table's layer written as bars between its legs (no rewrite reaches it; a
    # decoding with the network's second or third choice of a block's first token does;
    # 7 of the sixth, a chair's arm panels written as beams, was here until settling
    # wrote long beams as bars).  3019 of the second and 1688 of the eleventh were here
    # too until backs were drawn as the reference rounds them: see the test below.
    import torch

    from img2prog.executor import execute
    from img2prog.inference import load_generator
    from img2prog.testing import held_out_shape

    model = load_generator()
    truth, target = held_out_shape(index, seed=seed)
    assert torch.equal(model.infer(target, refine=6, polish=8, retry=4)["blocks"], truth)
    monkeypatch.setattr(C, "PRIOR_RECHECK", False)
    other = model.infer(target, refine=6, polish=8, retry=4)["blocks"]
    assert not torch.equal(other, truth) and torch.equal(execute(other), execute(truth))
    assert not load_prior().plausible(other)[0]



@pytest.mark.skipif(not _SHIPPED, reason="no shipped generator weights")
@pytest.mark.parametrize("index,seed", [(3019, 2_000_003), (1688, 11_000_003)])
def test_shipped_generator_reads_the_label_without_the_prior_recheck(monkeypatch, index, seed):
    # held-out shape 3019 of the second stream (a chair with a tilted back, once read as
    # three backs, a block dropped, the back refitted) and 1688 of the eleventh (a part
    # grown into voxels another draws): while tilted backs rounded rint(g * k / t) the
    # generator needed the prior's recheck to read them as the labels; drawn as the
    # reference rounds them, rint(g / t * k + s1), it reads the labels either way
    import torch

    from img2prog.inference import load_generator
    from img2prog.testing import held_out_shape

    model = load_generator()
    truth, target = held_out_shape(index, seed=seed)
    assert torch.equal(model.infer(target, refine=6, polish=8, retry=4)["blocks"], truth)
    monkeypatch.setattr(C, "PRIOR_RECHECK", False)
    assert torch.equal(model.infer(target, refine=6, polish=8, retry=4)["blocks"], truth)

def test_blocks_in_range_marks_the_blocks_outside():
    labels = _labels(10, 6)
    prior = TemplatePrior({"x": KindRanges.from_labels(labels)}, {})
    inside = prior.blocks_in_range(labels)
    assert inside.shape == labels.shape[:2] and inside.all()
    odd = labels.copy()
    odd[0, 0, 0, 1] = 99  # an argument no label has
    got = prior.blocks_in_range(odd)
    assert not got[0, 0] and got[0, 1:].all() and got[1:].all()
    assert np.array_equal(prior.in_range(odd), got.all(1))


_DESK_AS_READ = """Draw(Top, Rectangle, P=(8, 0, 0), G=(1, 11, 12))
For(2, Translation, u=(0, 0, 19))
  Draw(Locker, Cuboid, P=(-9, -10, -12), G=(17, 19, 5))
EndFor
For(2, Translation, u=(0, 0, 23))
  Draw(ChairBeam, Cuboid, P=(-9, 9, -12), G=(17, 1, 1))
EndFor"""
_DESK_LABEL = """Draw(Top, Rectangle, P=(8, 0, 0), G=(1, 11, 12))
For(2, Translation, u=(0, 0, 23))
  Draw(Sideboard, Cuboid, P=(-9, 0, -12), G=(17, 10, 1))
EndFor
For(2, Translation, u=(0, 0, 18))
  Draw(Locker, Cuboid, P=(-9, -10, -11), G=(17, 19, 4))
EndFor"""


def _blocks(src):
    import torch

    from img2prog.dsl import parse_program, to_blocks

    return torch.from_numpy(to_blocks(parse_program(src)))[None]


def test_grows_push_parts_into_hidden_voxels():
    # a desk's side panels read as beams along their edge, the lockers beside them reaching
    # over the panels' place (a narrow generator's reading of held-out table 4354): only
    # growing the beam over the locker's voxels, as a panel, gives the label once settled
    import torch

    from img2prog.executor import execute
    from img2prog.search import settle_programs
    from img2prog.search.prior_check import _grows

    read, label = _blocks(_DESK_AS_READ), _blocks(_DESK_LABEL)
    drawn = execute(label)
    assert torch.equal(execute(read), drawn) and not load_prior().plausible(read)[0]
    alt, owner = _grows(read, drawn, size=C.GRID_SIZE)
    assert len(alt) and (owner == 0).all()
    assert torch.equal(execute(alt), drawn.expand(len(alt), -1, -1, -1))  # every candidate draws the same
    assert not (alt == read).flatten(1).all(1).any()  # and moves something
    assert (settle_programs(alt) == label).flatten(1).all(1).any()
    # a part with nothing around it has nowhere to grow
    alone = _blocks("Draw(Top, Rectangle, P=(8, 0, 0), G=(1, 11, 12))")
    assert len(_grows(alone, execute(alone), size=C.GRID_SIZE)[0]) == 0


def test_prior_check_grows_a_part_the_network_cut_short():
    import torch

    from img2prog.executor import execute
    from img2prog.models.generator import GeneratorConfig, ProgramGenerator
    from img2prog.search.prior_check import reconsider

    model = ProgramGenerator(GeneratorConfig(channels=(4, 4, 8), feature=16, hidden=16, embed=4)).eval()
    read, label = _blocks(_DESK_AS_READ), _blocks(_DESK_LABEL)
    target = execute(label).unsqueeze(1).float()
    got = reconsider(model, target, read, polish=C.POLISH_ROUNDS, settled=True)  # no decodings: no network
    assert torch.equal(got, label)


def test_prior_check_merges_a_back_written_as_two():
    # held-out chair 3861 of stream 35000003, read by the budget pair as two tilted
    # backs, each tilted less: one back over both, at some tilt, draws the same voxels,
    # is plausible, and settles to the label
    import torch

    from img2prog.dsl import parse_program, to_blocks
    from img2prog.executor import execute
    from img2prog.search import settle_programs
    from img2prog.search.prior_check import _back_merges, exact_share

    chair = ("Draw(Top, Rectangle, P=(-9, -1, 0), G=(4, 5, 7))\nDraw(Support, Cuboid, P=(-11, -1, 0), G=(2, 1))\n"
             "Draw(Base, Circle, P=(-13, -1, 0), G=(2, 4))\nFor(2, Translation, u=(0, 0, 7))\n"
             " Draw(HorizontalBar, Cuboid, P=(-2, -7, -4), G=(2, 9, 1))\nEndFor\n"
             "For(2, Translation, u=(0, 0, 7))\n Draw(ChairBeam, Cuboid, P=(-5, -7, -4), G=(3, 1, 1))\nEndFor\n"
             "{back}\nDraw(BackSupport, Cuboid, P=(-5, 3, -1), G=(3, 1, 2))")

    def blocks(back):
        return torch.from_numpy(to_blocks(parse_program(chair.format(back=back))))[None]

    truth = settle_programs(blocks("Draw(Back, Cuboid, P=(-2, 2, -4), G=(15, 2, 8, 4))"))
    read = blocks("Draw(Back, Cuboid, P=(-2, 2, -4), G=(7, 2, 8, 2))\nDraw(Back, Cuboid, P=(2, 3, -4), G=(11, 2, 8, 3))")
    target = execute(truth)
    assert torch.equal(execute(read), target) and exact_share(read, target) == 0
    alt, owner = _back_merges(read)
    assert len(alt) == C.BACK_REFIT[2] + 1 and (owner == 0).all()
    same = alt[(execute(alt) == target).flatten(1).all(1)]
    share = exact_share(same, target.expand(len(same), -1, -1, -1))
    assert (share > 0).any() and (settle_programs(same[share > 0]) == truth).flatten(1).all(1).all()
