"""Render styles (photo) and Pix3D train-half shapes: camera draws, determinism, resume,
view voxels against the mask under roll, and the test-half refusal.

Pix3D (Sun et al., CVPR 2018; CC BY 4.0) voxels and split from shared/data/pix3d are used
where present (the Pix3D tests skip otherwise)."""
import importlib.util
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from img2prog.core.errors import Img2ProgError, InputError
from img2prog.render.camera import (Camera, focal_from_fov, project, rotate_voxels, sample_photo_camera,
                                    view_rotation)
from img2prog.render.styles import FLAT, PHOTO, STYLES, get_style

SIZE = 48


def _files(root: Path) -> dict:
    return {str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()}


VIEW_TO_CV = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])
"""View-frame axes (b0, b1, b2) = (camera up, toward the camera, camera right) -> OpenCV camera axes."""


def _silhouette(view_vox: np.ndarray, K, E, size: int, sub: int = 3) -> np.ndarray:  # noqa: N803
    """Pixels covered by the view-frame voxels placed in the camera frame as the view frame
    says (axes fixed to the camera's, the grid centre at the world origin: ``E[:3, 3]``),
    projected by ``K`` (``sub``^3 points per voxel, then a 3x3 closing).  No rotation is
    used: a view grid turned otherwise than the camera misses the mask."""
    import cv2

    n = view_vox.shape[0]
    off = (np.stack(np.meshgrid(*[np.arange(sub)] * 3, indexing="ij"), -1).reshape(-1, 3) + 0.5) / sub
    b = ((np.argwhere(view_vox)[:, None, :] + off[None]).reshape(-1, 3) - n / 2) / n
    cam = b @ VIEW_TO_CV.T + np.asarray(E)[:3, 3]
    uv = cam @ np.asarray(K).T
    uv = uv[:, :2] / uv[:, 2:3]
    u, v = np.floor(uv[:, 0] + 0.5).astype(int), np.floor(uv[:, 1] + 0.5).astype(int)
    ok = (u >= 0) & (u < size) & (v >= 0) & (v < size) & (cam[:, 2] > 0)
    sil = np.zeros((size, size), np.uint8)
    sil[v[ok], u[ok]] = 1
    return cv2.morphologyEx(sil, cv2.MORPH_CLOSE, np.ones((3, 3), np.uint8)) > 0


def _iou(a: np.ndarray, b: np.ndarray) -> float:
    return float((a & b).sum() / max((a | b).sum(), 1))


# ----------------------------------------------------------------- configs and cameras (no rendering)
def test_styles_and_config_defaults():
    from img2prog.render.dataset import RenderSetConfig

    assert set(STYLES) == {"flat", "photo"} and get_style("photo") is PHOTO and FLAT.focal_mm is None
    flat = RenderSetConfig(("chair",), 1)
    assert flat.size == 128 and "style" not in flat.to_dict() and "pix3d" not in flat.to_dict()
    photo = RenderSetConfig(("chair",), 1, style="photo")
    assert photo.size == 256 and photo.to_dict()["style"] == "photo"
    assert RenderSetConfig(("chair",), 1, size=64, style="photo").size == 64
    with pytest.raises(Img2ProgError, match="unknown style 'oil': expected one of flat, photo"):
        RenderSetConfig(("chair",), 1, style="oil")
    with pytest.raises(Img2ProgError, match="backgrounds: style 'photo' draws its own"):
        RenderSetConfig(("chair",), 1, backgrounds=("plain",), style="photo")


