"""The second generator: `GeneratorPair`, `load_generators`, the CLI's --second."""
import dataclasses
import subprocess
import sys

import numpy as np
import pytest
import torch

from img2prog.core import constants as C
from img2prog.executor import execute
from img2prog.inference import SECOND_GENERATOR, WEIGHTS_DIR, load_generator, load_generators, shipped_weights
from img2prog.metrics.shape import iou_batch
from img2prog.models.generator import GeneratorConfig, GeneratorPair, ProgramGenerator
from img2prog.search.prior_check import exact_share

FULL = dict(refine=C.REFINE_SLOTS, polish=C.POLISH_ROUNDS, retry=C.RETRY_BLOCKS)


class Scripted(ProgramGenerator):
    """A generator whose "inference" writes ``programs[i]`` for the shape ``shapes[i]``,
    and records the shapes it was asked about (a slow, obviously right stand-in)."""

    def __init__(self, programs: torch.Tensor, shapes: torch.Tensor):
        super().__init__(GeneratorConfig(channels=(2, 2, 2), feature=4, hidden=4, embed=2))
        self.programs, self.shapes, self.asked = programs, shapes, []

    def infer(self, target, **search):
        rows = []
        for t in target[:, 0] > 0.5:
            i = next(i for i, d in enumerate(self.shapes) if torch.equal(d, t))
            self.asked.append(i)
            rows.append(self.programs[i])
        return {"blocks": torch.stack(rows)}


@pytest.fixture(scope="module")
def cases():
    """Four template shapes and, per shape, what the first and the second generator write."""
    from img2prog.data.programs import sample_blocks

    truth = torch.from_numpy(sample_blocks({"chair": 1, "table": 1}, 4, [31337])[0])
    live = (truth[:, :, 0, 0] != C.ID_VACANT).sum(1)
    assert bool((live >= 2).all())
    first, second = truth.clone(), truth.clone()
    first[1, 0] = 0  # a part missed: not drawn exactly; the second writes it
    first[2, 0] = 0
    second[2] = 0  # both wrong, the second worse (nothing drawn)
    first[3, live[3]] = first[3, 0]  # the same voxels with a part written twice: no template would
    return truth, first, second


def test_pair_takes_the_second_where_it_draws_better(cases):
    truth, first, second = cases
    target = execute(truth).unsqueeze(1).float()
    assert bool((iou_batch(target[:, 0] > 0, execute(first))[1:3] < 1).all())
    assert torch.equal(execute(first[3:]), execute(truth[3:]))
    assert float(exact_share(first[3:], target[3:, 0] > 0, settled=True)[0]) == 0
    assert float(exact_share(truth, target[:, 0] > 0, settled=True).min()) > 0
    shapes = target[:, 0] > 0
    pair = GeneratorPair(Scripted(first, shapes), Scripted(second, shapes))
    got = pair.infer(target, **FULL)["blocks"]
    assert torch.equal(got[[0, 1, 3]], truth[[0, 1, 3]]) and torch.equal(got[2], first[2])
    assert pair.second.asked == [1, 2, 3]  # the exact and plausible first shape is not asked about


@pytest.mark.parametrize("search", [dict(FULL, retry=0), dict(FULL, polish=0), dict(refine=0)])
def test_pair_is_its_first_without_the_full_search(cases, search):
    truth, first, second = cases
    shapes = execute(truth)
    pair = GeneratorPair(Scripted(first, shapes), Scripted(second, shapes))
    got = pair.infer(shapes.unsqueeze(1).float(), **search)["blocks"]
    assert torch.equal(got, first) and pair.second.asked == []


def test_pair_skips_empty_shapes(cases):
    truth, first, second = cases
    none = torch.zeros(1, 32, 32, 32, dtype=torch.bool)
    pair = GeneratorPair(Scripted(first[:1] * 0, none), Scripted(truth[:1], none))
    got = pair.infer(torch.zeros(1, 1, 32, 32, 32), **FULL)["blocks"]
    assert not got.any() and pair.second.asked == []


def test_pair_checks_its_grids():
    from img2prog.core.errors import ShapeError

    small = ProgramGenerator(GeneratorConfig(grid=16, channels=(2, 2, 2), feature=4, hidden=4, embed=2))
    with pytest.raises(ShapeError, match="expected generators of one grid, got 32 and 16"):
        GeneratorPair(ProgramGenerator(GeneratorConfig(channels=(2, 2, 2), feature=4, hidden=4, embed=2)), small)


