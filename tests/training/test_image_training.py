"""Training the image stage: 2-step smoke runs of both networks through the CLI, resume,
checkpoint loading errors, an overfit run, bad CLI inputs, DDP with two processes."""
import dataclasses
import json
import os
import subprocess
import sys

import pytest
import torch

pytest.importorskip("pyrender")

from img2prog.cli.main import main  # noqa: E402
from img2prog.core.errors import CheckpointError  # noqa: E402
from img2prog.models.sketch import SketchConfig, SketchEstimator, VoxelHead  # noqa: E402
from img2prog.training.checkpoint import load_checkpoint, save_checkpoint  # noqa: E402
from img2prog.training.image import PRESETS, load_sketch, load_voxel_head, train_image  # noqa: E402

SKETCH_KEYS = {"step", "loss", "cpu_hours", "depth", "normal", "silhouette", "depth_abs", "depth_rel",
               "normal_deg", "silhouette_iou", "samples"}
VOXEL_KEYS = {"step", "loss", "cpu_hours", "true_sketch", "predicted_sketch"}


def _train_args(what, rendered, out, *more):
    return ["train", what, "--preset", "tiny", "--train-set", str(rendered), "--val-set", str(rendered),
            "--out", str(out), "--threads", "1", "--quiet", *map(str, more)]


@pytest.fixture(scope="module")
def runs(rendered, tmp_path_factory):
    """A 2-step sketch run, then a 2-step voxel run fed by its best.pt (both via the CLI)."""
    base = tmp_path_factory.mktemp("image-runs")
    sketch, voxel = base / "sketch", base / "voxel"
    assert main(_train_args("sketch", rendered, sketch)) == 0
    assert main(_train_args("voxel", rendered, voxel, "--sketch", sketch / "best.pt")) == 0
    return {"sketch": sketch, "voxel": voxel}


def _log(run):
    return [json.loads(ln) for ln in (run / "log.jsonl").read_text().splitlines()]


# ---------------------------------------------------------------- smoke runs
def test_sketch_run_files(runs, rendered):
    run = runs["sketch"]
    assert {p.name for p in run.iterdir()} >= {"last.pt", "best.pt", "config.json", "log.jsonl"}
    cfg = json.loads((run / "config.json").read_text())
    assert cfg["model"] == {"size": 32, "width": 4, "decoder": [8, 8, 4, 4, 4]}
    assert cfg["steps"] == 2 and cfg["train_set"] == str(rendered) and cfg["val_set"] == str(rendered)
    (row,) = _log(run)
    assert set(row) == SKETCH_KEYS and row["step"] == 2 and row["samples"] == 4
    assert 0 <= row["silhouette_iou"] <= 1 and 0 <= row["normal_deg"] <= 180 and row["depth_abs"] >= 0
    last = load_checkpoint(run / "last.pt", kind="sketch")
    assert last["step"] == 2 and "optim" in last and "best" in last
    model = load_sketch(run / "best.pt")
    assert isinstance(model, SketchEstimator) and not model.training
    assert model.cfg == PRESETS["sketch"]["tiny"].model
    # the loaded weights are the trained ones
    state = load_checkpoint(run / "best.pt")["model"]
    assert all(torch.equal(v, state[k]) for k, v in model.state_dict().items())


def test_voxel_run_files(runs):
    run = runs["voxel"]
    assert {p.name for p in run.iterdir()} >= {"last.pt", "best.pt", "config.json", "log.jsonl"}
    cfg = json.loads((run / "config.json").read_text())
    assert cfg["sketch"] == str(runs["sketch"] / "best.pt") and cfg["model"]["grid"] == 16
    (row,) = _log(run)
    assert set(row) == VOXEL_KEYS and row["step"] == 2
    for src in ("true_sketch", "predicted_sketch"):  # with --sketch, both are evaluated
        assert set(row[src]) == {"iou", "cd", "empty_predictions", "samples", "iou_by_category"}
        assert row[src]["samples"] == 4 and set(row[src]["iou_by_category"]) <= {"chair", "table"}
        assert 0 <= row[src]["iou"] <= 1
    assert load_checkpoint(run / "last.pt", kind="voxel")["step"] == 2
    head = load_voxel_head(run / "best.pt")
    assert isinstance(head, VoxelHead) and not head.training and head.cfg == PRESETS["voxel"]["tiny"].model
    with torch.no_grad():
        assert head(torch.zeros(1, 4, 32, 32)).shape == (1, 16, 16, 16)


