"""The image stage's networks and losses: shapes over batch sizes, value ranges, shape
errors, gradients (float64 gradcheck), loss known answers, the shipped-weights budget."""
import json
import math

import pytest
import torch
import torch.nn.functional as F

from img2prog.core.errors import ShapeError
from img2prog.losses.image import sketch_loss, voxel_loss
from img2prog.models.sketch import (SketchConfig, SketchEstimator, VoxelHead, VoxelHeadConfig, pool_to_grid,
                                    sketch_to_voxel_input)

SKETCH = SketchConfig(size=32, width=4, decoder=(8, 8, 4, 4, 4))
HEAD = VoxelHeadConfig(size=32, grid=16, width=4, latent=8, channels=(8, 8, 4, 4))


pytestmark = pytest.mark.usefixtures("one_thread")


def _params(m: torch.nn.Module) -> int:
    return sum(p.numel() for p in m.parameters())


# ---------------------------------------------------------------- shapes and ranges
@pytest.mark.parametrize("B", [1, 2, 3])
def test_sketch_estimator_shapes_and_ranges(B, device):
    # Train mode for B > 1 (batch statistics); eval mode for B = 1, whose 32px input
    # leaves a 1x1 map at stride 32, where batch norm cannot take batch statistics.
    model = SketchEstimator(SKETCH).to(device).train(B > 1)
    out = model(torch.rand(B, 3, 32, 32, device=device))
    assert set(out) == {"depth", "normal", "silhouette"}
    assert out["depth"].shape == (B, 1, 32, 32) and out["silhouette"].shape == (B, 1, 32, 32)
    assert out["normal"].shape == (B, 3, 32, 32)
    for v in out.values():
        assert v.dtype == torch.float32 and torch.isfinite(v).all()
    assert torch.allclose(out["normal"].norm(dim=1), torch.ones(B, 32, 32, device=device), atol=1e-4)
    # Under bf16 autocast (as trained and as run on CPUs) the outputs are still float32 and unit.
    with torch.autocast(device.type, dtype=torch.bfloat16):
        out = model.eval()(torch.rand(B, 3, 32, 32, device=device))
    assert all(v.dtype == torch.float32 for v in out.values())
    assert torch.allclose(out["normal"].norm(dim=1), torch.ones(B, 32, 32, device=device), atol=1e-3)


def test_sketch_estimator_batch_items_are_independent_in_eval_mode():
    model = SketchEstimator(SKETCH).eval()
    x = torch.rand(3, 3, 32, 32)
    with torch.no_grad():
        whole, one = model(x), model(x[1:2])
    for k in whole:
        assert torch.allclose(whole[k][1:2], one[k], atol=1e-5), k


@pytest.mark.parametrize("B", [1, 2, 3])
def test_voxel_head_shapes_and_ranges(B, device):
    head = VoxelHead(HEAD).to(device).train(B > 1)  # B = 1: as for the estimator
    x = sketch_to_voxel_input(torch.randn(B, 1, 32, 32, device=device), torch.randn(B, 3, 32, 32, device=device),
                              torch.rand(B, 1, 32, 32, device=device) > 0.5)
    assert x.shape == (B, 4, 32, 32)
    logits = head(x)
    assert logits.shape == (B, 16, 16, 16) and logits.dtype == torch.float32
    assert torch.isfinite(logits).all()
    assert VoxelHead(VoxelHeadConfig(size=64, grid=32, width=4, latent=8, channels=(8, 8, 4, 4))).eval()(
        torch.zeros(1, 4, 64, 64)).shape == (1, 32, 32, 32)


