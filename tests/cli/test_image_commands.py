"""`img2prog reconstruct` and `img2prog evaluate-image`: output files, mask sources (given,
alpha, predicted), grey / RGBA / 12-megapixel JPEG photos, bad input -> one line and exit
code 2, the Pix3D path, the Pix3D protocol's scores.

The networks are the tiny presets trained for 2 steps in a fixture, and copies of them
with a constant silhouette or constant voxels (the last layer's weights zeroed, its bias
set), so that the predicted-mask path and the mesh output are deterministic.

Pix3D (Sun et al., CVPR 2018) photos, masks and voxels from shared/data/pix3d are used
under CC BY 4.0; those tests are skipped where the data is missing.
"""
import json

import cv2
import numpy as np
import pytest
import torch
from PIL import Image

pytest.importorskip("pyrender")

from img2prog.cli.main import main  # noqa: E402
from img2prog.core import constants as C  # noqa: E402
from img2prog.inference import shipped_weights  # noqa: E402
from img2prog.io.images import crop_square, mask_bbox, square_box  # noqa: E402
from img2prog.reconstruct import pix3d_scores, protocol_grid  # noqa: E402
from img2prog.training.checkpoint import load_checkpoint, save_checkpoint  # noqa: E402

S, N = 32, 16  # the tiny presets' picture side and voxel grid


def _variant(src, dst, layer: str, bias: float):
    """A copy of checkpoint ``src`` whose ``layer`` (a conv) outputs the constant ``bias``."""
    ck = load_checkpoint(src)
    state = dict(ck["model"])
    state[layer + ".weight"] = torch.zeros_like(state[layer + ".weight"])
    state[layer + ".bias"] = torch.full_like(state[layer + ".bias"], bias)
    save_checkpoint(dst, kind=ck["kind"], model=state, config=ck["config"])
    return dst


@pytest.fixture(scope="module")
def weights(rendered, tmp_path_factory):
    """2-step tiny checkpoints and their constant-output variants."""
    from img2prog.training.image import PRESETS, train_image

    base = tmp_path_factory.mktemp("image-weights")
    quiet = {"progress": False, "log": lambda *_: None}
    import dataclasses

    train_image(dataclasses.replace(PRESETS["sketch"]["tiny"], train_set=str(rendered), val_set=str(rendered)),
                base / "sketch", **quiet)
    train_image(dataclasses.replace(PRESETS["voxel"]["tiny"], train_set=str(rendered)), base / "voxel", **quiet)
    sk, vx = base / "sketch" / "best.pt", base / "voxel" / "last.pt"  # no --val-set: no best.pt
    from img2prog.models.sketch import VoxelHead, VoxelHeadConfig

    head64 = VoxelHeadConfig(size=64, grid=16, width=4, latent=8, channels=(8, 8, 4, 4))
    save_checkpoint(base / "voxel64.pt", kind="voxel", model=VoxelHead(head64).state_dict(), config=head64.to_dict())
    return {"sketch": sk, "voxel": vx, "voxel64": base / "voxel64.pt",
            "sketch_all": _variant(sk, base / "sketch_all.pt", "silhouette.head", 10.0),  # silhouette everywhere
            "sketch_none": _variant(sk, base / "sketch_none.pt", "silhouette.head", -10.0),  # nowhere
            "voxel_all": _variant(vx, base / "voxel_all.pt", "deconv.3", 4.0),  # every voxel on (p = 0.98)
            "voxel_none": _variant(vx, base / "voxel_none.pt", "deconv.3", -10.0)}  # none on


def _w(weights, sketch="sketch", voxel="voxel"):
    return ["--sketch-weights", str(weights[sketch]), "--voxel-weights", str(weights[voxel]), "--threads", "1"]


def run(capsys, *args):
    """``img2prog ARGS`` in this process: (exit code, stdout, stderr)."""
    capsys.readouterr()
    code = main([str(a) for a in args])
    out, err = capsys.readouterr()
    return code, out, err


def _photo(rendered, k=0):
    view = rendered / "chair" / "000000"
    return view / f"v0{k}_rgb.png", view / f"v0{k}_mask.png"


def _read(path):
    img = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    assert img is not None, path
    return img


