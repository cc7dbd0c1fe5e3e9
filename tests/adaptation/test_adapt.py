"""Adaptation to real shapes: the train-half rule, two-step runs of every method through
the CLI, resume, guided adaptation's gradient, and `evaluate real` on a small tree.

Pix3D (Sun et al., CVPR 2018, CC BY 4.0) models from shared/data/pix3d are used."""
import json
import shutil
from pathlib import Path

import pytest
import torch

from img2prog.adaptation.shapes import adaptation_shapes, pix3d_name, split_rows
from img2prog.cli.main import main
from img2prog.core.errors import InputError
from img2prog.training.checkpoint import load_checkpoint, save_checkpoint

TRAIN = ["chair/IKEA_HERMAN", "table/IKEA_LACK_1", "bed/IKEA_BEDDINGE", "sofa/IKEA_EKTORP_2"]


@pytest.fixture(scope="module")
def tree(tmp_path_factory):
    """A Pix3D tree of four train-half and two test-half models (the real split's halves)."""
    pix3d_root = Path(__file__).resolve().parents[2].parent / "shared" / "data" / "pix3d"  # as conftest.py's
    if not pix3d_root.is_dir():
        pytest.skip(f"real data not found at {pix3d_root}")
    root = tmp_path_factory.mktemp("pix3d")
    split = json.loads((pix3d_root / "split.json").read_text())
    test = [n for n in split["test"] if n.split("/")[0] in ("chair", "table")][:2]
    names = [n for n in TRAIN if n in split["train"]] + test
    assert len(names) >= 5
    for n in names:
        (root / "model" / n).mkdir(parents=True)
        shutil.copy(pix3d_root / "model" / n / "voxel.mat", root / "model" / n / "voxel.mat")
    keep = {"rule": split["rule"], "train": [n for n in names if n in split["train"]], "test": test}
    (root / "split.json").write_text(json.dumps(keep))
    return {"root": root, "train": [n for n in names if n in split["train"]], "test": test}


def test_folder_keeps_the_train_half_only(tree):
    logged = []
    shapes = adaptation_shapes([tree["root"] / "model"], log=logged.append)
    assert sorted(n for n, _ in shapes) == sorted(tree["train"])
    assert all(v.shape == (32, 32, 32) and v.dtype == bool and v.any() for _, v in shapes)
    assert logged and "left 2 Pix3D model(s) of the split's test half" in logged[0]
    assert pix3d_name(tree["root"] / "model" / tree["test"][0] / "voxel.mat")[1] == tree["test"][0]