def test_a_fine_head_has_one_more_stage_and_pools_to_the_program_grid():
    fine = VoxelHeadConfig(size=32, grid=64, width=4, latent=8, channels=(8, 8, 4, 4, 4))
    head = VoxelHead(fine).eval()
    assert fine.base == 4 and HEAD.base == 2 and VoxelHeadConfig().base == 4
    assert sum(isinstance(m, torch.nn.ConvTranspose3d) for m in head.modules()) == 4
    with torch.no_grad():
        logits = head(torch.randn(2, 4, 32, 32))
    assert logits.shape == (2, 64, 64, 64)
    pooled = pool_to_grid(logits.sigmoid())
    assert pooled.shape == (2, 32, 32, 32)
    # max-pooling commutes with the sigmoid: logits or probabilities, the same grid
    assert torch.allclose(pool_to_grid(logits).sigmoid(), pooled)
    assert torch.equal(pooled, logits.sigmoid().view(2, 32, 2, 32, 2, 32, 2).amax((2, 4, 6)))
    assert pool_to_grid(logits, grid=64) is logits  # already at the grid
    occ = logits > 0
    assert torch.equal(pool_to_grid(occ, grid=16), (logits.view(2, 16, 4, 16, 4, 16, 4).amax((2, 4, 6)) > 0))


def test_the_default_head_is_the_shipped_one():
    """The generalised stages leave the 32^3 head's modules (and so its weights) as they were."""
    from img2prog.inference import shipped_weights
    from img2prog.training.checkpoint import load_checkpoint

    state = load_checkpoint(shipped_weights("voxel"), kind="voxel")["model"]
    mine = VoxelHead().state_dict()
    assert {k: tuple(v.shape) for k, v in mine.items()} == {k: tuple(v.shape) for k, v in state.items()}
    assert [k for k in mine if k.startswith("deconv.")][-2:] == ["deconv.3.weight", "deconv.3.bias"]


def test_pool_to_grid_errors():
    with pytest.raises(ShapeError, match=r"voxels: expected shape \(B, N, N, N\), got \(4, 4, 4\)"):
        pool_to_grid(torch.zeros(4, 4, 4))
    with pytest.raises(ShapeError, match="expected a side that is a multiple of 32, got 48"):
        pool_to_grid(torch.zeros(1, 48, 48, 48))


def test_sketch_to_voxel_input_zeroes_the_background():
    depth = torch.randn(2, 1, 8, 8)
    normal = torch.randn(2, 3, 8, 8)
    mask = torch.zeros(2, 1, 8, 8, dtype=torch.bool)
    mask[0, 0, 2:5, 3:7] = True
    x = sketch_to_voxel_input(depth, normal, mask)
    assert x.shape == (2, 4, 8, 8)
    assert torch.equal(x[:, :1][mask], depth[mask])
    assert torch.equal(x[:, 1:][mask.expand(-1, 3, -1, -1)], normal[mask.expand(-1, 3, -1, -1)])
    assert torch.all(x[~mask.expand(-1, 4, -1, -1)] == 0) and torch.all(x[1] == 0)
    # A float 0/1 mask gives the same result as the bool one.
    assert torch.equal(sketch_to_voxel_input(depth, normal, mask.float()), x)


# ---------------------------------------------------------------- errors
@pytest.mark.parametrize("shape, message", [
    ((2, 3, 64, 64), r"rgb: expected shape \(B, 3, 32, 32\), got \(2, 3, 64, 64\)"),
    ((2, 4, 32, 32), r"rgb: expected shape \(B, 3, 32, 32\), got \(2, 4, 32, 32\)"),
    ((3, 32, 32), r"rgb: expected shape \(B, 3, 32, 32\), got \(3, 32, 32\)"),
    ((1, 3, 32, 16), r"rgb: expected shape \(B, 3, 32, 32\), got \(1, 3, 32, 16\)"),
])
def test_sketch_estimator_shape_errors(shape, message):
    with pytest.raises(ShapeError, match=message):
        SketchEstimator(SKETCH)(torch.rand(shape))


@pytest.mark.parametrize("shape, message", [
    ((1, 3, 32, 32), r"sketch: expected shape \(B, 4, 32, 32\), got \(1, 3, 32, 32\)"),
    ((1, 4, 64, 64), r"sketch: expected shape \(B, 4, 32, 32\), got \(1, 4, 64, 64\)"),
])
def test_voxel_head_shape_errors(shape, message):
    with pytest.raises(ShapeError, match=message):
        VoxelHead(HEAD)(torch.zeros(shape))