def _check_outputs(out, *, source, image_size):
    """The files every reconstruction writes; returns (info, voxels, prob)."""
    info = json.loads((out / "info.json").read_text())
    assert info["mask_source"] == source and info["image_size"] == list(image_size)
    for name in ("depth.png", "normals.png", "silhouette.png"):
        assert _read(out / name).shape[:2] == (S, S), name
    summary = _read(out / "summary.png")
    assert summary.shape[1] > 5 * 256 > summary.shape[0]  # one row of five tiles
    with np.load(out / "voxels.npz") as z:
        assert set(z.files) == {"voxels", "prob"}
        vox, prob = z["voxels"], z["prob"]
    assert vox.dtype == bool and vox.shape == (N, N, N)
    assert prob.dtype == np.float32 and prob.shape == (N, N, N) and 0 <= prob.min() and prob.max() <= 1
    assert np.array_equal(vox, prob >= 0.5)
    assert info["voxels_on"] == int(vox.sum())
    assert (out / "mesh.obj").is_file() == bool(vox.any()) == (info["mesh"] == "mesh.obj")
    return info, vox, prob


def _box(info):
    b = info["crop_box"]
    return b["cx"], b["cy"], b["side"]


# ---------------------------------------------------------------- reconstruct IMAGE
def test_reconstruct_with_a_mask(rendered, weights, tmp_path, capsys):
    img, mask = _photo(rendered)
    code, out, err = run(capsys, "reconstruct", img, "--mask", mask, "--out", tmp_path / "o", *_w(weights, voxel="voxel_all"))
    assert code == 0, err
    assert "cropped by the given mask" in out and f"{N ** 3} voxels on" in out
    info, vox, _ = _check_outputs(tmp_path / "o", source="given", image_size=(64, 64))
    m = _read(mask) > 127
    box = square_box(mask_bbox(m), pad=C.CROP_PAD)
    assert _box(info) == pytest.approx(box)
    # The silhouette the head used is the given mask's crop (white on black).
    sil = _read(tmp_path / "o" / "silhouette.png")
    assert np.array_equal(sil[..., 0] > 127, crop_square(m, box, S))
    # Depth / normal pictures: black / grey off the silhouette.
    on = sil[..., 0] > 127
    assert (_read(tmp_path / "o" / "depth.png")[~on] == 0).all()
    assert (_read(tmp_path / "o" / "normals.png")[~on] == 128).all()
    # Every voxel on: a mesh of the whole cube.
    assert vox.all() and (tmp_path / "o" / "mesh.obj").stat().st_size > 200
    assert info["name"] == "v00_rgb" and info["image"] == str(img)


def test_reconstruct_with_the_trained_head(rendered, weights, tmp_path, capsys):
    # The 2-step head's voxels: whatever they are, the files agree with one another.
    img, mask = _photo(rendered, 1)
    code, _, err = run(capsys, "reconstruct", img, "--mask", mask, "--out", tmp_path / "o", *_w(weights))
    assert code == 0, err
    _check_outputs(tmp_path / "o", source="given", image_size=(64, 64))


def test_reconstruct_without_a_mask_uses_the_predicted_silhouette(rendered, weights, tmp_path, capsys):
    img, _ = _photo(rendered)
    code, out, err = run(capsys, "reconstruct", img, "--out", tmp_path / "o", *_w(weights, sketch="sketch_all"))
    assert code == 0, err
    assert "the predicted silhouette (no mask given)" in out
    info, vox, _ = _check_outputs(tmp_path / "o", source="predicted", image_size=(64, 64))
    # a silhouette over the whole letterboxed photo: the box is the whole picture, padded
    assert _box(info) == pytest.approx((32.0, 32.0, 64 * (1 + 2 * C.CROP_PAD)))
    assert (_read(tmp_path / "o" / "silhouette.png") == 255).all()


def test_reconstruct_without_a_mask_and_no_object_found(rendered, weights, tmp_path, capsys):
    img, _ = _photo(rendered)
    code, out, err = run(capsys, "reconstruct", img, "--out", tmp_path / "o", *_w(weights, sketch="sketch_none"))
    assert code == 2 and err.count("\n") == 1 and "Traceback" not in err, err
    assert "no object found" in err and "give --mask" in err and str(img) in err
    assert not (tmp_path / "o").exists()