def test_photo_cameras_are_drawn_like_pix3d():
    n, size, diag = 3000, 256, 0.9
    centre = np.array([0.01, -0.02, 0.03])
    rng = np.random.default_rng(11)
    focal, elev, roll, roll_pose, cut, off = [], [], [], [], [], []
    for _ in range(n):
        cam, info = sample_photo_camera(rng, PHOTO, size=size, diagonal=diag, target=centre)
        K, E, pose = cam.K(), cam.extrinsics(), cam.pose_gl()
        assert np.allclose(E[:3, :3] @ E[:3, :3].T, np.eye(3)) and np.allclose(np.linalg.inv(pose), np.diag(
            [1, -1, -1, 1]) @ E)
        focal.append(K[0, 0] / size * 36.0)  # fx = W f / 36 mm: the 35 mm-equivalent focal length
        assert np.isclose(focal[-1], info["focal_mm"]) and np.isclose(focal_from_fov(cam.fov), info["focal_mm"])
        elev.append(cam.elevation)
        roll.append(cam.roll)
        # The roll read back from the pose: the camera's right axis leaves the horizontal plane.
        roll_pose.append(np.degrees(np.arcsin(pose[0, 0] / np.cos(np.radians(cam.elevation)))))
        cut.append(info["cut"])
        uv, z = project([centre], K, E)
        assert z[0] > 0.5 * diag  # the camera stays outside the shape's bounding sphere
        off.append(np.linalg.norm(uv[0] - (size - 1) / 2) / (size / 2))
        d = cam.to_dict()
        assert np.allclose(d["K"], K) and np.allclose(d["extrinsics_cv"], E) and d.get("roll_deg", 0.0) == cam.roll
    focal, elev, roll, cut, off = map(np.asarray, (focal, elev, roll, cut, off))
    assert 25.0 <= focal.min() < 26.0 and 69.0 < focal.max() <= 70.0
    assert -5.0 <= elev.min() < -4.5 and 44.5 < elev.max() <= 45.0
    assert -10.0 <= roll.min() < -9.8 and 9.8 < roll.max() <= 10.0 and abs(roll.mean()) < 0.5
    assert np.allclose(roll_pose, roll, atol=1e-6)
    assert 0.07 < cut.mean() < 0.13  # 1 view in 10 (binomial sd 0.0055)
    # Cut views move the object 0.4-0.75 of the half frame off the centre (+ the small
    # look-at jitter); the others keep it near the centre.
    assert np.all(off[~cut] < 0.15) and np.all((off[cut] > 0.3) & (off[cut] < 0.85))
    # Exactly 11 draws a camera; the same stream gives the same camera.
    a, b = np.random.default_rng(5), np.random.default_rng(5)
    cam_a, _ = sample_photo_camera(a, PHOTO, size=size)
    b.uniform(size=8), b.normal(size=3)
    assert a.uniform() == b.uniform()
    assert sample_photo_camera(np.random.default_rng(5), PHOTO, size=size)[0] == cam_a


# ----------------------------------------------------------------- rendering
needs_pyrender = pytest.mark.skipif(importlib.util.find_spec("pyrender") is None, reason="pyrender is not installed")


@needs_pyrender
def test_view_voxels_match_the_mask_under_roll():
    from img2prog.data.sampling import sample_at
    from img2prog.dsl.text import parse_program
    from img2prog.executor.symbolic import execute, unroll
    from img2prog.render.scene import ShapeRenderer, shape_parts

    size = 64
    shapes = [parse_program("Draw(Top, Rectangle, P=(-6, -2, 0), G=(4, 12, 6))\n"), sample_at("chair", 1, seed=0)[0]]
    r = ShapeRenderer(size)
    try:
        for program in shapes:
            r.set_shape(shape_parts(unroll(program)))
            canonical = execute([program])[0].cpu().numpy().astype(bool)
            lo, hi = r.bounds
            for az, el, roll in ((30.0, 20.0, 10.0), (200.0, -5.0, -10.0), (110.0, 40.0, 10.0)):
                cam = Camera(az, el, 2.2 * float(np.linalg.norm(hi - lo)), tuple(0.5 * (lo + hi)), 40.0, size,
                             size, roll)
                _, depth, _ = r.render(cam)
                mask = depth > 0
                R, E = view_rotation(cam), cam.extrinsics()
                assert np.allclose(E[:3, :3], VIEW_TO_CV @ R)  # the view frame is the camera's frame
                sil = _silhouette(rotate_voxels(canonical, R), cam.K(), E, size)
                level = Camera(az, el, cam.distance, cam.target, 40.0, size, size)  # the same, unrolled
                wrong = _silhouette(rotate_voxels(canonical, view_rotation(level)), cam.K(), E, size)
                assert _iou(sil, mask) > 0.8, (az, el, roll, _iou(sil, mask))
                assert _iou(sil, mask) > _iou(wrong, mask) + 0.04
    finally:
        r.close()


