"""Tests of img2prog.metrics.shape (CD/EMD follow the Pix3D protocol; Pix3D: CC BY 4.0)."""
from __future__ import annotations

import numpy as np
import pytest
import torch

from img2prog.core.errors import Img2ProgError, ShapeError
from img2prog.metrics import (
    chamfer_distance,
    chamfer_points,
    emd,
    emd_points,
    iou,
    iou_batch,
    is_connected,
    is_stable,
    normalize_points,
    shape_metrics,
    surface_points,
)
from img2prog.metrics.shape import _inside_hull


def _box(lo, hi, size=16):
    g = np.zeros((size,) * 3, bool)
    g[lo[0]:hi[0], lo[1]:hi[1], lo[2]:hi[2]] = True
    return g


# --------------------------------------------------------------------------- IoU

def test_iou_half_overlapping_boxes_exact():
    a = _box((0, 0, 0), (4, 4, 4))
    b = _box((0, 0, 2), (4, 4, 6))  # overlap 32, union 96
    assert iou(a, b) == pytest.approx(1 / 3, abs=0)
    assert iou(b, a) == iou(a, b)
    assert iou(a, a) == 1.0


def test_iou_threshold_torch_and_empty():
    a = np.zeros((2, 2, 2))
    a[0, 0, 0], a[1, 1, 1] = 0.9, 0.4
    b = np.zeros((2, 2, 2))
    b[0, 0, 0], b[1, 1, 1] = 0.6, 0.6
    assert iou(a, b) == pytest.approx(0.5)
    assert iou(a, b, threshold=0.3) == pytest.approx(1.0)
    assert iou(torch.from_numpy(a), torch.from_numpy(b)) == pytest.approx(0.5)
    assert iou(np.zeros((3, 3, 3), bool), np.zeros((3, 3, 3), bool)) == 1.0
    with pytest.raises(ShapeError):
        iou(np.zeros((3, 3, 3)), np.zeros((3, 3, 4)))
    with pytest.raises(ShapeError):
        iou(np.zeros((3, 3)), np.zeros((3, 3)))


def test_iou_batch_matches_iou():
    rng = np.random.default_rng(0)
    a = rng.random((3, 6, 6, 6))
    b = rng.random((3, 6, 6, 6))
    a[2], b[2] = 0.0, 0.0  # both empty -> 1
    out = iou_batch(torch.from_numpy(a), torch.from_numpy(b))
    assert out.shape == (3,)
    want = [iou(a[i], b[i]) for i in range(3)]
    np.testing.assert_allclose(out.numpy(), want, rtol=1e-6)
    assert out[2].item() == 1.0
    with pytest.raises(ShapeError):
        iou_batch(torch.zeros(2, 4, 4, 4), torch.zeros(3, 4, 4, 4))


# --------------------------------------------------------------------------- points, CD, EMD

def test_surface_points_deterministic_and_on_surface():
    g = _box((2, 3, 4), (8, 9, 12))
    p1 = surface_points(g, n=256, seed=3)
    p2 = surface_points(g, n=256, seed=3)
    assert p1.shape == (256, 3) and p1.dtype == np.float64
    np.testing.assert_array_equal(p1, p2)
    # At level 0.5 the surface passes half-way between occupied and empty centres.
    np.testing.assert_allclose(p1.min(0), [1.5, 2.5, 3.5], atol=1e-6)
    np.testing.assert_allclose(p1.max(0), [7.5, 8.5, 11.5], atol=1e-6)
    with pytest.raises(ShapeError, match="empty"):
        surface_points(np.zeros((4, 4, 4), bool))


def test_normalize_points():
    pts = np.array([[0.0, 0, 0], [4, 2, 1], [2, 1, 0.5]])
    out = normalize_points(pts)
    np.testing.assert_allclose(out.max(0) + out.min(0), 0, atol=1e-12)
    assert np.ptp(out, axis=0).max() == pytest.approx(1.0)
    np.testing.assert_allclose(normalize_points(np.ones((2, 3))), 0)


