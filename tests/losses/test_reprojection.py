"""Projection consistency of voxels with a render's silhouette and depth: a known
answer through a synthetic camera, float64 gradients, and on a rendered set the true
voxels reprojected through each view's stored camera against its mask."""
import pytest
import torch

from img2prog.core.errors import ShapeError
from img2prog.losses.reprojection import project_occupancy, reprojection_loss
from img2prog.render.camera import Camera

pytestmark = pytest.mark.usefixtures("one_thread")


def _camera(size, *, az=0.0, el=0.0, dist=2.5, dtype=torch.float32):
    cam = Camera(az, el, dist, width=size, height=size)
    K = torch.tensor(cam.K(), dtype=dtype)[None]  # noqa: N806
    return K, torch.tensor(cam.extrinsics(), dtype=dtype)[None]


# ---------------------------------------------------------------- known answers
def test_a_full_grid_seen_face_on_is_a_square_at_the_front_faces_depth():
    S, N, d = 33, 16, 2.5  # noqa: N806
    K, E = _camera(S, dist=d)  # noqa: N806
    out = project_occupancy(torch.ones(1, N, N, N), K, E, size=S)
    assert set(out) == {"silhouette", "log_empty", "depth"} and out["silhouette"].shape == (1, S, S)
    f, c = float(K[0, 0, 0]), (S - 1) / 2
    half = f * 0.5 / (d - 0.5)  # the front face's half side in pixels
    u = torch.arange(S) - c
    inside = (u.abs()[:, None] < half - 0.7) & (u.abs()[None] < half - 0.7)
    outside = (u.abs()[:, None] > half + 0.7) | (u.abs()[None] > half + 0.7)
    sil, depth = out["silhouette"][0], out["depth"][0]
    assert (sil[inside] > 0.99).all() and (sil[outside] < 1e-6).all()
    assert torch.allclose(depth[S // 2, S // 2], torch.tensor(d - 0.5), atol=1.0 / N)  # the front face
    # a ray that hits nothing ends at the cube's far bound: camera z of its back face
    assert torch.allclose(depth[0, 0], torch.tensor(d + 0.5), atol=1e-5)
    assert torch.allclose(out["silhouette"], -torch.expm1(out["log_empty"]))


def test_an_empty_grid_is_silent_and_a_voxel_shows_where_the_camera_puts_it():
    S, N = 32, 8  # noqa: N806
    K, E = _camera(S, az=30.0, el=20.0)  # noqa: N806
    assert float(project_occupancy(torch.zeros(1, N, N, N), K, E, size=S)["silhouette"].max()) == 0.0
    from img2prog.render.camera import project, voxel_to_world

    prob = torch.zeros(1, N, N, N)
    prob[0, 5, 2, 6] = 1.0
    sil = project_occupancy(prob, K, E, size=S, samples=64)["silhouette"][0]
    (u, v), = project(voxel_to_world([[5.5, 2.5, 6.5]], N), K[0].numpy(), E[0].numpy())[0]
    peak = divmod(int(sil.argmax()), S)
    assert abs(peak[0] - v) <= 1 and abs(peak[1] - u) <= 1


def test_gradcheck_float64():
    torch.manual_seed(0)
    N, S = 4, 6  # noqa: N806
    K, E = _camera(S, az=25.0, el=15.0, dtype=torch.float64)  # noqa: N806
    prob = (0.1 + 0.8 * torch.rand(1, N, N, N, dtype=torch.float64)).requires_grad_()
    assert torch.autograd.gradcheck(lambda p: tuple(project_occupancy(p, K, E, size=S, samples=7)[k]
                                                    for k in ("silhouette", "depth")), (prob,))
    mask = torch.zeros(1, 1, 12, 12, dtype=torch.float64)
    mask[..., 3:9, 4:9] = 1
    batch = {"K": _camera(12, az=25.0, el=15.0, dtype=torch.float64)[0], "extrinsics": E, "mask": mask,
             "depth": 0.1 * torch.randn(1, 1, 12, 12, dtype=torch.float64) * mask}
    assert torch.autograd.gradcheck(lambda p: reprojection_loss(p, batch, size=S, samples=7)[0], (prob,))


def test_shape_errors_say_what_was_expected():
    K, E = _camera(8)  # noqa: N806
    with pytest.raises(ShapeError, match=r"prob: expected shape \(B, N, N, N\), got \(4, 4, 4\)"):
        project_occupancy(torch.zeros(4, 4, 4), K, E, size=8)
    with pytest.raises(ShapeError, match=r"K: expected shape \(B, 3, 3\), got \(3, 3\)"):
        project_occupancy(torch.zeros(1, 4, 4, 4), K[0], E, size=8)
    with pytest.raises(ShapeError, match="expected the same B, got 2, 1, 1"):
        project_occupancy(torch.zeros(2, 4, 4, 4), K, E, size=8)
    with pytest.raises(ShapeError, match="batch: expected key 'K'"):
        reprojection_loss(torch.zeros(1, 4, 4, 4), {"mask": torch.zeros(1, 1, 8, 8)})


# ---------------------------------------------------------------- on a rendered set
@pytest.fixture(scope="module")
def pack(rendered):
    pytest.importorskip("pyrender")
    from img2prog.data.image_batches import pack_rendered

    return pack_rendered(rendered, progress=False)


def _batch(pack, augment):
    from img2prog.data.image_batches import ImageAugment, image_batch

    g = torch.Generator().manual_seed(3)
    return image_batch(pack, torch.arange(len(pack["program"])), size=32,
                       augment=ImageAugment() if augment else None, generator=g)


@pytest.mark.parametrize("augment", [False, True])
def test_the_true_voxels_reprojected_match_the_mask(pack, augment):
    from img2prog.data.image_batches import crop_intrinsics

    b = _batch(pack, augment)
    B = len(b["mask"])  # noqa: N806
    half = torch.full((B,), 16.0)
    K = crop_intrinsics(b["K"], half, half, 2 * half, size=32)  # noqa: N806  (the batch is 32 px: the identity)
    assert torch.allclose(K, b["K"])
    sil = project_occupancy(b["voxels"], K, b["extrinsics"], size=32)["silhouette"] >= 0.5
    m = b["mask"][:, 0] > 0.5
    iou = (sil & m).flatten(1).sum(1) / (sil | m).flatten(1).sum(1)
    assert (iou > 0.7).all(), iou
    assert float(iou.mean()) > 0.8, iou


def test_wrong_voxels_cost_more_than_the_true_ones(pack):
    b = _batch(pack, True)
    v = b["voxels"]
    true, parts = reprojection_loss(v, b)
    assert set(parts) == {"reproject_silhouette", "reproject_depth"}
    for wrong in (torch.roll(v, 3, dims=2), torch.roll(v, -3, dims=3), torch.rot90(v, 1, dims=(2, 3)),
                  torch.flip(v, dims=(1,))):
        loss, more = reprojection_loss(wrong, b)
        assert float(loss) > 1.5 * float(true)
        assert more["reproject_silhouette"] > parts["reproject_silhouette"]
    # a 64^3 grid (the true one upsampled) costs about what the 32^3 one does
    up = v.repeat_interleave(2, 1).repeat_interleave(2, 2).repeat_interleave(2, 3)
    fine, _ = reprojection_loss(up, b, size=32)
    assert abs(float(fine) - float(true)) < 0.5 * float(true) + 0.05


def test_pixels_outside_the_picture_do_not_count(pack):
    b = _batch(pack, False)
    cut = dict(b, inside=torch.ones_like(b["mask"]))
    cut["inside"][..., :, :12] = 0  # the frame ends 12 px in
    other = dict(cut, mask=cut["mask"].clone())
    other["mask"][..., :, :12] = 1 - other["mask"][..., :, :12]  # any mask there
    v = b["voxels"]
    assert float(reprojection_loss(v, cut)[0]) == pytest.approx(float(reprojection_loss(v, other)[0]), rel=1e-6)
    changed = float(reprojection_loss(v, dict(b, mask=other["mask"]))[0])  # without inside, the change counts
    assert float(reprojection_loss(v, b)[0]) != pytest.approx(changed)