def test_sketch_to_voxel_input_shape_errors():
    d, n, m = torch.zeros(2, 1, 8, 8), torch.zeros(2, 3, 8, 8), torch.ones(2, 1, 8, 8)
    with pytest.raises(ShapeError, match=r"depth: expected shape \(B, 1, S, S\), got \(2, 2, 8, 8\)"):
        sketch_to_voxel_input(torch.zeros(2, 2, 8, 8), n, m)
    with pytest.raises(ShapeError, match=r"normal: expected shape \(B, 3, S, S\), got \(2, 3, 8, 4\)"):
        sketch_to_voxel_input(d, torch.zeros(2, 3, 8, 4), m)
    with pytest.raises(ShapeError, match=r"mask: expected shape \(B, 1, S, S\), got \(2, 8, 8\)"):
        sketch_to_voxel_input(d, n, torch.ones(2, 8, 8))


def test_sketch_to_voxel_input_maps_of_different_sizes_are_a_shape_error():
    with pytest.raises(ShapeError, match="mask"):
        sketch_to_voxel_input(torch.zeros(1, 1, 8, 8), torch.zeros(1, 3, 8, 8), torch.ones(1, 1, 4, 4))


@pytest.mark.parametrize("make, message", [
    (lambda: SketchEstimator(SketchConfig(size=48, width=4, decoder=(8, 8, 4, 4, 4))), "multiple of 32, got 48"),
    (lambda: VoxelHead(VoxelHeadConfig(size=48, grid=16, width=4, latent=8)), "got 48, 16"),
    (lambda: VoxelHead(VoxelHeadConfig(size=32, grid=12, width=4, latent=8)), "grid % 8 == 0, got 32, 12"),
    (lambda: VoxelHead(VoxelHeadConfig(size=32, grid=40, width=4, latent=8, channels=(8, 8, 4, 4, 4))),
     "grid % 16 == 0, got 32, 40"),
    (lambda: VoxelHead(VoxelHeadConfig(size=32, grid=16, width=4, latent=8, channels=(8,))),
     "at least 2 widths, got 1"),
])
def test_bad_sizes_are_value_errors(make, message):
    with pytest.raises(ValueError, match=message):
        make()


# ---------------------------------------------------------------- gradients
def test_gradcheck_voxel_head():
    # Eval mode: batch norm uses its running statistics, so the head is a fixed function.
    # The head casts its output to float32 (for bf16 autocast); fast_mode keeps this to a
    # few forward passes, and the looser atol allows for that last cast.
    torch.manual_seed(0)
    head = VoxelHead(HEAD).double().eval()
    x = torch.randn(1, 4, 32, 32, dtype=torch.float64, requires_grad=True)
    assert torch.autograd.gradcheck(head, (x,), fast_mode=True, atol=1e-4, rtol=1e-3)


def test_gradcheck_sketch_to_voxel_input():
    depth = torch.randn(2, 1, 5, 5, dtype=torch.float64, requires_grad=True)
    normal = torch.randn(2, 3, 5, 5, dtype=torch.float64, requires_grad=True)
    mask = torch.rand(2, 1, 5, 5) > 0.4
    assert torch.autograd.gradcheck(lambda d, n: sketch_to_voxel_input(d, n, mask), (depth, normal))
    # and the gradient is zero exactly where the mask is off
    sketch_to_voxel_input(depth, normal, mask).sum().backward()
    assert torch.equal(depth.grad, mask.double()) and torch.equal(normal.grad, mask.double().expand(-1, 3, -1, -1))


def test_voxel_head_gradients_reach_every_parameter():
    head = VoxelHead(HEAD)
    voxel_loss(head(torch.randn(2, 4, 32, 32)), torch.rand(2, 16, 16, 16) > 0.5).backward()
    missing = [n for n, p in head.named_parameters() if p.grad is None or not torch.isfinite(p.grad).all()]
    assert not missing


