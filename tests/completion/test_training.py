"""Completion pairs from a rendered set and the completion generator's trainer (two steps)."""
import dataclasses
import json

import pytest
import torch

pytest.importorskip("pyrender")

from img2prog.completion.pairs import PAIRS_NAME, build_pairs  # noqa: E402
from img2prog.completion.training import PRESETS, train_completion  # noqa: E402
from img2prog.core.errors import InputError  # noqa: E402
from img2prog.executor.symbolic import execute  # noqa: E402


@pytest.fixture(scope="module")
def stage():
    from img2prog.reconstruct import ImageStage

    torch.set_num_threads(1)
    return ImageStage.load()


def test_pairs_hold_the_true_programs_and_are_cached(rendered, stage, tmp_path):
    import numpy as np

    from img2prog.data.rendered import RenderedDataset

    pairs = build_pairs(rendered, stage, progress=False)
    ds = RenderedDataset(rendered)
    M = len(ds)
    assert pairs["prob"].shape == (M, 32, 32, 32) and pairs["prob"].dtype == torch.uint8
    assert pairs["program"].shape == (M,) and pairs["category"].shape == (M,) and pairs["camera"].shape == (M, 2)
    # each sample's program draws that sample's canonical voxels
    drawn = execute(pairs["blocks"][pairs["program"]], size=32)
    for k, e in enumerate(ds.entries):
        assert np.array_equal(drawn[k].numpy(), np.load(rendered / e["voxels"])), e
    assert (rendered / PAIRS_NAME).is_file()
    again = build_pairs(rendered, stage, progress=False)  # from the cache
    assert all(torch.equal(pairs[k], again[k]) for k in pairs)


def test_completion_trains_two_steps_and_loads_as_a_generator(rendered, tmp_path):
    from img2prog.inference import load_generator

    cfg = dataclasses.replace(PRESETS["tiny"], train_sets=(str(rendered),), val_set=str(rendered))
    res = train_completion(cfg, tmp_path / "run", progress=False, log=lambda *_: None)
    assert res["steps"] == 2
    log = [json.loads(line) for line in (tmp_path / "run" / "log.jsonl").read_text().splitlines()]
    assert {"iou", "raw_iou", "exact", "by_category"} <= set(log[-1])
    model = load_generator(tmp_path / "run" / "best.pt")
    assert model.cfg.grid == 16
    out = model.infer(torch.rand(2, 1, 16, 16, 16))["blocks"]
    assert out.shape == (2, model.cfg.blocks, 3, 8)


def test_completion_resumes(rendered, tmp_path):
    cfg = dataclasses.replace(PRESETS["tiny"], train_sets=(str(rendered),), steps=3, eval_every=10)
    quiet = {"progress": False, "log": lambda *_: None}
    train_completion(dataclasses.replace(cfg, steps=2), tmp_path / "run", **quiet)
    lines = []
    res = train_completion(cfg, tmp_path / "run", resume=True, progress=False, log=lines.append)
    assert res["steps"] == 3 and any("resumed" in m and "step 2" in m for m in lines)


def test_the_seed_2_test_set_is_refused(rendered, tmp_path):
    import shutil

    test_set = tmp_path / "test"
    shutil.copytree(rendered, test_set)
    meta = json.loads((test_set / "dataset.json").read_text())
    meta["config"]["seed"] = 2
    (test_set / "dataset.json").write_text(json.dumps(meta))
    for field in ("train_sets", "val_set"):
        value = (str(test_set),) if field == "train_sets" else str(test_set)
        cfg = dataclasses.replace(PRESETS["tiny"], **{"train_sets": (str(rendered),), field: value})
        with pytest.raises(InputError, match="seed-2 set is the held-out test set"):
            train_completion(cfg, tmp_path / "run", progress=False, log=lambda *_: None)
    assert not (tmp_path / "run").exists()


def test_train_completion_from_the_command_line(rendered, tmp_path, capsys):
    from img2prog.cli.main import main

    out = tmp_path / "cli"
    code = main(["train", "completion", "--preset", "tiny", "--out", str(out), "--train-set", str(rendered),
                 "--train-set", str(rendered), "--val-set", str(rendered), "--threads", "1", "--quiet"])
    assert code == 0
    cfg = json.loads((out / "config.json").read_text())
    assert cfg["train_sets"] == [str(rendered)] * 2 and cfg["val_set"] == str(rendered)
    assert (out / "best.pt").is_file()
    capsys.readouterr()
    code = main(["train", "sketch", "--preset", "tiny", "--out", str(tmp_path / "s"), "--train-set", str(rendered),
                 "--train-set", str(rendered), "--quiet"])
    assert code == 2 and "takes one set, got 2" in capsys.readouterr().err


def test_evaluate_completion_from_the_command_line(rendered, tmp_path, capsys):
    from img2prog.cli.main import main

    capsys.readouterr()
    assert main(["evaluate", "completion", "--renders", str(rendered), "--threads", "1", "--quiet",
                 "--json", str(tmp_path / "c.json")]) == 0
    res = json.loads(capsys.readouterr().out)
    assert res["weights"] == "shipped" and res["count"] == 8
    assert 0 <= res["iou"] <= 1 and 0 <= res["raw_iou"] <= 1 and set(res["by_category"]) == {"chair", "table"}
    assert json.loads((tmp_path / "c.json").read_text()) == res
    for args, message in ((["evaluate", "completion"], "needs --renders SET"),
                          (["evaluate", "generator", "--renders", str(rendered)], "--renders is an option of")):
        assert main(args) == 2 and message in capsys.readouterr().err
