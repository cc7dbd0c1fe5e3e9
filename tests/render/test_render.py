"""Rendered training sets: map consistency, camera geometry, determinism, resume, reader, errors."""
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("pyrender")

from img2prog.core.errors import Img2ProgError, InputError  # noqa: E402
from img2prog.render.camera import (Camera, opencv_to_opengl, opengl_to_opencv, project,  # noqa: E402
                                    rotate_voxels, unproject, view_rotation, world_to_voxel)
from img2prog.render.dataset import (RenderSetConfig, contact_sheet, read_index,  # noqa: E402
                                     render_program_views, write_render_set)

SIZE = 64
CFG = RenderSetConfig(("chair", "table"), 2, views=2, size=SIZE, seed=3)
BOX = "Draw(Top, Rectangle, P=(-4, 0, 0), G=(8, 8, 8))\n"  # a0 [12, 20), a1 and a2 [8, 24)


def _imread(path):
    import cv2

    img = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    assert img is not None, path
    return img


def _files(root: Path) -> dict:
    return {str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()}


@pytest.fixture(scope="module")
def rendered(tmp_path_factory):
    root = tmp_path_factory.mktemp("set")
    res = write_render_set(root, CFG, progress=False)
    assert res["samples"] == 8 and res["rendered"] == 8
    return root


def test_maps_agree(rendered):
    from img2prog.render.scene import decode_depth

    entries = read_index(rendered)
    assert [e["id"] for e in entries] == list(range(8))
    for e in entries:
        depth = decode_depth(_imread(rendered / e["depth"]))
        mask = _imread(rendered / e["mask"]) > 0
        rgb, normal = _imread(rendered / e["rgb"]), _imread(rendered / e["normal"])[..., ::-1]
        assert rgb.shape == (SIZE, SIZE, 3) and rgb.dtype == np.uint8
        assert depth.shape == mask.shape == (SIZE, SIZE)
        assert np.array_equal(depth > 0, mask) and 0.05 < mask.mean() < 0.8
        n = normal.astype(np.float64) / 127.5 - 1.0  # raw decode, no re-normalisation
        length = np.linalg.norm(n, axis=-1)
        assert np.abs(length[mask] - 1).max() < 0.012
        assert np.all(n[mask][:, 2] > -0.02)  # every visible surface faces the camera (OpenGL +z)
        assert np.all(normal[~mask] == 128)


def test_known_box_depth_and_silhouette():
    from img2prog.dsl.text import parse_program
    from img2prog.executor.symbolic import unroll
    from img2prog.render.scene import ShapeRenderer, shape_parts

    r = ShapeRenderer(SIZE)
    try:
        r.set_shape(shape_parts(unroll(parse_program(BOX))))
        cam = Camera(0.0, 0.0, 2.0, (0.0, 0.0, 0.0), 34.0, SIZE, SIZE)  # on +a1, looking at -a1
        _, depth, normals = r.render(cam)
    finally:
        r.close()
    mask = depth > 0
    # The face toward the camera is the plane a1 = 0.25 (world): depth 2 - 0.25 everywhere.
    assert np.allclose(depth[mask], 1.75, atol=2e-3)
    assert np.allclose(normals[mask], [0, 0, 1], atol=0.02)
    # Silhouette: a2 spans [-0.25, 0.25] (image x), a0 spans [-0.125, 0.125] (image y, up).
    f = cam.K()[0, 0]
    rows, cols = np.nonzero(mask)
    assert abs((cols.max() - cols.min() + 1) - f * 0.5 / 1.75) <= 1.0
    assert abs((rows.max() - rows.min() + 1) - f * 0.25 / 1.75) <= 1.0
    # Projection of the box's corners matches the mask's bounding box within a pixel.
    corners = np.array([[a0, 0.25, a2] for a0 in (-0.125, 0.125) for a2 in (-0.25, 0.25)])
    uv, z = project(corners, cam.K(), cam.extrinsics())
    assert np.allclose(z, 1.75)
    assert abs(uv[:, 0].min() - cols.min()) <= 1.0 and abs(uv[:, 0].max() - cols.max()) <= 1.0
    assert abs(uv[:, 1].min() - rows.min()) <= 1.0 and abs(uv[:, 1].max() - rows.max()) <= 1.0
    # Camera right is +a2 and up is +a0 at azimuth 0: a0 up means the box top is at small rows.
    pts = unproject(depth, cam.K(), cam.extrinsics())
    assert np.allclose(pts[:, 1], 0.25, atol=2e-3)
    assert pts[:, 0].max() <= 0.125 + 0.01 and pts[:, 2].max() <= 0.25 + 0.01