def test_a_test_half_file_is_refused(tree, tmp_path, capsys):
    bad = tree["root"] / "model" / tree["test"][0] / "voxel.mat"
    with pytest.raises(InputError, match="is in the test half"):
        adaptation_shapes([bad])
    assert main(["adapt", str(bad), "--out", str(tmp_path / "r"), "--preset", "tiny", "--quiet"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "Traceback" not in err and "test half" in err, err
    assert not (tmp_path / "r").exists()


def test_split_rows_are_stable_and_disjoint():
    names = [f"chair/m{i}" for i in range(40)]
    tr, va = split_rows(names, 0.1)
    assert len(va) == 4 and not set(tr) & set(va) and sorted(tr + va) == list(range(40))
    tr2, va2 = split_rows(list(reversed(names)), 0.1)
    assert sorted(names[::-1][i] for i in va2) == sorted(names[i] for i in va)  # by name, not position


@pytest.fixture(scope="module")
def tiny_executor(tmp_path_factory):
    from img2prog.models.neural_executor import NeuralExecutor, NeuralExecutorConfig

    cfg = NeuralExecutorConfig(grid=16, embed=8, hidden=16, code=16, channels=(8, 4))
    path = tmp_path_factory.mktemp("executor") / "executor.pt"
    torch.manual_seed(0)
    save_checkpoint(path, kind="executor", model=NeuralExecutor(cfg).state_dict(), config=cfg.to_dict())
    return path


def _adapt(tree, out, method, *more):
    return ["adapt", str(tree["root"] / "model"), "--out", str(out), "--preset", "tiny", "--method", method,
            "--threads", "1", "--quiet", *map(str, more)]


@pytest.mark.parametrize("method", ["ga", "lest", "st", "mix"])
def test_two_step_runs(method, tree, tiny_executor, tmp_path, capsys):
    extra = ["--executor", tiny_executor] if method == "ga" else []
    assert main(_adapt(tree, tmp_path / "r", method, *extra)) == 0
    run = tmp_path / "r"
    assert {"last.pt", "best.pt", "config.json", "log.jsonl"} <= {p.name for p in run.iterdir()}
    cfg = json.loads((run / "config.json").read_text())
    assert cfg["method"] == method and cfg["steps"] == 2
    row = json.loads((run / "log.jsonl").read_text().splitlines()[-1])
    assert row["step"] == 2 and 0 <= row["held_out_iou"] <= 1 and "templates" in row
    ck = load_checkpoint(run / "best.pt", kind="generator")  # loads as a generator (infer --weights)
    assert ck["step"] == 2
    if method != "ga":  # one file of programs per round
        pairs = torch.load(run / "pairs-00.pt", weights_only=True)
        assert pairs["blocks"].shape[1:] == (10, 3, 8) and len(pairs["iou"]) == len(pairs["blocks"])
        assert (run / "pairs-01.pt").is_file()
    out = json.loads(capsys.readouterr().out)
    assert out["method"] == method and out["steps"] == 2


@pytest.mark.parametrize("method", ["ga", "mix"])
def test_resume_gives_the_uninterrupted_run(method, tree, tiny_executor, tmp_path):
    extra = ["--executor", tiny_executor] if method == "ga" else []
    assert main(_adapt(tree, tmp_path / "a", method, *extra)) == 0
    assert main(_adapt(tree, tmp_path / "b", method, *extra, "--steps", "1")) == 0
    assert main(_adapt(tree, tmp_path / "b", method, *extra, "--resume")) == 0
    a, b = (load_checkpoint(tmp_path / r / "last.pt", kind="generator")["model"] for r in "ab")
    assert a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)


def test_guided_adaptation_moves_the_generator_through_the_executor(tree, tmp_path):
    """With the shipped generator and executor, the gradient of guided adaptation's
    loss reaches the token and argument heads, and the executor stays frozen."""
    from dataclasses import replace

    from img2prog.adaptation.training import PRESETS, _AdaptTask
    from img2prog.inference import shipped_weights
    from img2prog.training.checkpoint import load_matching

    init = shipped_weights("generator")
    conf = load_checkpoint(init, kind="generator")["config"]
    from img2prog.models.generator import GeneratorConfig

    cfg = replace(PRESETS["default"], shapes=(str(tree["root"] / "model"),), batch=2, template_share=0.0,
                  model=GeneratorConfig.from_dict(conf["model"] if "model" in conf else conf))
    task = _AdaptTask(cfg, torch.device("cpu"), tmp_path, log=lambda s: None)
    load_matching(task.model, init, kind="generator")
    task.model.train()
    loss, parts = task.loss(task.model, task.batch(0, 0))
    loss.backward()
    assert torch.isfinite(loss) and set(parts) == {"ga"}
    for head in (task.model.token_head.weight, task.model.arg_classifier[-1].weight):
        assert head.grad is not None and head.grad.abs().sum() > 0
    assert all(p.grad is None for p in task.executor.parameters())  # frozen


def test_evaluate_real(tree, tmp_path, capsys):
    args = ["evaluate", "real", "--pix3d", str(tree["root"]), "--out", str(tmp_path / "e"), "--nn-count", "300",
            "--adapted", str(__import__("img2prog.inference", fromlist=["x"]).shipped_weights("generator")),
            "--threads", "1", "--quiet"]
    assert main(args) == 0
    md = capsys.readouterr().out
    res = json.loads((tmp_path / "e" / "evaluation.json").read_text())
    assert res["count"] == 2 and res["split"] == "test"
    assert list(res["variants"]) == ["network alone, shipped", "network alone, adapted", "default search, shipped",
                                     "default search, adapted", "nearest neighbour"]
    for v in res["variants"].values():
        assert 0 < v["overall"]["iou"] <= 1 and v["overall"]["count"] == 2
        assert {r["name"] for r in v["shapes"]} == set(tree["test"])
    alone, adapted = res["variants"]["network alone, shipped"], res["variants"]["network alone, adapted"]
    assert alone["overall"]["iou"] == adapted["overall"]["iou"]  # the same weights under both names
    assert "| nearest neighbour |" in md and md == (tmp_path / "e" / "evaluation.md").read_text()
    # --resume keeps every row
    assert main([*args, "--resume"]) == 0
    assert capsys.readouterr().out == md


def test_nearest_template_is_the_best_of_the_bank():
    """The chunked matrix product finds the template a plain loop over the bank finds."""
    import numpy as np

    from img2prog.adaptation.evaluation import nearest_templates, NN_SEED
    from img2prog.data.programs import sample_blocks
    from img2prog.data.sampling import CATEGORIES
    from img2prog.executor.symbolic import execute
    from img2prog.metrics.shape import iou

    bank = np.concatenate([execute(torch.from_numpy(sample_blocks({c: 1.0 for c in CATEGORIES}, 50, [NN_SEED, s],
                                                                  settle=False)[0])).numpy() for s in (0, 50)])
    shapes = execute(torch.from_numpy(sample_blocks({"chair": 1.0}, 3, [5], settle=False)[0])).numpy()
    vox, best = nearest_templates(shapes, count=100, chunk=50)
    for s, v, b in zip(shapes, vox, best):
        want = max(iou(s, t) for t in bank)
        assert abs(b - want) < 1e-6 and abs(iou(s, v) - want) < 1e-6


@pytest.mark.parametrize("method", ["ga", "st"])
def test_batch_norm_statistics_stay_the_templates(method, tree, tiny_executor, tmp_path):
    """A training step moves the weights but leaves the encoder's running statistics."""
    from dataclasses import replace

    from img2prog.adaptation.training import PRESETS, _AdaptTask

    cfg = replace(PRESETS["tiny"], method=method, shapes=(str(tree["root"] / "model"),), executor=str(tiny_executor))
    task = _AdaptTask(cfg, torch.device("cpu"), tmp_path, log=lambda s: None)
    task.model.train()
    before = {k: v.clone() for k, v in task.model.state_dict().items() if "running" in k}
    loss, _ = task.loss(task.model, task.batch(0, 0))
    loss.backward()
    after = task.model.state_dict()
    assert before and all(torch.equal(v, after[k]) for k, v in before.items())


def test_self_training_programs_are_written_as_the_network_writes_them(tmp_path):
    """Round programs are the search's, not settled: on template shapes the shipped
    generator's teacher-forced loss on them is that of the templates' own labels (the
    settled form costs it 5.8, and training on it un-teaches the templates)."""
    from dataclasses import replace

    import numpy as np

    from img2prog.adaptation.training import PRESETS, _AdaptTask
    from img2prog.data.programs import sample_blocks
    from img2prog.executor.symbolic import execute
    from img2prog.inference import shipped_weights
    from img2prog.losses.program import generator_loss
    from img2prog.models.generator import GeneratorConfig, teacher_canvases
    from img2prog.training.checkpoint import load_matching

    raw, _ = sample_blocks({"chair": 1.0, "table": 1.0}, 8, [5, 0], settle=False)
    vox = execute(torch.from_numpy(raw)).numpy()
    np.savez(tmp_path / "shapes.npz", voxels=vox)
    init = shipped_weights("generator")
    conf = load_checkpoint(init, kind="generator")["config"]
    cfg = replace(PRESETS["tiny"], method="st", shapes=(str(tmp_path / "shapes.npz"),), val_share=0.0,
                  model=GeneratorConfig.from_dict(conf["model"] if "model" in conf else conf))
    task = _AdaptTask(cfg, torch.device("cpu"), tmp_path / "run", log=lambda s: None)
    load_matching(task.model, init, kind="generator")
    (tmp_path / "run").mkdir()
    blocks = task._round_pairs(0)["blocks"]
    target = task.x.float()  # st: the shape itself
    canv, live = teacher_canvases(blocks)
    with torch.no_grad():
        loss, _ = generator_loss(*task.model.eval()(target, canv.unsqueeze(2), blocks, live), blocks, live)
    assert float(loss) < 0.2, float(loss)