def test_reconstruct_without_a_mask_with_the_trained_estimator(rendered, weights, tmp_path, capsys):
    # The 2-step estimator finds something or nothing; either way the outcome is clean,
    # and the same on a second run.
    img, _ = _photo(rendered)
    results = [run(capsys, "reconstruct", img, "--out", tmp_path / f"o{k}", *_w(weights)) for k in range(2)]
    assert results[0][0] == results[1][0] in (0, 2)
    code, _, err = results[0]
    if code == 0:
        _check_outputs(tmp_path / "o0", source="predicted", image_size=(64, 64))
        assert np.array_equal(_read(tmp_path / "o0" / "silhouette.png"), _read(tmp_path / "o1" / "silhouette.png"))
    else:
        assert "no object found" in err and err.count("\n") == 1


def test_grey_and_rgba_photos(rendered, weights, tmp_path, capsys):
    img, mask = _photo(rendered)
    rgb = np.asarray(Image.open(img).convert("RGB"))
    m = _read(mask) > 127
    Image.fromarray(rgb).convert("L").save(tmp_path / "grey.png")
    code, _, err = run(capsys, "reconstruct", tmp_path / "grey.png", "--mask", mask, "--out", tmp_path / "g", *_w(weights))
    assert code == 0, err
    grey, _, _ = _check_outputs(tmp_path / "g", source="given", image_size=(64, 64))
    # RGBA: the alpha channel is the mask, without --mask
    Image.fromarray(np.dstack([rgb, np.where(m, 255, 0).astype(np.uint8)]), "RGBA").save(tmp_path / "rgba.png")
    code, out, err = run(capsys, "reconstruct", tmp_path / "rgba.png", "--out", tmp_path / "a", *_w(weights))
    assert code == 0, err
    assert "the photo's alpha channel" in out
    info, _, _ = _check_outputs(tmp_path / "a", source="alpha", image_size=(64, 64))
    assert _box(info) == pytest.approx(_box(grey))  # the same mask, so the same crop
    assert np.array_equal(_read(tmp_path / "a" / "silhouette.png"), _read(tmp_path / "g" / "silhouette.png"))
    # A fully opaque alpha channel is no mask: the predicted silhouette is used.
    Image.fromarray(np.dstack([rgb, np.full(m.shape, 255, np.uint8)]), "RGBA").save(tmp_path / "opaque.png")
    code, _, err = run(capsys, "reconstruct", tmp_path / "opaque.png", "--out", tmp_path / "p",
                       *_w(weights, sketch="sketch_all"))
    assert code == 0, err
    assert json.loads((tmp_path / "p" / "info.json").read_text())["mask_source"] == "predicted"


def test_large_phone_jpeg(rendered, weights, tmp_path, capsys):
    img, mask = _photo(rendered)
    W, H = 4032, 3024
    big = cv2.resize(_read(img), (W, H), interpolation=cv2.INTER_LINEAR)
    assert cv2.imwrite(str(tmp_path / "big.jpg"), big, [cv2.IMWRITE_JPEG_QUALITY, 90])
    big_mask = cv2.resize(_read(mask), (W, H), interpolation=cv2.INTER_NEAREST)
    assert cv2.imwrite(str(tmp_path / "big_mask.png"), big_mask)
    code, _, err = run(capsys, "reconstruct", tmp_path / "big.jpg", "--mask", tmp_path / "big_mask.png",
                       "--out", tmp_path / "o", *_w(weights))
    assert code == 0, err
    info, _, _ = _check_outputs(tmp_path / "o", source="given", image_size=(W, H))
    box = square_box(mask_bbox(big_mask > 127), pad=C.CROP_PAD)
    assert _box(info) == pytest.approx(box)
    # The same object as in the 64px picture, 63 x 47.25 times larger (a non-uniform
    # stretch: the square follows the longer, x-scaled side).
    small = square_box(mask_bbox(_read(mask) > 127), pad=C.CROP_PAD)
    assert box[0] == pytest.approx(small[0] * W / 64, abs=40) and box[1] == pytest.approx(small[1] * H / 64, abs=40)
    # and without a mask (the whole 12-megapixel photo letterboxed first)
    code, _, err = run(capsys, "reconstruct", tmp_path / "big.jpg", "--out", tmp_path / "p",
                       *_w(weights, sketch="sketch_all"))
    assert code == 0, err
    info, _, _ = _check_outputs(tmp_path / "p", source="predicted", image_size=(W, H))
    assert _box(info) == pytest.approx((W / 2, H / 2, W * (1 + 2 * C.CROP_PAD)))