def test_chamfer_identity_symmetry_translation():
    a = _box((2, 2, 2), (10, 6, 5))
    b = _box((1, 4, 2), (6, 12, 9))
    assert chamfer_distance(a, a, n=256) == 0.0
    cab, cba = chamfer_distance(a, b, n=256), chamfer_distance(b, a, n=256)
    assert cab > 0.05 and cab == pytest.approx(cba)
    shifted = np.roll(a, (3, 5, 4), axis=(0, 1, 2))  # normalisation removes translation
    assert chamfer_distance(a, shifted, n=256) == pytest.approx(0.0, abs=1e-9)


def test_emd_identity_and_bounds():
    a = _box((2, 2, 2), (10, 6, 5))
    b = _box((1, 4, 2), (6, 12, 9))
    assert emd(a, a, n=256) == 0.0
    e, c = emd(a, b, n=256), chamfer_distance(a, b, n=256)
    # Matched distances are >= nearest-neighbour ones, so EMD >= each half of CD.
    assert e >= c / 2 - 1e-12
    assert e == pytest.approx(emd(b, a, n=256))
    with pytest.raises(ShapeError):
        emd_points(np.zeros((4, 3)), np.zeros((5, 3)))


def test_point_metrics_known_values():
    pa = np.array([[0.0, 0, 0], [1, 0, 0]])
    pb = np.array([[0.0, 1, 0], [1, 1, 0]])
    assert chamfer_points(pa, pb) == pytest.approx(2.0)
    assert emd_points(pa, pb) == pytest.approx(1.0)
    assert emd_points(pa, pa[::-1]) == 0.0


def test_empty_grids_raise_in_cd_emd():
    a = _box((2, 2, 2), (6, 6, 6))
    empty = np.zeros_like(a)
    with pytest.raises(ShapeError, match="b:.*empty"):
        chamfer_distance(a, empty)
    with pytest.raises(ShapeError, match="a:.*empty"):
        emd(empty, a)
    with pytest.raises(ShapeError):
        shape_metrics(a, empty)


# --------------------------------------------------------------------------- stability

def _table():
    g = np.zeros((12, 12, 12), bool)
    for a1, a2 in [(1, 1), (1, 10), (10, 1), (10, 10)]:
        g[0:8, a1, a2] = True
    g[8:10, 1:11, 1:11] = True
    return g


def test_stable_table_and_column():
    assert is_stable(_table())
    col = np.zeros((8, 8, 8), bool)
    col[:, 3, 3] = True  # one voxel of footprint: its 4 corners give area
    assert is_stable(col)
    assert not is_stable(np.zeros((4, 4, 4), bool))


def test_unstable_overhang_and_one_leg_table():
    ell = np.zeros((12, 12, 12), bool)
    ell[0:10, 1, 5] = True  # thin post
    ell[9:11, 1:12, 3:8] = True  # heavy arm overhanging toward +a1
    assert not is_stable(ell)
    lean = _table()
    lean[0:8, 10, :] = False  # remove both +a1 legs ...
    lean[0:8, :, 10] = False  # ... and the other +a2 leg: one leg at (1, 1)
    assert not is_stable(lean)


def test_inside_hull_degenerate_contacts():
    seg = np.array([[0.0, 0.0], [1.0, 1.0], [2.0, 2.0]])  # collinear
    assert _inside_hull(np.array([1.5, 1.5]), seg, 1e-6)
    assert not _inside_hull(np.array([1.5, 1.6]), seg, 1e-6)
    assert not _inside_hull(np.array([2.5, 2.5]), seg, 1e-6)
    pt = np.array([[1.0, 1.0], [1.0, 1.0]])
    assert _inside_hull(np.array([1.0, 1.0]), pt, 1e-6)
    assert not _inside_hull(np.array([1.0, 1.1]), pt, 1e-6)
    square = np.array([[0.0, 0], [0, 1], [1, 0], [1, 1]])
    assert _inside_hull(np.array([1.0, 0.5]), square, 1e-6)  # boundary counts


# --------------------------------------------------------------------------- connectivity