def test_resume_continues_from_step_2(runs, rendered, tmp_path, capsys):
    import shutil

    run = tmp_path / "sketch"
    shutil.copytree(runs["sketch"], run)
    before = load_checkpoint(run / "last.pt")["model"]
    capsys.readouterr()
    assert main(_train_args("sketch", rendered, run, "--steps", "3", "--resume")) == 0
    out = capsys.readouterr().out
    assert "resumed from" in out and "at step 2" in out, out
    assert json.loads(out.strip().splitlines()[-1])["steps"] == 3
    last = load_checkpoint(run / "last.pt", kind="sketch")
    assert last["step"] == 3
    assert any(not torch.equal(v, last["model"][k]) for k, v in before.items())  # one more step was taken
    assert [r["step"] for r in _log(run)] == [2, 3]
    # Another architecture in the same folder is refused.
    other = dataclasses.replace(PRESETS["sketch"]["tiny"], train_set=str(rendered), steps=4,
                                model=SketchConfig(size=32, width=8, decoder=(8, 8, 4, 4, 4)))
    with pytest.raises(CheckpointError, match="another architecture"):
        train_image(other, run, resume=True, progress=False, log=lambda *_: None)


# ---------------------------------------------------------------- the fine head
def test_fine_voxel_run_resume_load_and_reconstruct(runs, rendered, tmp_path, capsys):
    """`train voxel --preset tiny-fine` (a 64^3 head, thin-part weights, reprojection): 2
    steps, 1 more on resume; the checkpoint loads and reconstructs a render at 64^3,
    which the program stage reads max-pooled to 32^3."""
    import numpy as np

    from img2prog.completion.pairs import build_pairs
    from img2prog.models.sketch import pool_to_grid
    from img2prog.reconstruct import ImageStage, reconstruct_photo

    run = tmp_path / "fine"
    capsys.readouterr()
    assert main(_train_args("voxel", rendered, run, "--preset", "tiny-fine")) == 0
    cfg = json.loads((run / "config.json").read_text())
    assert cfg["model"]["grid"] == 64 and cfg["model"]["channels"] == [8, 8, 4, 4, 4]
    assert cfg["thin_weight"] > 0 and cfg["reproject_weight"] > 0
    (row,) = _log(run)
    assert set(row) == {"step", "loss", "cpu_hours", "voxel", "reproject_silhouette", "reproject_depth",
                        "true_sketch"}
    assert set(row["true_sketch"]) == {"iou", "cd", "empty_predictions", "samples", "iou_by_category", "iou_fine",
                                       "fine_grid"}
    assert row["true_sketch"]["fine_grid"] == 64 and 0 <= row["true_sketch"]["iou_fine"] <= 1
    assert main(_train_args("voxel", rendered, run, "--preset", "tiny-fine", "--steps", "3", "--resume")) == 0
    out = capsys.readouterr().out
    assert "at step 2" in out and "(64^3: " in out, out
    assert load_checkpoint(run / "last.pt", kind="voxel")["step"] == 3 and [r["step"] for r in _log(run)] == [2, 3]
    head = load_voxel_head(run / "best.pt")
    assert head.cfg == PRESETS["voxel"]["tiny-fine"].model
    stage = ImageStage(load_sketch(runs["sketch"] / "best.pt"), head, torch.device("cpu"))
    view = rendered / "chair" / "000000"
    import cv2

    rgb = cv2.imread(str(view / "v00_rgb.png"))[..., ::-1].copy()
    mask = cv2.imread(str(view / "v00_mask.png"), cv2.IMREAD_UNCHANGED) > 0
    res = reconstruct_photo(stage, rgb, mask=mask)
    assert res["voxels"].shape == (64, 64, 64)
    pooled = pool_to_grid(torch.from_numpy(res["voxels"])[None])[0]
    assert pooled.shape == (32, 32, 32)
    assert np.array_equal(pooled.numpy(), res["voxels"].reshape(32, 2, 32, 2, 32, 2).max((1, 3, 5)))
    pairs = build_pairs(rendered, stage, cache=False, progress=False)  # completion pairs: at the program grid
    assert pairs["prob"].shape == (8, 32, 32, 32)


