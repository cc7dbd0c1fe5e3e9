"""Tests of img2prog.vis.voxels: the OpenCV voxel renderer and PNG writer."""
from __future__ import annotations

import numpy as np
import pytest

from img2prog.core.errors import InputError, ShapeError
from img2prog.vis import render_grid, render_voxels, save_png


def _ink(img: np.ndarray) -> np.ndarray:
    """(H, W) bool: pixels that are clearly coloured (the cubes, not floor/shadow/axes)."""
    rgb = img.astype(int)
    return (rgb.max(axis=2) - rgb.min(axis=2)) > 40


def _centroid(mask: np.ndarray) -> np.ndarray:
    ys, xs = np.nonzero(mask)
    assert len(xs), "nothing drawn"
    return np.array([xs.mean(), ys.mean()])


def _single(n: int, at: tuple[int, int, int], **kw) -> np.ndarray:
    v = np.zeros((n, n, n), bool)
    v[at] = True
    # Axes off: their coloured arrows would count as ink.
    return render_voxels(v, axes=False, **kw)


@pytest.mark.parametrize("n,size", [(16, 64), (32, 128), (64, 96)])
def test_render_shape_and_dtype(n, size):
    v = np.zeros((n, n, n), bool)
    v[: n // 2, n // 4: n // 2, n // 4: n // 2] = True
    img = render_voxels(v, size=size)
    assert img.shape == (size, size, 3) and img.dtype == np.uint8
    assert _ink(img).any()


def test_render_empty_grid_is_background_only():
    img = render_voxels(np.zeros((32, 32, 32), bool), size=96, axes=False)
    assert img.shape == (96, 96, 3)
    assert not _ink(img).any()
    assert (img.astype(int) >= 180).all()  # only the faint floor square on white


def test_render_float_grid_and_colors():
    rng = np.random.default_rng(0)
    probs = rng.random((16, 16, 16))
    assert _ink(render_voxels(probs, size=64)).any()
    colors = np.zeros((16, 16, 16, 3), np.uint8)
    colors[..., 0] = 220
    img = render_voxels(probs > 0.5, size=64, colors=colors, axes=False)
    red = (img[..., 0].astype(int) - img[..., 2]) > 60
    assert red.any()
    labels = (np.arange(16)[:, None, None] > 8) * np.ones((16, 16, 16), int)
    assert _ink(render_voxels(probs > 0.5, size=64, labels=labels)).any()


def test_render_rejects_bad_input():
    with pytest.raises(ShapeError):
        render_voxels(np.zeros((8, 8), bool))
    with pytest.raises(ShapeError):
        render_voxels(np.zeros((8, 8, 8), bool), colors=np.zeros((8, 8, 3), np.uint8))


def test_single_voxel_near_centre():
    img = _single(33, (16, 16, 16), size=128)
    c = _centroid(_ink(img))
    assert np.all(np.abs(c - 64) < 6)


def test_high_a0_is_drawn_higher():
    low = _centroid(_ink(_single(32, (2, 16, 16), size=128)))
    high = _centroid(_ink(_single(32, (29, 16, 16), size=128)))
    assert high[1] < low[1] - 30  # image y grows downward
    assert abs(high[0] - low[0]) < 2  # a0 is straight up on screen


def test_high_a1_is_drawn_behind():
    # The default camera stands on the -a1 side and above: +a1 (the back) is
    # farther away, so it lies higher and to the right on screen.
    front = _centroid(_ink(_single(32, (16, 2, 16), size=128)))
    back = _centroid(_ink(_single(32, (16, 29, 16), size=128)))
    assert back[1] < front[1] - 5
    assert back[0] > front[0] + 5


def test_near_cube_hides_far_cube():
    # A blue cube in front (-a1, -a2 side, camera side) of a red one at the same height.
    v = np.zeros((8, 8, 8), bool)
    colors = np.zeros((8, 8, 8, 3), np.uint8)
    v[3, 4, 4] = True
    colors[3, 4, 4] = (220, 30, 30)
    v[3, 3, 3] = True
    colors[3, 3, 3] = (30, 30, 220)
    img = render_voxels(v, colors=colors, size=128, axes=False, shadow=False, floor=False)
    rgb = img.astype(int)
    red = ((rgb[..., 0] - rgb[..., 2]) > 60).sum()
    blue = ((rgb[..., 2] - rgb[..., 0]) > 60).sum()
    assert blue > red > 0


def test_fit_shape_zooms_in():
    v = np.zeros((32, 32, 32), bool)
    v[0:4, 14:18, 14:18] = True
    grid = _ink(render_voxels(v, size=128, fit="grid", axes=False)).sum()
    shape = _ink(render_voxels(v, size=128, fit="shape", axes=False)).sum()
    assert shape > 4 * grid


def test_render_grid_tiles_images_and_voxels():
    v = np.zeros((16, 16, 16), bool)
    v[:8, 4:12, 4:12] = True
    img = render_voxels(v, size=64)
    out = render_grid([img, v, img], titles=["input", "prediction", ""], cols=2,
                      render_options={"size": 64})
    assert out.dtype == np.uint8 and out.ndim == 3 and out.shape[2] == 3
    assert out.shape[1] > 2 * 64 and out.shape[0] > 2 * 64
    with pytest.raises(ShapeError):
        render_grid([img], titles=["a", "b"])


def test_save_png_round_trip(tmp_path):
    import cv2

    img = np.zeros((10, 20, 3), np.uint8)
    img[..., 0] = 200  # red in RGB
    img[2:5, 3:9] = (10, 200, 30)
    path = save_png(tmp_path / "pic.png", img)
    back = cv2.cvtColor(cv2.imread(str(path), cv2.IMREAD_COLOR), cv2.COLOR_BGR2RGB)
    np.testing.assert_array_equal(back, img)
    assert [p.name for p in tmp_path.iterdir()] == ["pic.png"]  # no temp file left


def test_save_png_missing_folder(tmp_path):
    save_png(tmp_path / "new" / "pic.png", np.zeros((4, 4, 3), np.uint8))  # folders are made
    (tmp_path / "nope").write_text("a file, not a folder")
    with pytest.raises(InputError, match="nope"):
        save_png(tmp_path / "nope" / "pic.png", np.zeros((4, 4, 3), np.uint8))
    with pytest.raises(ShapeError):
        save_png(tmp_path / "x.png", np.zeros((4, 4, 3), np.float32))
