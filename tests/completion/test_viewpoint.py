"""The viewpoint head: shapes, labels and errors, the cameras of a rendered set, a 2-step
training run of the tiny preset (true and predicted sketches) and loading its weights."""
import dataclasses
import json

import pytest
import torch

from img2prog.completion.viewpoint import (PRESETS, ViewpointConfig, ViewpointHead, ViewpointTrainConfig,
                                           angle_error, azimuth_soft_label, bin_centres, load_viewpoint,
                                           set_cameras, train_viewpoint)
from img2prog.core.errors import CheckpointError, InputError, ShapeError


@pytest.fixture(autouse=True)
def _one_thread(one_thread):
    yield


@pytest.fixture(scope="module")
def tiny_set(request):
    """The session's tiny rendered set (chair + table, 8 samples, 64 px); skips without pyrender / EGL."""
    pytest.importorskip("pyrender")
    return request.getfixturevalue("rendered")


# ---------------------------------------------------------------- the head
def test_head_shapes_and_predict():
    cfg = ViewpointConfig(size=32, width=8, azimuth_bins=12, hidden=8)
    head = ViewpointHead(cfg).eval()
    x = torch.randn(3, 4, 32, 32)
    logits, el = head(x)
    assert logits.shape == (3, 12) and el.shape == (3,) and logits.dtype == el.dtype == torch.float32
    p = head.predict(x)
    assert set(p) == {"azimuth_prob", "azimuths_deg", "elevation"}
    assert p["azimuth_prob"].shape == (3, 12) and torch.allclose(p["azimuth_prob"].sum(1), torch.ones(3))
    assert torch.equal(p["azimuths_deg"], torch.arange(12) * 30.0) and p["elevation"].shape == (3,)
    with pytest.raises(ShapeError, match=r"sketch: expected shape \(B, 4, 32, 32\), got \(3, 3, 32, 32\)"):
        head(torch.zeros(3, 3, 32, 32))
    with pytest.raises(ShapeError, match="sketch"):
        head(torch.zeros(3, 4, 64, 64))
    with pytest.raises(ValueError, match="size % 32"):
        ViewpointHead(ViewpointConfig(size=48))


def test_default_head_is_small():
    head = ViewpointHead()
    n = sum(p.numel() for p in head.parameters())
    assert n * 2 < 2_000_000  # fp16 shipped weights under 2 MB
    assert head(torch.zeros(1, 4, 128, 128))[0].shape == (1, 24)


def test_labels_and_angle_errors():
    assert torch.allclose(angle_error(torch.tensor([350.0, 10.0, 185.0]), torch.tensor([10.0, 350.0, 0.0])),
                          torch.tensor([20.0, 20.0, 175.0]))
    assert torch.allclose(angle_error(torch.tensor([185.0, 95.0]), torch.tensor([0.0, 0.0]), period=180.0),
                          torch.tensor([5.0, 85.0]))
    assert float(angle_error(torch.tensor(95.0), torch.tensor(0.0), period=90.0)) == pytest.approx(5.0)
    lab = azimuth_soft_label(torch.tensor([0.0, 359.0, 97.0]), 24)
    assert lab.shape == (3, 24) and torch.allclose(lab.sum(1), torch.ones(3))
    assert lab[0].argmax() == 0 and lab[0, 1] == pytest.approx(float(lab[0, 23]))  # symmetric about its bin
    assert lab[1].argmax() == 0 and lab[1, 23] > lab[1, 1]  # wraps around 360
    assert lab[2].argmax() == 6 and lab[2, 7] > lab[2, 5]
    assert torch.equal(bin_centres(4), torch.tensor([0.0, 90.0, 180.0, 270.0]))


def test_configs_round_trip():
    cfg = dataclasses.replace(PRESETS["default"], train_set="a", val_set="b", sketch="s.pt")
    back = ViewpointTrainConfig.from_dict(json.loads(json.dumps(cfg.to_dict())))
    assert back == cfg and isinstance(back.model, ViewpointConfig)
    assert ViewpointConfig.from_dict(ViewpointConfig().to_dict()) == ViewpointConfig()
    assert PRESETS["tiny"].steps == 2 and PRESETS["tiny"].batch == 2


