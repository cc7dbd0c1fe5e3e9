"""`img2prog photo` and `img2prog compare` end to end with the shipped weights: output
files and their formats, bad inputs (one line, exit 2, nothing written), `--resume`,
the self-contained report.

Pix3D (Sun et al., CVPR 2018) photos, masks and voxels from shared/data/pix3d are used
under CC BY 4.0; those tests are skipped where the data is missing.
"""
import json
from html.parser import HTMLParser

import cv2
import numpy as np
import pytest
from PIL import Image

pytest.importorskip("pyrender")

from img2prog.cli.main import main  # noqa: E402


def run(capsys, *args):
    capsys.readouterr()
    code = main([str(a) for a in args])
    out, err = capsys.readouterr()
    return code, out, err


def _photo(rendered, k=0):
    view = rendered / "chair" / "000000"
    return view / f"v0{k}_rgb.png", view / f"v0{k}_mask.png"


def test_photo_end_to_end_on_a_rendered_chair(rendered, tmp_path, capsys, one_thread):
    from img2prog.executor.symbolic import execute
    from img2prog.io.programs import load_programs

    img, mask = _photo(rendered)
    out = tmp_path / "o"
    code, stdout, err = run(capsys, "photo", img, "--mask", mask, "--out", out, "--threads", "1")
    assert code == 0, err
    assert "silhouette IoU against the mask" in stdout
    for name in ("program.prog", "raw.npz", "completed.npz", "summary.png", "info.json"):
        assert (out / name).is_file(), name
    (prog, _), = load_programs(out / "program.prog")
    with np.load(out / "completed.npz") as z:
        assert set(z.files) == {"voxels"}
        completed = z["voxels"]
    assert completed.dtype == bool and completed.shape == (32, 32, 32)
    assert np.array_equal(completed, execute(prog)[0].numpy())  # the completed voxels are the program's
    with np.load(out / "raw.npz") as z:
        assert set(z.files) == {"voxels", "prob"}
        assert np.array_equal(z["voxels"], z["prob"] >= 0.5) and z["prob"].dtype == np.float32
    info = json.loads((out / "info.json").read_text())
    assert info["mask_source"] == "given"
    assert set(info["camera"]) >= {"azimuth", "elevation", "scale", "cu", "cv", "size"}
    ev = info["evidence"]
    assert 0 <= ev["silhouette_iou"] <= 1 and ev["chosen"] in {c["input"] for c in ev["candidates"]}
    assert set(info["seconds"]) >= {"load", "image_stage", "decode", "camera", "evidence"}
    assert (out / "completed.obj").is_file() == bool(completed.any())
    summary = cv2.imread(str(out / "summary.png"))
    assert summary.shape[1] > 7 * 256 > summary.shape[0]  # one row of seven tiles


def test_photo_and_compare_with_a_64_cubed_voxel_head(rendered, tmp_path, capsys, one_thread):
    """A fine voxel head (64^3, untrained here): the raw voxels keep its grid, the
    completion reads them max-pooled to the program's 32^3, compare scores them there."""
    import torch

    from img2prog.models.sketch import VoxelHead, VoxelHeadConfig
    from img2prog.training.checkpoint import save_checkpoint

    cfg = VoxelHeadConfig(grid=64, width=4, latent=8, channels=(8, 8, 4, 4, 4))  # the shipped sketches' 128 px
    torch.manual_seed(0)
    save_checkpoint(tmp_path / "fine.pt", kind="voxel", model=VoxelHead(cfg).state_dict(), config=cfg.to_dict())
    img, mask = _photo(rendered)
    w = ["--voxel-weights", tmp_path / "fine.pt", "--threads", "1"]
    code, _, err = run(capsys, "photo", img, "--mask", mask, "--out", tmp_path / "o", *w)
    assert code == 0, err
    with np.load(tmp_path / "o" / "raw.npz") as z:
        assert z["prob"].shape == (64, 64, 64) and z["voxels"].shape == (64, 64, 64)
    with np.load(tmp_path / "o" / "completed.npz") as z:
        assert z["voxels"].shape == (32, 32, 32)
    code, _, err = run(capsys, "compare", "--renders", rendered, "--count", "1", "--out", tmp_path / "c", "--workers",
                       "1", "--quiet", *w)
    assert code == 0, err
    (row,) = json.loads((tmp_path / "c" / "compare.json").read_text())["inputs"]
    assert 0 <= row["raw"]["iou"] <= 1 and 0 <= row["completed"]["iou"] <= 1