# ---------------------------------------------------------------- bad input
def _bad_files(rendered, tmp):
    img, mask = _photo(rendered)
    (tmp / "text.png").write_text("not a picture\n")
    data = img.read_bytes()
    (tmp / "trunc.png").write_bytes(data[: len(data) // 2])
    rgb = _read(img)
    cv2.imwrite(str(tmp / "photo.jpg"), cv2.resize(rgb, (256, 256)))
    data = (tmp / "photo.jpg").read_bytes()
    (tmp / "trunc.jpg").write_bytes(data[: len(data) // 2])
    cv2.imwrite(str(tmp / "empty_mask.png"), np.zeros((64, 64), np.uint8))
    cv2.imwrite(str(tmp / "small_mask.png"), np.full((32, 48), 255, np.uint8))
    (tmp / "corrupt.pt").write_bytes(b"PK\x03\x04 this is not a checkpoint")
    return {"img": img, "mask": mask, "tmp": tmp}


@pytest.mark.parametrize("args, message", [
    (["{tmp}/missing.png"], "missing.png: expected an existing image file, got no such file"),
    (["{tmp}/text.png"], "text.png: expected an image (PNG or JPEG), got a file that is not a readable image"),
    (["{tmp}/trunc.png"], "trunc.png: expected a complete image, got a truncated file"),
    (["{tmp}/trunc.jpg"], "trunc.jpg: expected a complete image, got a truncated file"),
    (["{img}", "--mask", "{tmp}/empty_mask.png"], "empty_mask.png: empty mask (no foreground pixel)"),
    (["{img}", "--mask", "{tmp}/small_mask.png"], "small_mask.png: mask is 48x32 (WxH), the image is 64x64"),
    (["{img}", "--mask", "{tmp}/missing_mask.png"], "missing_mask.png: expected an existing mask file"),
    (["{img}", "--pix3d", "{tmp}/pix3d.json"], "give either IMAGE or --pix3d pix3d.json"),
    ([], "give either IMAGE or --pix3d pix3d.json"),
    (["--pix3d", "{tmp}/pix3d.json", "--mask", "{mask}"], "--mask goes with IMAGE"),
    (["{img}", "--sketch-weights", "{tmp}/corrupt.pt"], "corrupt.pt: not a readable checkpoint"),
    (["{img}", "--voxel-weights", "{tmp}/missing.pt"], "missing.pt: no such checkpoint"),
    (["{img}", "--voxel-weights", "{sketch}"], "holds a 'sketch' checkpoint, expected 'voxel'"),
    (["{img}", "--voxel-weights", "{voxel64}"], "the sketch estimator makes 32px maps, the voxel head takes 64px"),
    (["{img}", "--device", "cuda:7"], "device 'cuda:7'"),
])
def test_reconstruct_bad_input_one_line_exit_2(args, message, rendered, weights, tmp_path, capsys):
    if "--device" in args and torch.cuda.device_count() > 7:
        pytest.skip("this machine has a cuda:7")
    fill = _bad_files(rendered, tmp_path) | {"sketch": weights["sketch"], "voxel64": weights["voxel64"]}
    given = [a.format(**fill) for a in args]
    for opt, key in (("--sketch-weights", "sketch"), ("--voxel-weights", "voxel")):
        if opt not in given:
            given += [opt, str(weights[key])]
    code, out, err = run(capsys, "reconstruct", *given, "--out", tmp_path / "o", "--threads", "1")
    assert code == 2, (out, err)
    assert err.count("\n") == 1 and "Traceback" not in err, err
    assert err.startswith("img2prog reconstruct: error: ") and message in err, err
    assert not (tmp_path / "o").exists()


def test_reconstruct_photo_with_array_masks_and_a_bbox(rendered, weights):
    from img2prog.core.errors import InputError
    from img2prog.reconstruct import ImageStage, reconstruct_photo

    stage = ImageStage.load(weights["sketch"], weights["voxel"])
    assert stage.size == S and not stage.sketch.training and not stage.head.training
    img, mask = _photo(rendered)
    m = _read(mask) > 127
    res = reconstruct_photo(stage, img, mask=m)
    assert res["mask_source"] == "given" and res["image_size"] == (64, 64)
    assert res["crop"].shape == (S, S, 3) and res["crop"].dtype == np.uint8
    assert res["depth"].shape == (S, S) and res["normal"].shape == (3, S, S) and res["prob"].shape == (S, S)
    assert res["voxels"].shape == (N, N, N) and res["voxels"].dtype == np.float32
    assert np.array_equal(res["silhouette"], crop_square(m, square_box(mask_bbox(m), pad=C.CROP_PAD), S))
    # a given bbox replaces the mask's box (Pix3D's entries bring theirs)
    res = reconstruct_photo(stage, img, mask=m, bbox=(8, 8, 40, 24))
    assert res["box"] == pytest.approx((24.0, 16.0, 32 * (1 + 2 * C.CROP_PAD)))
    with pytest.raises(InputError, match="mask: empty mask"):
        reconstruct_photo(stage, img, mask=np.zeros((64, 64), bool))
    with pytest.raises(InputError, match=r"mask: is 32x16 \(WxH\), the image is 64x64"):
        reconstruct_photo(stage, img, mask=np.ones((16, 32), bool))


@pytest.mark.skipif(not all(shipped_weights(k).is_file() for k in ("sketch", "voxel")),
                    reason="no shipped image-stage weights yet (img2prog/weights/sketch.pt, voxel.pt are being trained)")
def test_shipped_weights_find_the_object(rendered, tmp_path, capsys):
    img, mask = _photo(rendered)
    code, out, err = run(capsys, "reconstruct", img, "--out", tmp_path / "o", "--threads", "1")
    assert code == 0, err
    info = json.loads((tmp_path / "o" / "info.json").read_text())
    assert info["mask_source"] == "predicted" and info["voxels_on"] > 0
    # the predicted box is close to the true mask's
    true = square_box(mask_bbox(_read(mask) > 127), pad=C.CROP_PAD)
    assert abs(_box(info)[0] - true[0]) < 8 and abs(_box(info)[1] - true[1]) < 8


# ---------------------------------------------------------------- Pix3D
def test_reconstruct_pix3d(pix3d_root, weights, tmp_path, capsys):
    code, out, err = run(capsys, "reconstruct", "--pix3d", pix3d_root / "pix3d.json", "--out", tmp_path / "p",
                         "--quiet", *_w(weights, voxel="voxel_all"))
    assert code == 0, err
    res = json.loads((tmp_path / "p" / "results.json").read_text())
    assert "CC BY 4.0" in res["attribution"] and res["source"] == str(pix3d_root / "pix3d.json")
    rows = res["photos"]
    assert [r["name"] for r in rows] == ["bed/0001", "bed/0002", "bed/0010", "chair/0044"]
    for r in rows:
        assert r["mask_source"] == "given" and r["scored"] is True
        assert 0 < r["iou"] <= 1 and r["cd"] > 0 and r["emd"] > 0
        info = json.loads((tmp_path / "p" / r["name"] / "info.json").read_text())
        assert info["name"] == r["name"] and "CC BY 4.0" in info["pix3d"]
        assert (tmp_path / "p" / r["name"] / "mesh.obj").is_file()
    a = res["all"]
    assert set(a) == {"iou", "threshold", "cd", "emd", "photos"} and a["photos"] == 4
    assert a["iou"] == pytest.approx(np.mean([r["iou"] for r in rows]))
    assert a["cd"] == pytest.approx(np.mean([r["cd"] for r in rows]))
    assert {c: s["photos"] for c, s in res["by_category"].items()} == {"bed": 3, "chair": 1}
    assert res["by_category"]["chair"]["iou"] == pytest.approx(rows[3]["iou"])
    assert out.count("mask given") == 4 and "4 photo(s) scored against their voxel.mat" in out


def _dies_after(n: int, calls: list):
    """A stand-in for `reconstruct_photo` that notes each call and dies, as a killed run
    would, at call ``n`` (never for n < 0)."""
    import img2prog.reconstruct as rec

    real = rec.reconstruct_photo

    def reconstruct_photo(*args, **kw):
        if len(calls) == n:
            raise KeyboardInterrupt
        calls.append(args[1])
        return real(*args, **kw)
    return reconstruct_photo


def test_reconstruct_pix3d_resume(pix3d_root, weights, tmp_path, capsys, monkeypatch):
    import img2prog.reconstruct as rec

    args = ["reconstruct", "--pix3d", pix3d_root / "pix3d.json", *_w(weights, voxel="voxel_all")]
    code, _, err = run(capsys, *args, "--out", tmp_path / "whole", "--quiet")
    assert code == 0, err
    with monkeypatch.context() as m:
        m.setattr(rec, "reconstruct_photo", _dies_after(2, []))
        code, _, err = run(capsys, *args, "--out", tmp_path / "cut", "--quiet")
    assert code == 130 and "interrupted" in err
    assert not (tmp_path / "cut" / "results.json").exists()
    assert json.loads((tmp_path / "cut" / rec.PIX3D_PROGRESS_FILE).read_text())["photos"] == 2

    calls = []
    monkeypatch.setattr(rec, "reconstruct_photo", _dies_after(-1, calls))
    code, out, err = run(capsys, *args, "--out", tmp_path / "cut", "--resume")
    assert code == 0, err
    assert len(calls) == 2 and out.startswith(f"resuming {tmp_path / 'cut'}: 2 of 4 photo(s) done\n")
    whole, cut = (json.loads((tmp_path / d / "results.json").read_text()) for d in ("whole", "cut"))
    assert cut == whole  # the scores too: the probabilities read back are the ones computed

    # run again with --resume: nothing left to do, the same results
    code, _, err = run(capsys, *args, "--out", tmp_path / "cut", "--resume", "--quiet")
    assert code == 0 and len(calls) == 2, err
    assert json.loads((tmp_path / "cut" / "results.json").read_text()) == whole


@pytest.mark.parametrize("case, message", [
    ("other weights", "reconstruct-progress.json: written by a run of another pix3d.json or other weights; "
                      "run without --resume to start over"),
    ("lost entry", "bed/0001: recorded as done, but its voxels.npz / info.json cannot be read"),
    ("foreign file", "reconstruct-progress.json: expected the progress file of `img2prog reconstruct --pix3d`, "
                     "got other content"),
    ("no --pix3d", "--resume goes with --pix3d"),
])
def test_reconstruct_pix3d_resume_bad(case, message, pix3d_root, weights, tmp_path, capsys):
    args = ["reconstruct", "--pix3d", pix3d_root / "pix3d.json", "--out", tmp_path / "p", "--quiet"]
    code, _, err = run(capsys, *args, *_w(weights, voxel="voxel_all"))
    assert code == 0, err
    if case == "lost entry":
        (tmp_path / "p" / "bed" / "0001" / "voxels.npz").unlink()
    if case == "foreign file":
        (tmp_path / "p" / "reconstruct-progress.json").write_text(json.dumps({"key": "x", "photos": "all"}))
    if case == "no --pix3d":
        args = ["reconstruct", tmp_path / "photo.png", "--out", tmp_path / "q"]
    code, _, err = run(capsys, *args, "--resume", *_w(weights, voxel="voxel_none" if case == "other weights" else "voxel_all"))
    assert code == 2 and err.count("\n") == 1 and "Traceback" not in err, err
    assert message in err


def _one_entry_json(pix3d_root, tmp_path):
    """A pix3d.json with the one chair entry, paths made absolute."""
    entries = json.loads((pix3d_root / "pix3d.json").read_text())
    e = next(x for x in entries if x["category"] == "chair")
    for k in ("img", "mask", "voxel"):
        e[k] = str(pix3d_root / e[k])
    p = tmp_path / "one.json"
    p.write_text(json.dumps([e]))
    return p


def test_reconstruct_pix3d_with_only_empty_predictions(pix3d_root, weights, tmp_path, capsys):
    code, out, err = run(capsys, "reconstruct", "--pix3d", _one_entry_json(pix3d_root, tmp_path), "--out",
                         tmp_path / "p", "--quiet", *_w(weights, voxel="voxel_none"))
    assert code == 0, err
    res = json.loads((tmp_path / "p" / "results.json").read_text())
    assert res["all"]["cd"] is None and res["photos"][0]["cd"] is None


# ---------------------------------------------------------------- evaluate-image
def test_evaluate_image_on_renders(rendered, weights, tmp_path, capsys):
    code, out, err = run(capsys, "evaluate-image", "--renders", rendered, "--count", "4", "--cd-count", "2",
                         "--out", tmp_path / "e", "--quiet", *_w(weights, voxel="voxel_all"))
    assert code == 0, err
    res = json.loads((tmp_path / "e" / "evaluation.json").read_text())
    assert res["sketch_weights"] == str(weights["sketch"]) and res["voxel_weights"] == str(weights["voxel_all"])
    r = res["renders"]
    assert r["set"] == str(rendered)
    assert set(r["sketch"]) == {"depth_abs", "depth_rel", "normal_deg", "silhouette_iou", "samples"}
    assert r["sketch"]["samples"] == 4
    for src in ("true_sketch", "predicted_sketch"):
        v = r["voxels"][src]
        assert set(v) == {"iou", "cd", "empty_predictions", "samples", "iou_by_category"} and v["samples"] == 4
        assert 0 < v["iou"] < 1 and v["cd"] > 0 and v["empty_predictions"] == 0  # every voxel on
    md = (tmp_path / "e" / "evaluation.md").read_text()
    assert f"Held-out renders (4 samples of {rendered})" in md and "| voxel IoU / CD (true sketch) |" in md
    assert md.strip() in out


def test_evaluate_image_with_a_64_cubed_head(rendered, weights, tmp_path, capsys):
    """A fine head is scored at the program grid (pooled to 32^3) and at its own."""
    from img2prog.models.sketch import VoxelHead, VoxelHeadConfig

    cfg = VoxelHeadConfig(size=32, grid=64, width=4, latent=8, channels=(8, 8, 4, 4, 4))
    save_checkpoint(tmp_path / "fine.pt", kind="voxel", model=VoxelHead(cfg).state_dict(), config=cfg.to_dict())
    code, _, err = run(capsys, "evaluate-image", "--renders", rendered, "--count", "2", "--cd-count", "1",
                       "--out", tmp_path / "e", "--quiet", "--sketch-weights", weights["sketch"],
                       "--voxel-weights", tmp_path / "fine.pt", "--threads", "1")
    assert code == 0, err
    v = json.loads((tmp_path / "e" / "evaluation.json").read_text())["renders"]["voxels"]["true_sketch"]
    assert v["fine_grid"] == 64 and 0 <= v["iou_fine"] <= 1 and 0 <= v["iou"] <= 1 and v["samples"] == 2


@pytest.mark.parametrize("args, message", [
    ([], "nothing to evaluate: give --renders DIR, --pix3d pix3d.json or --render-count N"),
    (["--renders", "{tmp}/missing"], "--renders {tmp}/missing: no such folder"),
])
def test_evaluate_image_bad_input(args, message, weights, tmp_path, capsys):
    code, _, err = run(capsys, "evaluate-image", *[a.format(tmp=tmp_path) for a in args], "--out", tmp_path / "e",
                       *_w(weights))
    assert code == 2 and err.count("\n") == 1 and "Traceback" not in err, err
    assert message.format(tmp=tmp_path) in err
    assert not (tmp_path / "e").exists()


# ---------------------------------------------------------------- the Pix3D protocol
def _box_grid(size=32, lo=(4, 6, 10), ext=(4, 8, 2)):
    g = np.zeros((size,) * 3, bool)
    g[lo[0]:lo[0] + ext[0], lo[1]:lo[1] + ext[1], lo[2]:lo[2] + ext[2]] = True
    return g


def _extent(g):
    idx = np.nonzero(g)
    return tuple(int(i.max() - i.min() + 1) for i in idx), tuple(int(i.min()) for i in idx)


def test_protocol_grid_crops_and_cubes_a_box():
    out = protocol_grid(_box_grid())
    assert out.shape == (32, 32, 32) and out.dtype == bool
    ext, start = _extent(out)
    assert ext == (16, 32, 8)  # the longest side (8) becomes 32 long; the others scale with it
    assert start == (8, 0, 12)  # centred
    assert out.sum() == 16 * 32 * 8  # a solid box stays solid
    # The same box in a 64^3 grid (twice as large) is max-pooled to 32^3 first: the same result.
    assert np.array_equal(protocol_grid(_box_grid(64, (8, 12, 20), (8, 16, 4))), out)
    # Probabilities: the threshold decides what is occupied.
    p = 0.3 * _box_grid().astype(np.float32)
    assert protocol_grid(p) is None
    assert np.array_equal(protocol_grid(p, threshold=0.2), out)
    assert protocol_grid(np.zeros((32, 32, 32))) is None


def test_pix3d_scores_known_answers():
    g = _box_grid(ext=(10, 8, 6))
    same = pix3d_scores([g.astype(np.float32)], [g])
    assert same["iou"] == 1.0 and same["cd"] == pytest.approx(0.0, abs=1e-9) and same["emd"] == pytest.approx(0.0, abs=1e-9)
    assert same["threshold"] == pytest.approx(0.01)  # the first threshold already gives IoU 1
    assert len(same["per_shape"]) == 1 and same["per_shape"][0]["iou"] == 1.0
    empty = pix3d_scores([np.zeros((32, 32, 32), np.float32)], [g])
    assert empty["iou"] == 0.0 and empty["cd"] is None and empty["emd"] is None
    assert empty["per_shape"] == [{"iou": 0.0, "cd": None, "emd": None}]
    # Translation and scale do not count: a shifted, 16^3 copy still scores IoU 1.
    small = np.zeros((16, 16, 16), np.float32)
    small[1:6, 2:6, 9:12] = 0.9
    big = np.zeros((32, 32, 32), bool)
    big[0:10, 10:18, 3:9] = True
    assert pix3d_scores([small], [big])["iou"] == 1.0
    # Mixed: one perfect, one empty -> mean IoU 0.5, CD the mean of the non-empty ones.
    mixed = pix3d_scores([g.astype(np.float32), np.zeros((32, 32, 32), np.float32)], [g, g])
    assert mixed["iou"] == 0.5 and mixed["cd"] == pytest.approx(0.0, abs=1e-9)
    assert [r["cd"] is None for r in mixed["per_shape"]] == [False, True]
    # The best threshold is searched: a faint prediction only matches at a low threshold.
    faint = 0.05 * g.astype(np.float32)
    f = pix3d_scores([faint], [g])
    assert f["iou"] == 1.0 and f["threshold"] <= 0.05
    assert f["cd"] is None  # below the marching-cubes level (0.5): no surface to sample


# ---------------------------------------------------------------- the map pictures
def test_map_pictures_known_answers():
    from img2prog.vis.maps import depth_picture, mask_picture, normal_picture

    mask = np.zeros((4, 4), bool)
    mask[1:3, 1:3] = True
    depth = np.array([[9, 9, 9, 9], [9, 1.0, 2.0, 9], [9, 1.5, 2.0, 9], [9, 9, 9, 9]])
    pic = depth_picture(depth, mask)
    assert pic.shape == (4, 4, 3) and pic.dtype == np.uint8
    assert (pic[~mask] == 0).all()
    bright = pic.astype(int).sum(-1)
    assert bright[1, 1] > bright[2, 1] > bright[1, 2] == bright[2, 2]  # near is bright
    assert (depth_picture(depth, np.zeros((4, 4), bool)) == 0).all()
    n = np.zeros((3, 4, 4))
    n[2] = 1.0  # facing the camera: (128, 128, 255)
    npic = normal_picture(n, mask)
    assert (npic[mask] == [128, 128, 255]).all() and (npic[~mask] == 128).all()
    assert np.array_equal(normal_picture(n.transpose(1, 2, 0), mask), npic)
    assert np.array_equal(mask_picture(mask)[..., 0], np.where(mask, 255, 0))
    assert mask_picture(np.full((2, 2), 0.5))[0, 0, 0] == 128


@pytest.mark.skipif(not all(shipped_weights(k).is_file() for k in ("sketch", "voxel")),
                    reason="no shipped image-stage weights")
def test_shipped_weights_on_a_real_photo(pix3d_root, tmp_path, capsys):
    # Pix3D (Sun et al., CVPR 2018), CC BY 4.0: chair 0044 with its mask, and a bed without one
    from img2prog.io.voxels import load_shape
    from img2prog.reconstruct import ImageStage, reconstruct_photo

    torch.set_num_threads(1)
    stage = ImageStage.load()
    res = reconstruct_photo(stage, pix3d_root / "img/chair/0044.png", mask=pix3d_root / "mask/chair/0044.png")
    score = pix3d_scores([res["voxels"]], [load_shape(pix3d_root / "model/chair/IKEA_URBAN/voxel.mat")])
    assert score["iou"] > 0.25 and score["cd"] < 0.2  # measured 0.365 / 0.114 when shipped
    code, out, err = run(capsys, "reconstruct", pix3d_root / "img/bed/0001.png", "--out", tmp_path / "bed",
                         "--threads", "1")
    assert code == 0, err
    assert "the predicted silhouette (no mask given)" in out
    assert json.loads((tmp_path / "bed" / "info.json").read_text())["voxels_on"] > 100