# ---------------------------------------------------------------- rendered sets
def test_set_cameras_follow_the_pack_rows(tiny_set):
    from img2prog.data.image_batches import pack_rendered
    from img2prog.data.rendered import RenderedDataset, load_sample

    cams = set_cameras(tiny_set)
    pack = pack_rendered(tiny_set, progress=False)
    ds = RenderedDataset(tiny_set)
    assert cams.shape == (len(pack["program"]), 2) == (len(ds), 2) and cams.dtype == torch.float32
    for k in (0, 3, len(ds) - 1):
        cam = load_sample(tiny_set, ds.entries[k])["camera"]
        assert float(cams[k, 0]) == pytest.approx(cam["azimuth_deg"] % 360, abs=1e-4)
        assert float(cams[k, 1]) == pytest.approx(cam["elevation_deg"], abs=1e-4)
    assert (cams[:, 0] >= 0).all() and (cams[:, 0] < 360).all()


def test_two_step_training_run_and_loading(tiny_set, tmp_path):
    from img2prog.models.sketch import SketchConfig, SketchEstimator
    from img2prog.training.checkpoint import load_checkpoint, save_checkpoint

    # an untrained tiny sketch estimator stands in for the image stage's
    sk = SketchEstimator(SketchConfig(size=32, width=4, decoder=(8, 8, 4, 4, 4)))
    save_checkpoint(tmp_path / "sketch.pt", kind="sketch", model=sk.state_dict(), config=sk.cfg.to_dict())
    cfg = dataclasses.replace(PRESETS["tiny"], train_set=str(tiny_set), val_set=str(tiny_set),
                              sketch=str(tmp_path / "sketch.pt"), predicted_share=0.5)
    out = tmp_path / "run"
    res = train_viewpoint(cfg, out, progress=False, log=lambda *_: None)
    assert res["steps"] == 2
    assert {p.name for p in out.iterdir()} >= {"last.pt", "best.pt", "config.json", "log.jsonl"}
    (row,) = [json.loads(ln) for ln in (out / "log.jsonl").read_text().splitlines()]
    assert row["step"] == 2 and {"azimuth", "elevation", "true_sketch", "predicted_sketch"} <= set(row)
    for src in ("true_sketch", "predicted_sketch"):
        r = row[src]
        assert set(r) == {"azimuth_acc15", "azimuth_acc15_mod180", "azimuth_acc15_mod90", "azimuth_mae",
                          "elevation_mae", "samples"}
        assert r["samples"] == 4
        assert 0 <= r["azimuth_acc15"] <= r["azimuth_acc15_mod180"] <= r["azimuth_acc15_mod90"] <= 1
        assert r["elevation_mae"] >= 0
    assert load_checkpoint(out / "last.pt", kind="viewpoint")["step"] == 2
    head = load_viewpoint(out / "best.pt")
    assert isinstance(head, ViewpointHead) and not head.training and head.cfg == cfg.model
    state = load_checkpoint(out / "best.pt")["model"]
    assert all(torch.equal(v, state[k]) for k, v in head.state_dict().items())
    with torch.no_grad():
        assert head.predict(torch.zeros(2, 4, 32, 32))["azimuth_prob"].shape == (2, 12)
    # fp16 weights (as shipped) load too
    save_checkpoint(tmp_path / "half.pt", kind="viewpoint", model=head.state_dict(), config=cfg.to_dict(), half=True)
    assert load_viewpoint(tmp_path / "half.pt").cfg == cfg.model
    with pytest.raises(CheckpointError, match="holds a 'sketch' checkpoint, expected 'viewpoint'"):
        load_viewpoint(tmp_path / "sketch.pt")
    with pytest.raises(InputError, match="no training set"):
        train_viewpoint(PRESETS["tiny"], tmp_path / "none", progress=False)