# ---------------------------------------------------------------- losses
def _sketch_batch(B=2, S=8, seed=0):
    g = torch.Generator().manual_seed(seed)
    mask = torch.zeros(B, 1, S, S)
    mask[:, :, 2:6, 1:5] = 1
    depth = 0.3 * torch.randn(B, 1, S, S, generator=g) * mask
    normal = F.normalize(torch.randn(B, 3, S, S, generator=g), dim=1) * mask
    return {"depth": depth, "normal": normal, "mask": mask}


def test_sketch_loss_zero_for_a_perfect_prediction_and_blind_to_the_background():
    b = _sketch_batch()
    bg = b["mask"] == 0
    junk = torch.randn(2, 4, 8, 8) * 5  # anything at all off the mask
    pred = {"depth": torch.where(bg, junk[:, :1], b["depth"]),
            "normal": torch.where(bg, junk[:, 1:], b["normal"]),
            "silhouette": 30.0 * (2 * b["mask"] - 1)}  # logits +-30: BCE ~ 1e-13
    loss, parts = sketch_loss(pred, b)
    assert parts["depth"] == 0.0 and parts["normal"] == 0.0
    assert parts["silhouette"] < 1e-10 and float(loss) < 1e-10
    # Other background values: the depth and normal parts do not change at all.
    pred2 = dict(pred, depth=torch.where(bg, -junk[:, :1], b["depth"]), normal=torch.where(bg, 0 * junk[:, 1:], b["normal"]))
    assert sketch_loss(pred2, b)[1] == parts


def test_sketch_loss_known_values():
    b = _sketch_batch()
    pred = {"depth": b["depth"] + 0.1,  # 0.1 world units off everywhere: (10 x 0.1)^2 = 1
            "normal": b["normal"] + torch.tensor([0.5, 0.0, 0.0]).view(1, 3, 1, 1),  # channel mean 0.25 / 3
            "silhouette": torch.zeros(2, 1, 8, 8)}  # BCE log 2 on every pixel
    loss, parts = sketch_loss(pred, b)
    assert parts["depth"] == pytest.approx(1.0, rel=1e-5)
    assert parts["normal"] == pytest.approx(0.25 / 3, rel=1e-5)
    assert parts["silhouette"] == pytest.approx(math.log(2), rel=1e-6)
    assert float(loss) == pytest.approx(1.0 + 0.25 / 3 + math.log(2), rel=1e-5)
    w, _ = sketch_loss(pred, b, depth_weight=2.0, normal_weight=0.0, silhouette_weight=0.5)
    assert float(w) == pytest.approx(2.0 + 0.5 * math.log(2), rel=1e-5)
    # An empty mask: the masked parts are 0 (not NaN), the silhouette part still counts.
    empty = dict(b, mask=torch.zeros(2, 1, 8, 8))
    _, parts = sketch_loss(pred, empty)
    assert parts["depth"] == 0.0 and parts["normal"] == 0.0


def test_sketch_loss_checks_the_mask():
    b = _sketch_batch()
    pred = {"depth": b["depth"], "normal": b["normal"], "silhouette": torch.zeros(2, 1, 8, 8)}
    with pytest.raises(ShapeError, match=r"mask: expected shape \(B, 1, S, S\), got \(2, 8, 8\)"):
        sketch_loss(pred, dict(b, mask=b["mask"][:, 0]))