def test_connectivity():
    assert is_connected(_table())
    two = np.zeros((8, 8, 8), bool)
    two[0:2, 0:2, 0:2] = True
    two[5:7, 5:7, 5:7] = True
    assert not is_connected(two, connectivity=26)
    corner = np.zeros((4, 4, 4), bool)
    corner[0:2, 0:2, 0:2] = True
    corner[2:4, 2:4, 2:4] = True  # touch at one corner only
    assert not is_connected(corner)  # default 6
    assert not is_connected(corner, connectivity=18)
    assert is_connected(corner, connectivity=26)
    edge = np.zeros((4, 4, 4), bool)
    edge[0:2, 0:2, 0:2] = True
    edge[2:4, 2:4, 0:2] = True  # share an edge
    assert not is_connected(edge, connectivity=6)
    assert is_connected(edge, connectivity=18)
    assert not is_connected(np.zeros((3, 3, 3), bool))
    with pytest.raises(Img2ProgError):
        is_connected(corner, connectivity=8)


def test_shape_metrics_keys_describe_prediction():
    a = _table()
    b = a.copy()
    b[0:8, 1, 1] = False  # three legs: still connected ...
    b[11, 0, 0] = True  # ... until a floating voxel appears
    out = shape_metrics(a, b, n=256)
    assert set(out) == {"iou", "chamfer", "emd", "stable", "connected"}
    assert out["iou"] == pytest.approx(iou(a, b))
    assert out["chamfer"] > 0 and out["emd"] > 0
    assert out["stable"] is True and out["connected"] is False
    same = shape_metrics(a, a, n=128)
    assert same["iou"] == 1.0 and same["chamfer"] == 0.0 and same["emd"] == 0.0


def test_count_bits_counts_the_bits_of_packed_masks():
    import torch

    from img2prog.executor.symbolic import _pack
    from img2prog.metrics.shape import count_bits, count_true

    g = torch.Generator().manual_seed(1)
    for n in (32, 16, 12, 5):  # 5: rows of 25 bytes, not whole words
        m = torch.rand(9, n, n, n, generator=g) > 0.4
        m[0] = True  # every word -1: the popcount's shifts of negative words
        m[1] = False
        packed = _pack(m, torch.uint8)
        assert torch.equal(count_bits(packed), count_true(m))
        assert count_bits(packed)[0] == n ** 3 and count_bits(packed)[1] == 0
        if packed[0].numel() % 8 == 0:  # as int64 words, as the search packs them
            assert torch.equal(count_bits(packed.reshape(9, -1).view(torch.int64)), count_true(m))
        assert torch.equal(count_true(m), m.flatten(1).sum(1))


def test_count_true_and_iou_of_an_empty_batch():
    # the search scores the shapes a step picked, and a step may pick none
    import torch

    from img2prog.metrics.shape import count_true, iou_batch

    none = torch.zeros(0, 8, 8, 8, dtype=torch.bool)
    assert count_true(none).shape == (0,) and iou_batch(none, none).shape == (0,)


def test_same_grids_matches_a_voxel_by_voxel_compare():
    import torch

    from img2prog.metrics.shape import same_grids

    g = torch.Generator().manual_seed(2)
    for n in (32, 16, 5):  # 5^3 bytes: not whole words
        a = torch.rand(6, n, n, n, generator=g) > 0.5
        b = a.clone()
        b[1, 0, 0, 0] ^= True
        b[4, n - 1, n - 1, n - 1] ^= True  # the last byte of a row
        slow = torch.tensor([bool((x == y).all()) for x, y in zip(a, b)])
        assert torch.equal(same_grids(a, b), slow) and slow.tolist() == [True, False, True, True, False, True]
        assert torch.equal(same_grids(a.float(), b.float()), slow)
    assert same_grids(torch.zeros(0, 4, 4, 4, dtype=torch.bool), torch.zeros(0, 4, 4, 4, dtype=torch.bool)).shape == (0,)
    from img2prog.core.errors import ShapeError

    with pytest.raises(ShapeError, match=r"expected equal shapes, got \(2, 4\) and \(2, 5\)"):
        same_grids(torch.zeros(2, 4, dtype=torch.bool), torch.zeros(2, 5, dtype=torch.bool))