@pytest.fixture(scope="module")
def tiny_pair(tmp_path_factory):
    from img2prog.training.generator import PRESETS, train_generator

    paths = []
    for seed in (0, 1):
        out = tmp_path_factory.mktemp(f"gen{seed}")
        train_generator(dataclasses.replace(PRESETS["tiny"], seed=seed), out, progress=False, log=lambda *_: None)
        paths.append(out / "last.pt")
    return paths


def test_load_generators_pairs_as_asked(tiny_pair):
    one, two = tiny_pair
    assert isinstance(load_generators(one), ProgramGenerator)  # one's own checkpoint: alone
    assert isinstance(load_generators(one, second=False), ProgramGenerator)
    pair = load_generators(one, second=two)
    assert isinstance(pair, GeneratorPair) and not pair.training and pair.cfg.grid == 16
    for got, path in ((pair.first, one), (pair.second, two)):
        want = load_generator(path).state_dict()
        assert all(torch.equal(v, want[k]) for k, v in got.state_dict().items())
    if shipped_weights(SECOND_GENERATOR).is_file():
        assert isinstance(load_generators(), GeneratorPair)
        assert isinstance(load_generators(second=False), ProgramGenerator)


def test_pair_infers_alike_in_worker_processes(tiny_pair):
    from img2prog.data.programs import sample_blocks
    from img2prog.inference import infer_batches

    pair = load_generators(tiny_pair[0], second=tiny_pair[1])
    blocks, _ = sample_blocks({"chair": 1, "table": 1}, 4, [5])
    x = execute(torch.from_numpy(blocks), size=16).unsqueeze(1).float()
    search = dict(refine=2, polish=2, retry=1)
    runs = [torch.cat(list(infer_batches(pair, [x[:2], x[2:]], workers=w, **search))) for w in (1, 2)]
    assert torch.equal(runs[0], runs[1])
    assert torch.equal(runs[0], torch.cat([pair.infer(x[:2], **search)["blocks"], pair.infer(x[2:], **search)["blocks"]]))


def test_shipped_weights_fit_the_budget():
    total = sum(p.stat().st_size for p in WEIGHTS_DIR.glob("*.pt"))
    assert total < 40e6, f"shipped weights: {total / 1e6:.1f} MB, the budget is 40"


@pytest.mark.skipif(not shipped_weights(SECOND_GENERATOR).is_file(), reason="no shipped second generator")
# one of three such shapes of the stream (4402 was here until the seat-column refit and
# the settling rules for readings of the same drawing let the first read it alone; 1688,
# drawn exactly but as no template would, until the prior check's growing stage did)
@pytest.mark.parametrize("index", [2659])
def test_shipped_pair_reads_shapes_its_first_misreads(index):
    from img2prog.testing import held_out_shape

    pair = load_generators()
    truth, target = held_out_shape(index, seed=11_000_003)  # of the eleventh held-out stream
    assert not torch.equal(pair.first.infer(target, **FULL)["blocks"], truth)
    assert torch.equal(pair.infer(target, **FULL)["blocks"], truth)


@pytest.mark.parametrize("args, message", [
    (["infer", "S", "--out", "O", "--second", "missing.pt"], "--second missing.pt: no such checkpoint"),
    (["infer", "S", "--out", "O", "--second", "W", "--no-second"], "expected one of them, got both"),
    (["evaluate", "executor", "--no-second"], "--no-second is an option of `evaluate generator`"),
])
def test_second_options_fail_in_one_line(tmp_path, args, message):
    np.save(tmp_path / "s.npy", np.zeros((32, 32, 32), bool))
    (tmp_path / "w.pt").write_bytes(b"")
    subs = {"S": str(tmp_path / "s.npy"), "O": str(tmp_path / "o"), "W": str(tmp_path / "w.pt")}
    r = subprocess.run([sys.executable, "-m", "img2prog.cli.main", *[subs.get(a, a) for a in args]],
                       capture_output=True, text=True, timeout=120, cwd=tmp_path)
    assert r.returncode == 2 and r.stderr.count("\n") == 1 and message in r.stderr, r.stderr