def test_sketch_estimator_at_larger_sizes(rendered, tmp_path):
    """The sketch estimator trains at 64 px here; the `fine` preset's 256 px runs."""
    cfg = dataclasses.replace(PRESETS["sketch"]["tiny"], train_set=str(rendered),
                              model=SketchConfig(size=64, width=4, decoder=(8, 8, 4, 4, 4)))
    train_image(cfg, tmp_path / "s64", progress=False, log=lambda *_: None)
    model = load_sketch(tmp_path / "s64" / "best.pt")
    with torch.no_grad():
        assert model(torch.rand(1, 3, 64, 64))["depth"].shape == (1, 1, 64, 64)
    assert PRESETS["sketch"]["fine"].model.size == 256 == PRESETS["voxel"]["fine"].model.size
    big = SketchEstimator(SketchConfig(size=256, width=4, decoder=(8, 8, 4, 4, 4))).eval()
    with torch.no_grad():
        out = big(torch.rand(1, 3, 256, 256))
    assert out["normal"].shape == (1, 3, 256, 256) and out["silhouette"].shape == (1, 1, 256, 256)


# ---------------------------------------------------------------- checkpoint errors
def test_loading_the_wrong_kind_or_a_broken_checkpoint(runs, tmp_path):
    with pytest.raises(CheckpointError, match="holds a 'voxel' checkpoint, expected 'sketch'") as e:
        load_sketch(runs["voxel"] / "best.pt")
    assert "\n" not in str(e.value)
    with pytest.raises(CheckpointError, match="holds a 'sketch' checkpoint, expected 'voxel'"):
        load_voxel_head(runs["sketch"] / "best.pt")
    data = (runs["sketch"] / "best.pt").read_bytes()
    (tmp_path / "trunc.pt").write_bytes(data[: len(data) // 2])
    with pytest.raises(CheckpointError, match="trunc.pt: not a readable checkpoint") as e:
        load_sketch(tmp_path / "trunc.pt")
    assert "\n" not in str(e.value)
    with pytest.raises(CheckpointError, match="no such checkpoint"):
        load_voxel_head(tmp_path / "none.pt")
    # A sketch checkpoint whose config describes no sketch network (size 48).
    save_checkpoint(tmp_path / "odd.pt", kind="sketch", model={}, config={"size": 48, "width": 4})
    with pytest.raises(CheckpointError, match="does not describe a sketch network"):
        load_sketch(tmp_path / "odd.pt")
    # Weights of another architecture.
    small = load_checkpoint(runs["sketch"] / "best.pt")
    save_checkpoint(tmp_path / "wide.pt", kind="sketch", model=small["model"],
                    config={"size": 32, "width": 8, "decoder": [8, 8, 4, 4, 4]})
    with pytest.raises(CheckpointError, match="wide.pt: weight .* has shape"):
        load_sketch(tmp_path / "wide.pt")


# ---------------------------------------------------------------- learning
def test_sketch_loss_decreases_on_a_tiny_overfit_set(rendered):
    from img2prog.data.image_batches import image_batch, pack_rendered
    from img2prog.losses.image import sketch_loss

    torch.manual_seed(0)
    pack = pack_rendered(rendered, progress=False)
    b = image_batch(pack, [0, 5], size=32)  # a chair and a table, test-time crops
    model = SketchEstimator(PRESETS["sketch"]["tiny"].model)
    opt = torch.optim.Adam(model.parameters(), lr=3e-3)
    hist = []
    for _ in range(30):
        loss, parts = sketch_loss(model(b["rgb"]), b)
        opt.zero_grad()
        loss.backward()
        opt.step()
        hist.append((float(loss.detach()), parts))
    (l0, p0), (l1, p1) = hist[0], hist[-1]
    assert l1 < 0.1 * l0, (l0, l1)
    for k in ("depth", "normal", "silhouette"):  # every part learns, not just the depth offset
        assert p1[k] < 0.7 * p0[k], (k, p0, p1)


# ---------------------------------------------------------------- bad inputs
@pytest.mark.parametrize("args, message", [
    (["train", "sketch", "--preset", "tiny", "--train-set", "{tmp}/missing", "--out", "{tmp}/r"],
     "--train-set {tmp}/missing: no such folder"),
    (["train", "voxel", "--preset", "tiny", "--train-set", "{set}", "--val-set", "{tmp}/nope", "--out", "{tmp}/r"],
     "--val-set {tmp}/nope: no such folder"),
    (["train", "sketch", "--preset", "tiny", "--train-set", "{set}", "--sketch", "{tmp}/s.pt", "--out", "{tmp}/r"],
     "--sketch is an option of `train voxel`"),
    (["train", "generator", "--preset", "tiny", "--train-set", "{set}", "--out", "{tmp}/r"],
     "--train-set, --val-set and --sketch are options of `train sketch|voxel|completion|viewpoint`"),
    (["train", "sketch", "--preset", "tiny", "--train-set", "{set}", "--init", "{voxel}", "--out", "{tmp}/r"],
     "holds a 'voxel' checkpoint, expected 'sketch'"),
    (["train", "generator", "--preset", "tiny", "--init", "{tmp}/none.pt", "--out", "{tmp}/r"],
     "--init {tmp}/none.pt: no such checkpoint"),
    (["train", "sketch", "--preset", "tiny", "--out", "{tmp}/r"], "no training set: give --train-set"),
    (["train", "sketch", "--preset", "huge", "--train-set", "{set}", "--out", "{tmp}/r"], "unknown preset 'huge'"),
    (["train", "voxel", "--preset", "tiny", "--train-set", "{set}", "--sketch", "{voxel}", "--out", "{tmp}/r"],
     "holds a 'voxel' checkpoint, expected 'sketch'"),
])
def test_bad_cli_input_one_line_exit_2(args, message, rendered, runs, tmp_path, capsys):
    fill = {"tmp": tmp_path, "set": rendered, "voxel": runs["voxel"] / "best.pt"}
    capsys.readouterr()
    assert main([a.format(**fill) for a in args]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "Traceback" not in err, err
    assert err.startswith("img2prog train: error: ") and message.format(**fill) in err, err
    assert not (tmp_path / "r").exists()  # nothing written


# ---------------------------------------------------------------- DDP
def test_ddp_two_processes(rendered, runs, tmp_path, free_port):
    # `runs` first: the set's pack cache exists, so the two ranks only read it.
    out = tmp_path / "ddp"
    cmd = [sys.executable, "-m", "torch.distributed.run", "--nproc_per_node", "2", "--master_port", str(free_port),
           "-m", "img2prog.cli.main", *_train_args("sketch", rendered, out)]
    env = dict(os.environ, OMP_NUM_THREADS="1")
    r = subprocess.run(cmd, capture_output=True, text=True, timeout=240, env=env)
    assert r.returncode == 0, r.stderr[-2000:]
    assert load_checkpoint(out / "last.pt", kind="sketch")["step"] == 2
    assert (out / "best.pt").is_file()
    assert [row["step"] for row in _log(out)] == [2]  # rank 0 alone evaluates and logs


def test_sketch_warm_start_copies_every_weight(runs, rendered, tmp_path):
    """--init on a sketch run: with a zero learning rate the run ends on the weights it started from."""
    init = runs["sketch"] / "best.pt"
    cfg = dataclasses.replace(PRESETS["sketch"]["tiny"], train_set=str(rendered), val_set="", init=str(init),
                              lr=0.0, lr_final=0.0)
    lines = []
    train_image(cfg, tmp_path / "warm", progress=False, log=lines.append)
    assert any(ln.startswith(f"warm start from {init}; new: none") for ln in lines), lines
    want, got = (dict(load_sketch(p).named_parameters()) for p in (init, tmp_path / "warm" / "last.pt"))
    assert want.keys() == got.keys() and all(torch.equal(want[k], got[k]) for k in want)  # (batch-norm statistics move)