def _near_voxels(vox: np.ndarray, pts: np.ndarray, reach: float) -> np.ndarray:
    """Whether each point lies within ``reach`` voxels (per axis) of an occupied voxel."""
    hit = np.zeros(len(pts), bool)
    steps = np.arange(-reach, reach + 1e-9, 1.0)
    for corner in np.array(np.meshgrid(steps, steps, steps, indexing="ij")).reshape(3, -1).T:
        idx = np.floor(pts + corner).astype(int)
        ok = np.all((idx >= 0) & (idx < vox.shape[0]), axis=1)
        hit[ok] |= vox[idx[ok, 0], idx[ok, 1], idx[ok, 2]]
    return hit


def test_unprojection_lands_on_voxels(rendered):
    from img2prog.data.rendered import load_sample

    for e in read_index(rendered):
        s = load_sample(rendered, e)
        pts = world_to_voxel(unproject(s["depth"], s["K"], s["extrinsics"]))
        assert len(pts) == s["mask"].sum() > 50
        # Surface points lie on the boundary of occupied voxels, so within half a voxel of
        # one -- except where the mesh is smoother than the voxels (a tilted back is a
        # sheared box in the mesh and a staircase of layers in the voxels; discs are
        # 48-gons): there, within one voxel.
        assert np.mean(_near_voxels(s["voxels"], pts, 0.5)) > 0.9, e["id"]
        assert np.all(_near_voxels(s["voxels"], pts, 1.0)), e["id"]


def test_camera_conventions():
    cam = Camera(30.0, 20.0, 2.5, (0.01, -0.02, 0.03), 34.0, SIZE, SIZE)
    E = cam.extrinsics()
    assert np.allclose(opencv_to_opengl(E), cam.pose_gl()) and np.allclose(opengl_to_opencv(cam.pose_gl()), E)
    assert np.allclose(E[:3, :3] @ E[:3, :3].T, np.eye(3))
    uv, z = project([cam.target], cam.K(), E)  # the target is at the picture's centre
    assert np.allclose(uv, (SIZE - 1) / 2) and np.isclose(z[0], 2.5)
    assert np.allclose(view_rotation(Camera(0.0, 0.0, 2.0)), np.eye(3))
    # 34 degrees horizontal field of view: the edge pixels' outer borders.
    assert np.isclose(np.degrees(2 * np.arctan(SIZE / 2 / cam.K()[0, 0])), 34.0)


def test_view_voxels(rendered):
    canonical = np.load(rendered / "chair/000000/voxels.npy")
    views = np.load(rendered / "chair/000000/view_voxels.npy")
    meta = json.loads((rendered / "chair/000000/meta.json").read_text())
    assert views.shape == (2, 32, 32, 32) and canonical.shape == (32, 32, 32)
    assert np.array_equal(rotate_voxels(canonical, np.eye(3)), canonical)
    for v, view in enumerate(meta["views"]):
        R = np.asarray(view["camera"]["view_rotation"])
        assert np.array_equal(views[v], rotate_voxels(canonical, R))
        back = rotate_voxels(views[v], R.T)
        inter, union = np.sum(back & canonical), np.sum(back | canonical)
        assert inter / union > 0.8
    # Up stays up in the view frame: the camera's up axis has a positive a0 component.
    assert all(np.asarray(v["camera"]["view_rotation"])[0, 0] > 0 for v in meta["views"])


def test_same_seed_is_byte_identical_and_shards_merge(rendered, tmp_path):
    for k in (1, 0):  # shards out of order; the last one merges the index
        res = write_render_set(tmp_path, CFG, shard=(k, 2), progress=False)
        assert res["samples"] == 4
    assert _files(tmp_path) == _files(rendered) | {
        f"index-{k}-of-2.jsonl": (tmp_path / f"index-{k}-of-2.jsonl").read_bytes() for k in (0, 1)}
    # A second run renders nothing; another seed gives other pictures.
    assert write_render_set(tmp_path, CFG, shard=(0, 2), progress=False)["rendered"] == 0
    other = tmp_path / "other"
    write_render_set(other, RenderSetConfig(("chair",), 1, views=1, size=SIZE, seed=4), progress=False)
    assert (other / "chair/000000/v00_rgb.png").read_bytes() != (rendered / "chair/000000/v00_rgb.png").read_bytes()