@pytest.fixture(scope="module")
def photo_set(tmp_path_factory):
    from img2prog.render.dataset import RenderSetConfig, write_render_set

    root = tmp_path_factory.mktemp("photo")
    cfg = RenderSetConfig(("chair", "table"), 1, views=3, size=SIZE, seed=4, style="photo")
    assert write_render_set(root, cfg, progress=False)["rendered"] == 6
    return root, cfg


@needs_pyrender
def test_photo_set_maps_and_meta(photo_set):
    import cv2

    from img2prog.data.rendered import load_sample
    from img2prog.render.dataset import read_index

    root, _ = photo_set
    info = json.loads((root / "dataset.json").read_text())
    assert info["config"]["style"] == "photo" and info["style"]["focal_mm"] == [25.0, 70.0]
    for e in read_index(root):
        s = load_sample(root, e)
        assert s["rgb"].shape == (SIZE, SIZE, 3) and np.array_equal(s["depth"] > 0, s["mask"])
        assert cv2.imread(str(root / e["rgb"])).std() > 5  # a picture, not a flat colour
        cam = s["camera"]
        meta = json.loads((root / e["meta"]).read_text())
        view = meta["views"][e["view"]]
        assert 25 <= view["camera_draw"]["focal_mm"] <= 70 and -5 <= cam["elevation_deg"] <= 45
        assert abs(cam.get("roll_deg", 0.0)) <= 10 and view["background"]["kind"] == "photo"
        assert 1 <= len(view["lighting"]["point"]) <= 3 and view["lighting"]["directional"] == []
        assert all("texture" in m for m in meta["materials"]["parts"].values())
        assert np.allclose(s["extrinsics"][:3, :3], VIEW_TO_CV @ np.asarray(cam["view_rotation"]))
        sil = _silhouette(s["view_voxels"], s["K"], s["extrinsics"], SIZE)
        assert _iou(sil, s["mask"]) > 0.6, e["id"]


@needs_pyrender
def test_photo_style_is_deterministic_and_resumes(photo_set, tmp_path):
    from img2prog.render.dataset import write_render_set

    root, cfg = photo_set
    again = tmp_path / "again"
    write_render_set(again, cfg, progress=False)
    assert _files(again) == _files(root)
    # A run killed mid-program: its meta.json (written last) and a map missing, a temporary file left.
    (again / "table/000000/meta.json").unlink()
    (again / "table/000000/v01_rgb.png").unlink()
    (again / "table/000000/.v01_rgb.png.x.tmp.png").write_bytes(b"half")
    (again / "index.jsonl").unlink()
    res = write_render_set(again, cfg, progress=False)
    assert res["rendered"] == 3 and res["skipped"] == 3
    assert _files(again) == _files(root)