def test_photo_takes_grey_and_rgba_photos(rendered, tmp_path, capsys, one_thread):
    img, mask = _photo(rendered)
    rgb = np.asarray(Image.open(img).convert("RGB"))
    m = np.asarray(Image.open(mask)) > 0
    Image.fromarray(rgb).convert("L").save(tmp_path / "grey.png")
    Image.fromarray(np.dstack([rgb, np.where(m, 255, 0).astype(np.uint8)])).save(tmp_path / "rgba.png")
    code, _, err = run(capsys, "photo", tmp_path / "grey.png", "--mask", mask, "--out", tmp_path / "g", "--threads", "1")
    assert code == 0, err
    code, _, err = run(capsys, "photo", tmp_path / "rgba.png", "--out", tmp_path / "a", "--threads", "1")
    assert code == 0, err
    assert json.loads((tmp_path / "a" / "info.json").read_text())["mask_source"] == "alpha"


@pytest.mark.parametrize("args, message", [
    (["{tmp}/missing.png"], "missing.png: expected an existing image file, got no such file"),
    (["{tmp}/trunc.png"], "trunc.png: expected a complete image, got a truncated file"),
    (["{img}", "--mask", "{tmp}/empty_mask.png"], "empty_mask.png: empty mask (no foreground pixel)"),
    (["{img}", "--mask", "{tmp}/small_mask.png"], "small_mask.png: mask is 48x32 (WxH), the image is 64x64"),
    (["{img}", "--completion-weights", "{tmp}/missing.pt"], "missing.pt: no such checkpoint"),
    (["{img}", "--completion-weights", "{tmp}/sketch.pt"], "holds a 'sketch' checkpoint, expected 'generator'"),
])
def test_photo_bad_input_one_line_exit_2(args, message, rendered, tmp_path, capsys, one_thread):
    import shutil

    from img2prog.inference import shipped_weights

    img, _ = _photo(rendered)
    Image.new("L", (64, 64)).save(tmp_path / "empty_mask.png")
    Image.new("L", (48, 32), 255).save(tmp_path / "small_mask.png")
    (tmp_path / "trunc.png").write_bytes(img.read_bytes()[:200])
    shutil.copy(shipped_weights("sketch"), tmp_path / "sketch.pt")
    given = [a.format(tmp=tmp_path, img=img) for a in args]
    code, out, err = run(capsys, "photo", *given, "--out", tmp_path / "o", "--threads", "1")
    assert code == 2, (out, err)
    assert err.count("\n") == 1 and "Traceback" not in err, err
    assert err.startswith("img2prog photo: error: ") and message in err, err
    assert not (tmp_path / "o").exists()


class _Rows(HTMLParser):
    """The report's input rows: the data-name of each and the <img> sources in it."""

    def __init__(self):
        super().__init__()
        self.rows, self.srcs, self._row = {}, [], None

    def handle_starttag(self, tag, attrs):
        a = dict(attrs)
        if tag == "tr" and "data-name" in a:
            self._row = a["data-name"]
            self.rows[self._row] = []
        if tag == "img":
            self.srcs.append(a.get("src", ""))
            if self._row is not None:
                self.rows[self._row].append(a.get("src", ""))

    def handle_endtag(self, tag):
        if tag == "tr":
            self._row = None


def _without_timing(result):
    return json.dumps(result, sort_keys=True)