def test_kill_and_resume_gives_the_same_set(rendered, tmp_path):
    out = tmp_path / "killed"
    script = tmp_path / "slow_writer.py"
    # Spawned workers import this file too (as __mp_main__), so the patch reaches them:
    # programs with index >= 1 stall, and the kill lands with the index-0 programs done.
    script.write_text(
        "import sys, time\n"
        "import img2prog.render.dataset as D\n"
        "_render = D._render_unit\n"
        "def _slow(renderer, cfg, root, category, index):\n"
        "    if index >= 1:\n"
        "        time.sleep(120)\n"
        "    return _render(renderer, cfg, root, category, index)\n"
        "D._render_unit = _slow\n"
        "if __name__ == '__main__':\n"
        f"    cfg = D.RenderSetConfig(('chair', 'table'), 2, views=2, size={SIZE}, seed=3)\n"
        "    D.write_render_set(sys.argv[1], cfg, workers=2, progress=False)\n")
    proc = subprocess.Popen([sys.executable, str(script), str(out)], start_new_session=True)
    try:
        deadline = time.time() + 45
        while time.time() < deadline and len(list(out.glob("*/*/meta.json"))) < 2:
            time.sleep(0.2)
        assert len(list(out.glob("*/*/meta.json"))) == 2, "the writer did not get as far as expected"
    finally:
        os.killpg(proc.pid, signal.SIGKILL)  # the writer and its workers, mid-run
        proc.wait()
    assert not (out / "index.jsonl").exists()
    (out / "table/000001").mkdir(parents=True, exist_ok=True)
    (out / "table/000001/.v00_rgb.png.abc.tmp.png").write_bytes(b"half")  # a killed write
    res = write_render_set(out, CFG, progress=False)
    assert res["skipped"] == 4 and res["rendered"] == 4
    assert _files(out) == _files(rendered)


def test_dataset_reader(rendered):
    import torch

    from img2prog.data.rendered import RenderedDataset

    ds = RenderedDataset(rendered)
    assert len(ds) == 8
    item = ds[3]
    assert item["rgb"].shape == (3, SIZE, SIZE) and 0 <= item["rgb"].min() and item["rgb"].max() <= 1
    assert item["depth"].shape == item["mask"].shape == (1, SIZE, SIZE)
    assert item["normal"].shape == (3, SIZE, SIZE) and item["voxels"].shape == (1, 32, 32, 32)
    assert torch.equal(item["depth"] > 0, item["mask"] > 0)
    on = item["mask"][0] > 0
    assert torch.allclose(item["normal"].norm(dim=0)[on], torch.ones(()), atol=1e-4)
    assert item["K"].shape == (3, 3) and item["extrinsics"].shape == (4, 4)
    assert ds.program(3).startswith("Draw(") or ds.program(3).startswith("For(")
    torch.manual_seed(0)
    aug = RenderedDataset(rendered, augment=True, voxel_frame="both")[3]
    assert not torch.equal(aug["rgb"], item["rgb"]) and torch.equal(aug["depth"], item["depth"])
    assert torch.equal(aug["voxels"], item["voxels"]) and aug["view_voxels"].shape == (1, 32, 32, 32)
    batch = next(iter(torch.utils.data.DataLoader(RenderedDataset(rendered, voxel_frame="view"), batch_size=4)))
    assert batch["rgb"].shape == (4, 3, SIZE, SIZE) and batch["category"].tolist() == [1, 1, 0, 0]
    assert len(RenderedDataset(rendered, categories="table")) == 4


def test_render_one_program_and_contact_sheet(rendered, tmp_path):
    from img2prog.dsl.text import parse_program

    res = render_program_views(parse_program(BOX), tmp_path / "one", views=2, size=SIZE)
    sheet = _imread(res["sheet"])
    assert sheet.shape[1] > 4 * SIZE and sheet.shape[0] > 2 * SIZE
    assert (tmp_path / "one/v01_normal.png").is_file() and (tmp_path / "one/program.prog").read_text() == BOX
    pic = contact_sheet(rendered, samples=3)
    assert pic.dtype == np.uint8 and pic.shape[1] > 4 * SIZE and pic.shape[0] > 3 * SIZE


def test_bad_input(tmp_path):
    with pytest.raises(Img2ProgError, match="unknown category 'lamp'"):
        RenderSetConfig(("chair", "lamp"), 1)
    with pytest.raises(Img2ProgError, match="size: expected .*--size 128"):
        RenderSetConfig(("chair",), 1, size=0)
    blocker = tmp_path / "file"
    blocker.write_text("x")
    with pytest.raises(InputError, match="choose another --out"):
        write_render_set(blocker / "set", RenderSetConfig(("chair",), 1, size=SIZE), progress=False)
    with pytest.raises(InputError, match="different rendered set"):
        write_render_set(tmp_path / "a", RenderSetConfig(("chair",), 1, views=1, size=SIZE), progress=False)
        write_render_set(tmp_path / "a", RenderSetConfig(("chair",), 1, views=2, size=SIZE), progress=False)


def test_no_egl_is_one_line_naming_the_fix(tmp_path):
    env = dict(os.environ, PYOPENGL_PLATFORM="no-such-platform")
    env.pop("DISPLAY", None)
    r = subprocess.run([sys.executable, "-m", "img2prog.cli.main", "render-dataset",
                        "--count", "1", "--size", str(SIZE), "--out", str(tmp_path / "s"), "--quiet"],
                       capture_output=True, text=True, timeout=120, env=env)
    assert r.returncode == 2
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and "libegl1 libegl-mesa0 libgl1-mesa-dri libgbm1" in lines[0]
    assert "PYOPENGL_PLATFORM=osmesa" in lines[0]