def test_voxel_loss_pos_weight_known_answer():
    # Two voxels: a batch of two 1^3 grids.  Occupied one at logit 2, empty one at logit -1.
    logits = torch.tensor([2.0, -1.0]).view(2, 1, 1, 1)
    target = torch.tensor([True, False]).view(2, 1, 1, 1)
    pos = math.log(1 + math.exp(-2.0))  # -log(sigmoid(2))
    neg = math.log(1 + math.exp(-1.0))  # -log(1 - sigmoid(-1))
    assert float(voxel_loss(logits, target, pos_weight=1.0)) == pytest.approx((pos + neg) / 2, rel=1e-6)
    assert float(voxel_loss(logits, target, pos_weight=3.0)) == pytest.approx((3 * pos + neg) / 2, rel=1e-6)
    assert float(voxel_loss(logits, target)) == pytest.approx((2 * pos + neg) / 2, rel=1e-6)  # default 2
    # Logits 0: log 2 each; weights (2, 1) -> 1.5 log 2; float targets act as the bool ones.
    assert float(voxel_loss(torch.zeros(2, 1, 1, 1), target.float())) == pytest.approx(1.5 * math.log(2), rel=1e-6)


def test_voxel_loss_checks_the_grid():
    with pytest.raises(ShapeError, match=r"logits: expected shape \(B, N, N, N\), got \(2, 4, 4, 2\)"):
        voxel_loss(torch.zeros(2, 4, 4, 2), torch.zeros(2, 4, 4, 2))
    with pytest.raises(ShapeError, match=r"weights: expected shape \(2, 4, 4, 4\) \(the logits'\), got \(2, 4, 4\)"):
        voxel_loss(torch.zeros(2, 4, 4, 4), torch.zeros(2, 4, 4, 4), weights=torch.ones(2, 4, 4))
    with pytest.raises(ShapeError, match=r"target: expected shape \(2, 4, 4, 4\) \(the logits'\), got \(2, 8, 8, 8\)"):
        voxel_loss(torch.zeros(2, 4, 4, 4), torch.zeros(2, 8, 8, 8))


def test_voxel_loss_weights_known_answer():
    logits = torch.tensor([2.0, -1.0]).view(2, 1, 1, 1)
    target = torch.tensor([True, False]).view(2, 1, 1, 1)
    pos, neg = math.log(1 + math.exp(-2.0)), math.log(1 + math.exp(-1.0))
    w = torch.tensor([3.0, 0.5]).view(2, 1, 1, 1)  # times the pos_weight's (2, 1)
    assert float(voxel_loss(logits, target, weights=w)) == pytest.approx((6 * pos + 0.5 * neg) / 2, rel=1e-6)
    assert float(voxel_loss(logits, target, weights=torch.ones(2, 1, 1, 1))) == float(voxel_loss(logits, target))


# ---------------------------------------------------------------- configs and budget
def test_configs_round_trip_through_json():
    for cfg in (SKETCH, HEAD, SketchConfig(), VoxelHeadConfig()):
        back = type(cfg).from_dict(json.loads(json.dumps(cfg.to_dict())))  # json makes the tuples lists
        assert back == cfg  # a list would not compare equal to the tuple


def test_default_configs_keep_the_shipped_weights_small():
    sketch, head = SketchEstimator(), VoxelHead()
    n_sketch, n_head = _params(sketch), _params(head)
    assert n_sketch + n_head < 12_000_000, (n_sketch, n_head)
    assert n_sketch > 1_000_000 and n_head > 1_000_000  # the defaults are real networks, not the tiny ones
    # The tiny test configs are tiny.
    assert _params(SketchEstimator(SKETCH)) < 100_000 and _params(VoxelHead(HEAD)) < 100_000


def test_narrow_encoders_run_in_the_default_memory_format():
    # channels_last 1x1 stride-2 convolutions of 2-4 channels crash oneDNN's backward on
    # some CPUs (C.CHANNELS_LAST_MIN_WIDTH); the shipped widths run channels_last
    from img2prog.core import constants as C

    assert VoxelHead(HEAD).encoder.stem[0].weight.is_contiguous()
    assert SketchEstimator(SKETCH).encoder.stem[0].weight.is_contiguous()
    wide = VoxelHeadConfig(size=32, grid=16, width=C.CHANNELS_LAST_MIN_WIDTH, latent=8, channels=(8, 8, 4, 4))
    assert VoxelHead(wide).encoder.stem[0].weight.is_contiguous(memory_format=torch.channels_last)
