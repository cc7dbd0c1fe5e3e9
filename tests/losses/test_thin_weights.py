"""Thin-part weights of the voxel BCE: the capped chessboard distance transform against
scipy's, legs against slabs, the empty band around thin parts, errors."""
import numpy as np
import pytest
import torch

from img2prog.core.errors import ShapeError
from img2prog.losses.image import chessboard_distance, thin_weights, voxel_loss

pytestmark = pytest.mark.usefixtures("one_thread")


def _scipy_chessboard(occ: np.ndarray, cap: int) -> np.ndarray:
    from scipy import ndimage

    padded = np.pad(occ, 1)  # outside the grid is empty
    return np.clip(ndimage.distance_transform_cdt(padded, metric="chessboard")[1:-1, 1:-1, 1:-1], 0, cap)


@pytest.mark.parametrize("cap", [1, 2, 4])
def test_chessboard_distance_is_scipys_capped(cap):
    g = torch.Generator().manual_seed(1)
    occ = torch.rand(3, 12, 12, 12, generator=g) < 0.85
    occ[1] = True  # the whole grid: the border counts as empty
    occ[1, 5:7] = False
    occ[2] = False
    occ[2, 0:9, 1:10, 2:11] = True  # a block on the grid's floor
    d = chessboard_distance(occ, cap=cap)
    assert d.dtype == torch.uint8 and d.shape == occ.shape
    for k in range(3):
        assert np.array_equal(d[k].numpy(), _scipy_chessboard(occ[k].numpy(), cap)), k


def _chair_like(n=16):
    """A slab 6 voxels thick on three legs: 1x1, 2x2 and 3x3 voxels across."""
    g = torch.zeros(1, n, n, n)
    g[0, 8:14, 1:15, 1:15] = 1
    g[0, 0:8, 2, 2] = 1
    g[0, 0:8, 11:13, 3:5] = 1
    g[0, 0:8, 3:6, 10:13] = 1
    return g


def test_a_leg_weighs_more_per_voxel_than_a_slab():
    g = _chair_like()
    w = thin_weights(g, alpha=4.0)
    assert w.shape == g.shape and w.dtype == torch.float32
    leg1, leg2, leg3 = w[0, 2, 2, 2], w[0, 2, 11:13, 3:5], w[0, 2, 3:6, 10:13]
    interior = w[0, 10:12, 5:11, 5:11]
    assert float(leg1) == 5.0 and (leg2 == 5.0).all()  # thickness 1: 1 + alpha
    assert float(leg3.min()) == pytest.approx(1 + 4 / 3)  # the 3x3 leg: thickness 3
    assert float(interior.max()) == pytest.approx(1 + 4 / 5) and (interior < leg2.min()).all()
    # the legs' voxels weigh more per voxel than the slab's, on average
    legs = w[0, 1:7][g[0, 1:7] > 0].mean()
    slab = w[0, 8:14][g[0, 8:14] > 0].mean()
    assert legs > 1.5 * slab
    # empty voxels next to a thin leg weigh 1 + empty_share * alpha; far ones 1
    assert float(w[0, 2, 3, 3]) == pytest.approx(1 + 0.5 * 4.0) and float(w[0, 2, 8, 8]) == 1.0
    assert float(thin_weights(g, alpha=4.0, band=0)[0, 2, 3, 3]) == 1.0
    assert torch.equal(thin_weights(g, alpha=0.0), torch.ones_like(g))


def test_thin_weights_are_per_sample_and_keep_the_dtype():
    g = torch.cat([_chair_like(), torch.zeros(1, 16, 16, 16)]).double()
    w = thin_weights(g)
    assert w.dtype == torch.float64 and torch.equal(w[1], torch.ones(16, 16, 16, dtype=torch.float64))
    assert torch.equal(w[:1], thin_weights(g[:1]))
    assert torch.allclose(thin_weights(g > 0.5), w.float())  # bool targets: float32 weights


def test_thin_weights_raise_the_loss_of_a_missing_leg_more_than_of_a_missing_slab_corner():
    g = _chair_like()
    confident = 20 * (2 * g - 1)  # the truth, at logits +-20
    no_leg, no_corner = confident.clone(), confident.clone()
    no_leg[0, 0:8, 11:13, 3:5] = -20  # 32 voxels of leg gone
    no_corner[0, 10:14, 1:3, 1:5] = -20  # 32 voxels of slab corner gone
    plain = [float(voxel_loss(x, g)) for x in (no_leg, no_corner)]
    thin = [float(voxel_loss(x, g, weights=thin_weights(g))) for x in (no_leg, no_corner)]
    assert plain[0] == pytest.approx(plain[1], rel=1e-6)
    assert thin[0] > 1.3 * thin[1]


def test_thin_weights_errors():
    with pytest.raises(ShapeError, match=r"target: expected shape \(B, N, N, N\), got \(4, 4, 4\)"):
        thin_weights(torch.zeros(4, 4, 4))
    with pytest.raises(ValueError, match="expected alpha >= 0, 1 <= cap <= 100, band >= 0, got -1.0, 4, 1"):
        thin_weights(torch.zeros(1, 4, 4, 4), alpha=-1.0)