# ----------------------------------------------------------------- Pix3D
def test_pix3d_test_half_is_never_rendered(pix3d_root, tmp_path):
    from img2prog.render.dataset import RenderSetConfig
    from img2prog.render.pix3d import check_train_models, load_split, pix3d_shape, select_models

    train, test = load_split(pix3d_root)
    assert len(test) == 76 and not set(train) & set(test)
    for name in test:
        with pytest.raises(InputError, match="is in the test half of split.json"):
            check_train_models(pix3d_root, [name])
        with pytest.raises(InputError, match="test half"):
            pix3d_shape(pix3d_root, name)
    with pytest.raises(InputError, match="test half"):
        RenderSetConfig(("chair",), 1, pix3d=str(pix3d_root), pix3d_models=(test[0],))
    with pytest.raises(InputError, match="in neither half"):
        check_train_models(pix3d_root, ["chair/NO_SUCH_MODEL"])
    picked = select_models(pix3d_root, ("table", "chair", "bed", "bench", "sofa", "cabinet"), 10 ** 6)
    names = [n for v in picked.values() for n in v]
    assert set(names) <= set(train) and not set(names) & set(test)
    assert len(names) == sum(n.split("/")[0] not in ("misc", "tool") for n in train) and picked["bench"] == ()
    chair = next(n for n in test if n.startswith("chair/"))
    r = subprocess.run([sys.executable, "-m", "img2prog.cli.main", "render-dataset", "--pix3d", str(pix3d_root),
                        "--pix3d-models", chair, "--out", str(tmp_path / "s"), "--quiet"],
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 2 and len(r.stderr.strip().splitlines()) == 1 and "test half" in r.stderr
    assert not (tmp_path / "s").exists()


@needs_pyrender
def test_pix3d_set_holds_only_train_models(pix3d_root, tmp_path):
    from img2prog.data.rendered import RenderedDataset, load_sample
    from img2prog.io.voxels import load_shape
    from img2prog.render.camera import unproject, world_to_voxel
    from img2prog.render.dataset import RenderSetConfig, read_index, write_render_set
    from img2prog.render.pix3d import load_split

    train, test = load_split(pix3d_root)
    cfg = RenderSetConfig(("chair", "table"), 1, views=1, size=SIZE, seed=0, style="photo", pix3d=str(pix3d_root))
    write_render_set(tmp_path, cfg, progress=False)
    info = json.loads((tmp_path / "dataset.json").read_text())
    assert info["pix3d"]["half"] == "train" and "CC BY 4.0" in info["pix3d"]["source"]
    entries = read_index(tmp_path)
    assert len(entries) == 2 and [e["category"] for e in entries] == ["chair", "table"]
    for e in entries:
        name = e["pix3d_model"]
        assert name in train and name not in test and "program" not in e
        s = load_sample(tmp_path, e)
        assert np.array_equal(s["voxels"], load_shape(pix3d_root / "model" / name / "voxel.mat"))
        # The mesh lies on its voxels: unprojected depth within 1.5 voxels of an occupied one.
        pts = world_to_voxel(unproject(s["depth"], s["K"], s["extrinsics"]))
        idx = np.clip(np.floor(pts).astype(int), 0, 31)
        near = np.zeros(len(pts), bool)
        for d in np.array(np.meshgrid(*[(-1, 0, 1)] * 3, indexing="ij")).reshape(3, -1).T:
            j = np.clip(idx + d, 0, 31)
            near |= s["voxels"][j[:, 0], j[:, 1], j[:, 2]]
        assert len(pts) > 50 and near.mean() > 0.98, name
    assert not list(tmp_path.glob("*/*/program.prog"))
    ds = RenderedDataset(tmp_path)
    assert ds[0]["voxels"].shape == (1, 32, 32, 32)
    with pytest.raises(InputError, match="has no program"):
        ds.program(0)


@needs_pyrender
def test_pix3d_test_half_renders_only_to_be_evaluated_on(pix3d_root, tmp_path):
    """--pix3d-half test renders test-half models (nothing else), and every trainer refuses the set."""
    from img2prog.cli.main import main
    from img2prog.render.dataset import RenderSetConfig, read_index, write_render_set
    from img2prog.render.pix3d import load_split

    train, test = load_split(pix3d_root)
    cfg = RenderSetConfig(("chair",), 1, views=1, size=SIZE, seed=0, style="photo", pix3d=str(pix3d_root),
                          pix3d_half="test")
    write_render_set(tmp_path / "s", cfg, progress=False)
    info = json.loads((tmp_path / "s" / "dataset.json").read_text())
    assert info["pix3d"]["half"] == "test" and info["config"]["pix3d_half"] == "test"
    (model,) = info["pix3d"]["models"]["chair"]
    assert model in test and model not in train and len(read_index(tmp_path / "s")) == 1
    for what in ("sketch", "voxel", "completion", "viewpoint"):
        assert main(["train", what, "--preset", "tiny", "--train-set", str(tmp_path / "s"), "--out",
                     str(tmp_path / what), "--quiet"]) == 2
        assert not (tmp_path / what).exists()
    with pytest.raises(InputError, match="test-half model"):
        RenderSetConfig(("chair",), 1, pix3d=str(pix3d_root), pix3d_models=(train[0],), pix3d_half="test")
