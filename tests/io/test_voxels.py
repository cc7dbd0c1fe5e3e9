"""Tests of img2prog.io.voxels.

Some tests read the Pix3D subset in shared/data/pix3d (Pix3D: Sun et al., CVPR 2018,
licensed CC BY 4.0); they are skipped when it is missing.
"""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from img2prog.core.errors import Img2ProgError, InputError, ShapeError
from img2prog.io import (
    downsample,
    load_pix3d_entries,
    load_shape,
    load_voxels,
    normalize_to_frame,
    save_binvox,
    save_voxels,
)

PIX3D = Path(__file__).resolve().parents[2] / ".." / "shared" / "data" / "pix3d"
needs_pix3d = pytest.mark.skipif(not (PIX3D / "pix3d.json").is_file(),
                                 reason="shared Pix3D subset not available")


def _random_grid(shape, seed=0):
    return np.random.default_rng(seed).random(shape) < 0.3


# --------------------------------------------------------------------------- binvox

@pytest.mark.parametrize("shape", [(8, 8, 8), (4, 5, 6)])
def test_binvox_round_trip(tmp_path, shape):
    vox = _random_grid(shape)
    save_binvox(tmp_path / "a.binvox", vox)
    back = load_voxels(tmp_path / "a.binvox")
    assert back.dtype == bool and back.shape == shape
    np.testing.assert_array_equal(back, vox)


def test_binvox_long_runs_split_at_255(tmp_path):
    vox = np.ones((8, 8, 8), bool)  # one run of 512 -> counts 255, 255, 2
    save_binvox(tmp_path / "full.binvox", vox)
    data = (tmp_path / "full.binvox").read_bytes()
    body = data[data.index(b"data\n") + 5:]
    assert list(body) == [1, 255, 1, 255, 1, 2]
    assert load_voxels(tmp_path / "full.binvox").all()


def test_binvox_axis_order_from_hand_built_file(tmp_path):
    # Stored order: flat index = x * 16 + z * 4 + y (y fastest).  Ones at x=z=0, y=0..3
    # (a vertical column in ShapeNet's y-up frame) and at x=1, z=2, y=3 (index 27).
    body = bytes([1, 4, 0, 23, 1, 1, 0, 36])
    path = tmp_path / "hand.binvox"
    path.write_bytes(b"#binvox 1\ndim 4 4 4\ntranslate 0 0 0\nscale 1\ndata\n" + body)
    vox = load_voxels(path)
    assert vox.sum() == 5
    assert vox[:, 0, 0].all()  # the y column is along a0 (up)
    assert vox[3, 2, 1]  # [a0, a1, a2] = [y, z, x]


def test_binvox_truncated_and_bad_header(tmp_path):
    good = tmp_path / "g.binvox"
    save_binvox(good, _random_grid((8, 8, 8)))
    data = good.read_bytes()
    cut = tmp_path / "cut.binvox"
    cut.write_bytes(data[:-3])
    with pytest.raises(InputError, match="cut.binvox"):
        load_voxels(cut)
    bad = tmp_path / "bad.binvox"
    bad.write_bytes(b"#binvox 2\ndim 2 2 2\ndata\n\x00\x08")
    with pytest.raises(InputError, match=r"bad\.binvox.*#binvox 1"):
        load_voxels(bad)
    nodata = tmp_path / "nodata.binvox"
    nodata.write_bytes(b"#binvox 1\ndim 2 2 2\n")
    with pytest.raises(InputError, match="nodata.binvox"):
        load_voxels(nodata)


# --------------------------------------------------------------------------- npz / npy

@pytest.mark.parametrize("ext", [".npz", ".npy", ".binvox"])
def test_save_load_round_trip(tmp_path, ext):
    vox = _random_grid((6, 7, 8), seed=1)
    path = tmp_path / f"v{ext}"
    save_voxels(path, vox)
    np.testing.assert_array_equal(load_voxels(path), vox)
    assert [p.name for p in tmp_path.iterdir()] == [path.name]  # no temp file left


def test_npz_key_and_missing_key(tmp_path):
    vox = _random_grid((4, 4, 4))
    np.savez(tmp_path / "k.npz", occ=vox.astype(np.uint8), other=np.zeros(3))
    np.testing.assert_array_equal(load_voxels(tmp_path / "k.npz", key="occ"), vox)
    with pytest.raises(InputError, match=r"k\.npz.*'voxels'.*\['occ', 'other'\]"):
        load_voxels(tmp_path / "k.npz")


def test_float_file_is_thresholded(tmp_path):
    np.save(tmp_path / "p.npy", np.array([0.2, 0.5, 0.9, 0.0]).reshape(1, 2, 2))
    assert load_voxels(tmp_path / "p.npy").ravel().tolist() == [False, True, True, False]