def test_compare_renders_report_and_resume(rendered, tmp_path, capsys, one_thread):
    whole = tmp_path / "whole"
    code, out, err = run(capsys, "compare", "--renders", rendered, "--out", whole, "--batch", "3", "--threads", "1",
                         "--quiet")
    assert code == 0, err
    assert "IoU raw" in out and "overall" in out
    res = json.loads((whole / "compare.json").read_text())
    n = len(res["inputs"])
    assert n == res["overall"]["count"] == 8  # 2 programs x 2 categories x 2 views
    for side in ("raw", "completed"):
        assert set(res["overall"][side]) == {"iou", "chamfer", "emd", "stable", "connected"}
    assert set(res["categories"]) == {"chair", "table"}
    rows = _Rows()
    rows.feed((whole / "report.html").read_text())
    assert set(rows.rows) == {r["name"] for r in res["inputs"]}
    assert all(len(s) == 4 and all(x.startswith("data:image/png;base64,") for x in s) for s in rows.rows.values())
    assert not any(x.startswith("http") for x in rows.srcs)
    assert "| chair |" in (whole / "report.md").read_text()
    # a killed run: the log holds its header, 5 inputs and half a line; --resume ends as the whole run
    part = tmp_path / "part"
    code, _, err = run(capsys, "compare", "--renders", rendered, "--out", part, "--batch", "3", "--threads", "1",
                       "--quiet")
    assert code == 0, err
    log = (part / "compare-progress.jsonl").read_text().splitlines(keepends=True)
    (part / "compare-progress.jsonl").write_text("".join(log[:6]) + log[6][:40])
    (part / "compare.json").unlink()
    code, out, err = run(capsys, "compare", "--renders", rendered, "--out", part, "--batch", "3", "--threads", "1",
                         "--resume")
    assert code == 0, err
    assert "5 of 8 input(s) done" in out
    assert _without_timing(json.loads((part / "compare.json").read_text())) == _without_timing(res)


@pytest.mark.parametrize("args, message", [
    ([], "give either --renders SET or --pix3d pix3d.json"),
    (["--renders", "{set}", "--pix3d", "{tmp}/p.json"], "give either --renders SET or --pix3d pix3d.json"),
    (["--renders", "{tmp}"], "not a rendered set (no dataset.json"),
    (["--pix3d", "{tmp}/p.json"], "p.json: expected a readable UTF-8 json file"),
    (["--renders", "{set}", "--batch", "0"], "--batch: expected a count >= 1, got 0"),
])
def test_compare_bad_input_one_line_exit_2(args, message, rendered, tmp_path, capsys, one_thread):
    given = [a.format(tmp=tmp_path, set=rendered) for a in args]
    code, out, err = run(capsys, "compare", *given, "--out", tmp_path / "o", "--threads", "1")
    assert code == 2, (out, err)
    assert err.count("\n") == 1 and "Traceback" not in err, err
    assert err.startswith("img2prog compare: error: ") and message in err, err
    assert not (tmp_path / "o").exists()


def test_compare_pix3d_photos(pix3d_root, tmp_path, capsys, one_thread):
    out = tmp_path / "p"
    code, stdout, err = run(capsys, "compare", "--pix3d", pix3d_root / "pix3d.json", "--out", out, "--threads", "1",
                            "--quiet")
    assert code == 0, err
    res = json.loads((out / "compare.json").read_text())
    assert res["overall"]["count"] == 4 and set(res["categories"]) == {"bed", "chair"}
    assert "CC BY 4.0" in res["attribution"] and "CC BY 4.0" in (out / "report.md").read_text()
    assert all(0 <= r["raw"]["iou"] <= 1 and 0 <= r["completed"]["iou"] <= 1 for r in res["inputs"])


def test_demo_runs_the_main_job_end_to_end(tmp_path, capsys, one_thread):
    from tests.conftest import PIX3D

    out = tmp_path / "demo"
    code, stdout, err = run(capsys, "demo", "--out", out, "--quiet")
    assert code == 0, err
    assert (out / "demo.png").is_file() and (out / "report.html").is_file() and (out / "report.md").is_file()
    res = json.loads((out / "compare.json").read_text())
    names = [r["name"] for r in res["inputs"]]
    assert names[:2] == ["chair/000000/v00", "table/000000/v00"]
    if PIX3D.is_dir():
        assert names[2:] == ["chair/0044"] and "CC BY 4.0" in res["attribution"]
        assert "CC BY 4.0" in json.loads((out / "photos" / "chair-0044" / "info.json").read_text())["attribution"]
    for n in names:
        folder = out / "photos" / n.replace("/", "-")
        assert (folder / "summary.png").is_file() and (folder / "program.prog").is_file()
        assert f"{n}: IoU raw" in stdout
    rows = _Rows()
    rows.feed((out / "report.html").read_text())
    assert set(rows.rows) == set(names)