def test_bad_files_name_the_file(tmp_path):
    vox = _random_grid((8, 8, 8))
    save_voxels(tmp_path / "t.npz", vox)
    data = (tmp_path / "t.npz").read_bytes()
    (tmp_path / "trunc.npz").write_bytes(data[: len(data) // 2])
    with pytest.raises(InputError, match="trunc.npz"):
        load_voxels(tmp_path / "trunc.npz")
    np.save(tmp_path / "flat.npy", np.zeros((4, 4)))
    with pytest.raises(InputError, match=r"flat\.npy.*3-D.*\(4, 4\)"):
        load_voxels(tmp_path / "flat.npy")
    (tmp_path / "empty.npy").write_bytes(b"")
    with pytest.raises(InputError, match=r"empty\.npy.*empty file"):
        load_voxels(tmp_path / "empty.npy")
    (tmp_path / "shape.obj").write_text("v 0 0 0\n")
    with pytest.raises(InputError, match=r"shape\.obj.*'\.obj'"):
        load_voxels(tmp_path / "shape.obj")
    with pytest.raises(InputError, match="missing.npz"):
        load_voxels(tmp_path / "missing.npz")
    with pytest.raises(InputError, match=r"out\.txt"):
        save_voxels(tmp_path / "out.txt", vox)
    with pytest.raises(ShapeError):
        save_voxels(tmp_path / "out.npz", np.zeros((3, 3)))


# --------------------------------------------------------------------------- mat (Pix3D)

def test_mat_orientation_and_truncation(tmp_path):
    import scipy.io

    n = 8
    raw = np.zeros((n, n, n), np.uint8)  # Pix3D voxel frame (x, y, z), +z up
    raw[1, 2, 5] = 1
    scipy.io.savemat(tmp_path / "voxel.mat", {"voxel": raw})
    vox = load_voxels(tmp_path / "voxel.mat")
    # [a0, a1, a2] = [z, -y, x]: up, back (Pix3D chair backs sit toward -y), x.
    assert np.argwhere(vox).tolist() == [[5, n - 1 - 2, 1]]
    data = (tmp_path / "voxel.mat").read_bytes()
    (tmp_path / "cut.mat").write_bytes(data[: len(data) // 2])
    with pytest.raises(InputError, match="cut.mat"):
        load_voxels(tmp_path / "cut.mat")
    scipy.io.savemat(tmp_path / "other.mat", {"grid": raw})
    with pytest.raises(InputError, match=r"other\.mat.*'voxel'.*\['grid'\]"):
        load_voxels(tmp_path / "other.mat")


# --------------------------------------------------------------------------- resampling

def test_downsample_max_pool():
    vox = np.zeros((64, 64, 64), bool)
    vox[5, 40, 63] = True
    out = downsample(vox, 32)
    assert out.shape == (32, 32, 32) and out.dtype == bool
    assert np.argwhere(out).tolist() == [[2, 20, 31]]
    probs = np.zeros((4, 4, 4))
    probs[0, 0, 1] = 0.7
    assert downsample(probs, 2)[0, 0, 0] == pytest.approx(0.7)
    with pytest.raises(ShapeError, match="multiple of 32"):
        downsample(np.zeros((48, 48, 48), bool), 32)
    with pytest.raises(ShapeError):
        downsample(np.zeros((64, 64, 32), bool), 32)


def test_normalize_to_frame_box_centred_longest_24():
    vox = np.zeros((60, 80, 50), bool)
    vox[3:13, 30:70, 10:30] = True  # extents (10, 40, 20)
    out = normalize_to_frame(vox)
    idx = np.argwhere(out)
    ext = idx.max(0) - idx.min(0) + 1
    assert out.shape == (32, 32, 32)
    assert ext.tolist() == [6, 24, 12]
    assert idx.min(0).tolist() == [13, 4, 10]
    np.testing.assert_allclose((idx.min(0) + idx.max(0)) / 2, 15.5)  # grid centre
    assert out.sum() == 6 * 24 * 12  # a solid box stays solid


def test_normalize_to_frame_keeps_thin_legs_and_a0_up():
    vox = np.zeros((128, 128, 128), bool)
    legs = [(10, 10), (10, 100), (100, 10), (100, 100)]
    for a1, a2 in legs:
        vox[0:60, a1, a2] = True  # one-voxel legs
    vox[60:64, 10:101, 10:101] = True  # seat
    vox[64:120, 100, 10:101] = True  # one-voxel-thin back at high a1
    out = normalize_to_frame(vox)
    from scipy import ndimage

    bottom = out[np.argwhere(out)[:, 0].min()]
    assert ndimage.label(bottom)[1] == 4  # all four legs survive
    idx = np.argwhere(out)
    assert idx[:, 0].max() - idx[:, 0].min() + 1 == 24  # the tall side spans 24
    top = idx[idx[:, 0] > 20]
    assert top.size and top[:, 1].min() > 15.5  # the back stays high and toward +a1


def test_normalize_to_frame_errors():
    with pytest.raises(ShapeError, match="empty"):
        normalize_to_frame(np.zeros((8, 8, 8), bool))
    with pytest.raises(ShapeError):
        normalize_to_frame(np.zeros((8, 8), bool))
    with pytest.raises(Img2ProgError):
        normalize_to_frame(np.ones((4, 4, 4), bool), size=32, longest=30, margin=4)


def test_load_shape_policy(tmp_path):
    vox32 = np.zeros((32, 32, 32), bool)
    vox32[0:2, 0:2, 0:2] = True  # off-centre, but 32^3 files are taken as they are
    save_voxels(tmp_path / "a.npz", vox32)
    np.testing.assert_array_equal(load_shape(tmp_path / "a.npz"), vox32)
    vox64 = np.zeros((64, 64, 64), bool)
    vox64[0:8, 0:4, 0:2] = True
    save_voxels(tmp_path / "b.npy", vox64)
    out = load_shape(tmp_path / "b.npy")  # other sizes are normalised into the frame
    idx = np.argwhere(out)
    assert (idx.max(0) - idx.min(0) + 1).tolist() == [24, 12, 6]
    save_voxels(tmp_path / "e.binvox", np.zeros((16, 16, 16), bool))
    with pytest.raises(ShapeError, match="e.binvox"):
        load_shape(tmp_path / "e.binvox")


# --------------------------------------------------------------------------- real Pix3D

@needs_pix3d
@pytest.mark.parametrize("name", ["IKEA_HERMAN", "IKEA_STEFAN", "IKEA_URBAN", "SS_003", "SS_010"])
def test_pix3d_chair_back_toward_plus_a1_and_a0_up(name):
    path = PIX3D / "model" / "chair" / name / "voxel.mat"
    if not path.is_file():
        pytest.skip(f"{path} missing")
    vox = load_shape(path)
    assert vox.shape == (32, 32, 32)
    idx = np.argwhere(vox)
    lo, hi = idx.min(0), idx.max(0)
    assert (hi - lo + 1).max() == 24
    height = hi[0] - lo[0] + 1
    top = idx[idx[:, 0] >= hi[0] - height // 3 + 1]
    # The top third is the back: toward +a1, and thin in a1 (legs would span the depth).
    assert top[:, 1].mean() > 15.5 + 2
    assert np.ptp(top[:, 1]) + 1 < 0.6 * (hi[1] - lo[1] + 1)
    # a0 up: the seat (the fullest layer) is above the leg tips, in the lower 60 %.
    layers = vox.sum(axis=(1, 2))
    seat = int(np.argmax(layers))
    assert layers[lo[0]] < layers[seat] / 2
    assert seat - lo[0] < 0.6 * height


# --------------------------------------------------------------------------- pix3d.json

@needs_pix3d
def test_load_pix3d_entries_real_json():
    entries = load_pix3d_entries(PIX3D / "pix3d.json")
    assert len(entries) == 4
    bed = entries[0]
    assert bed.category == "bed" and bed.img.is_file() and bed.voxel.is_file()
    assert bed.rot_mat.shape == (3, 3) and bed.trans_mat.shape == (3,)
    np.testing.assert_allclose(bed.rot_mat @ bed.rot_mat.T, np.eye(3), atol=1e-6)
    assert isinstance(bed.focal_length, float) and bed.truncated is False
    chair = [e for e in entries if e.category == "chair"][0]  # the entry without pose
    assert chair.img_size == (200, 288) and chair.bbox == (17, 22, 181, 259)
    assert chair.rot_mat is None and chair.focal_length is None and chair.truncated is None
    assert chair.voxel.is_absolute()
    assert chair.voxel.samefile(PIX3D / "model/chair/IKEA_URBAN/voxel.mat")
    assert chair.mask.is_file()


def test_load_pix3d_entries_root_and_errors(tmp_path):
    entry = {"img": "img/a.png", "mask": "mask/a.png", "category": "chair",
             "model": "model/a.obj", "voxel": "model/a.mat", "img_size": [10, 20],
             "bbox": [1, 2, 3, 4]}
    good = tmp_path / "good.json"
    good.write_text(json.dumps([entry]))
    (e,) = load_pix3d_entries(good, root=tmp_path / "data")
    assert e.img == tmp_path / "data" / "img" / "a.png" and e.cam_position is None
    bad = tmp_path / "bad.json"
    bad.write_text('[\n  {"img": "a.png",\n   "mask" "b.png"}\n]\n')
    with pytest.raises(InputError, match=r"bad\.json:3:11: malformed json"):
        load_pix3d_entries(bad)
    missing = tmp_path / "missing.json"
    missing.write_text(json.dumps([{k: v for k, v in entry.items() if k != "voxel"}]))
    with pytest.raises(InputError, match=r"missing\.json: entry 0.*\['voxel'\]"):
        load_pix3d_entries(missing)
    wrong = tmp_path / "wrong.json"
    wrong.write_text(json.dumps([dict(entry, rot_mat=[1, 2, 3])]))
    with pytest.raises(InputError, match=r"wrong\.json: entry 0.*rot_mat"):
        load_pix3d_entries(wrong)
    notlist = tmp_path / "obj.json"
    notlist.write_text("{}")
    with pytest.raises(InputError, match=r"obj\.json.*list"):
        load_pix3d_entries(notlist)
