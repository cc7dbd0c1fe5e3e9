"""Photo evidence of candidate shapes: orthographic projection against a slow ray-marching
reference, the camera fit, the scores, shape errors."""
import json
import time

import numpy as np
import pytest
import torch

from img2prog.completion.evidence import (ViewCamera, combined_score, evidence_scores, fit_camera, project,
                                          silhouette_iou, view_rotations)
from img2prog.core.errors import InputError, ShapeError
from img2prog.render.camera import Camera, view_rotation


@pytest.fixture(autouse=True)
def _one_thread(one_thread):
    yield


def _table(n: int = 32, *, legs: bool = True) -> torch.Tensor:
    """A rectangular table (top 20 x 12, 2 thick, 4 legs 2 x 2): symmetric under a half
    turn about the up axis, not under a quarter turn.  Index [a0, a1, a2], a0 up."""
    v = torch.zeros(n, n, n, dtype=torch.bool)
    c = n // 2
    v[c + 2:c + 4, c - 10:c + 10, c - 6:c + 6] = True  # top
    if legs:
        for a1 in (c - 10, c + 8):
            for a2 in (c - 6, c + 4):
                v[c - 10:c + 2, a1:a1 + 2, a2:a2 + 2] = True
    return v


def _reference(vox: np.ndarray, cam: ViewCamera, step: float = 0.01) -> tuple[np.ndarray, np.ndarray]:
    """Silhouette and depth by marching a ray through each pixel centre (slow, obvious):
    view-frame q = (up, toward the camera, right), p = R^T q, voxel floor(p + N / 2)."""
    n, s = vox.shape[0], cam.size
    R = view_rotation(Camera(cam.azimuth, cam.elevation, 2.0))
    v, u = np.mgrid[0:s, 0:s].astype(np.float64)
    q0, q2 = -(v - cam.cv) / cam.scale, (u - cam.cu) / cam.scale
    sil = np.zeros((s, s), bool)
    depth = np.zeros((s, s))
    for t in np.arange(n, -n, -step):  # from the camera's side (q1 large) away from it
        p = np.stack([q0, np.full_like(q0, t), q2], -1) @ R + n / 2.0
        idx = np.floor(p).astype(np.int64)
        inb = np.all((idx >= 0) & (idx < n), -1)
        hit = np.zeros_like(sil)
        ii = idx[inb]
        hit[inb] = vox[ii[:, 0], ii[:, 1], ii[:, 2]]
        new = hit & ~sil
        depth[new] = -t / n
        sil |= new
    return sil, depth


# ---------------------------------------------------------------- projection
def test_view_rotations_match_the_render_cameras():
    az = torch.tensor([0.0, 37.0, 200.0, 90.0, 315.0])
    el = torch.tensor([0.0, 22.0, -5.0, 45.0, 10.0])
    R = view_rotations(az, el)
    for k in range(len(az)):
        assert np.allclose(R[k].numpy(), view_rotation(Camera(float(az[k]), float(el[k]), 2.0)), atol=1e-9)


def test_projection_matches_ray_marching():
    rng = np.random.default_rng(0)
    vox = _table(16).numpy()
    vox[rng.integers(0, 16, 12), rng.integers(0, 16, 12), rng.integers(0, 16, 12)] = True  # loose voxels
    # (offsets that put no footprint edge exactly on a pixel centre: there the reference
    # and the half-open edges may pick different sides)
    cams = [ViewCamera(0.0, 0.0, 2.5, 23.37, 23.61, 48), ViewCamera(33.0, 21.0, 2.2, 24.0, 22.3, 48),
            ViewCamera(250.0, -5.0, 1.7, 20.2, 26.0, 48), ViewCamera(135.0, 45.0, 3.1, 25.0, 25.0, 48),
            ViewCamera(300.0, 60.0, 1.2, 23.2, 23.5, 48)]
    out = project(torch.from_numpy(vox)[None].expand(len(cams), -1, -1, -1), cams, size=48)
    assert out["silhouette"].shape == (5, 48, 48) and out["silhouette"].dtype == torch.bool
    assert out["depth"].shape == (5, 48, 48) and out["depth"].dtype == torch.float32
    for k, cam in enumerate(cams):
        sil, depth = _reference(vox, cam)
        got = out["silhouette"][k].numpy()
        iou = (sil & got).sum() / (sil | got).sum()
        assert iou >= 0.97, (cam, iou)
        both = sil & got
        # the nearest voxel's centre less half a voxel, against the exact entry point
        assert np.abs(out["depth"][k].numpy()[both] - depth[both]).mean() < 0.6 / 16, cam
        assert (out["depth"][k][~out["silhouette"][k]] == 0).all()


@pytest.mark.parametrize("az, el, scale", [(0.0, 0.0, 2.0), (0.0, 0.0, 2.5), (90.0, 0.0, 1.0), (45.0, 0.0, 1.0),
                                           (30.0, 0.0, 1.0), (0.0, 30.0, 1.0)])
def test_axis_aligned_faces_tile_without_holes(az, el, scale):
    """Views where footprints only touch (edges on pixel centres, parallel or end-on
    generators): a box still projects to a full rectangle."""
    box = torch.zeros(1, 16, 16, 16, dtype=torch.bool)
    box[0, 4:12, 4:12, 4:12] = True
    sil = project(box, ViewCamera(az, el, scale, 23.0 + (scale == 2.0) * 0.5, 23.5 - (scale == 1.0) * 0.5, 48))
    sil = sil["silhouette"][0]
    r = sil.nonzero()
    assert int(sil.sum()) == int((r[:, 0].max() - r[:, 0].min() + 1) * (r[:, 1].max() - r[:, 1].min() + 1))


def test_projection_frames_and_float_input():
    """Up is up, camera right is right, nearer is smaller depth; float voxels threshold at 0.5."""
    n = 16
    v = torch.zeros(1, n, n, n)
    v[0, 12, 8, 8] = 1.0  # high
    v[0, 4, 8, 14] = 0.7  # low, on the +a2 side (the camera's right at azimuth 0)
    v[0, 4, 8, 2] = 0.4  # off
    cam = ViewCamera(0.0, 0.0, 2.0, 23.5, 23.5, 48)
    out = project(v, cam, size=48)
    rows, cols = out["silhouette"][0].nonzero().T
    assert rows.min() < 23.5 - 2 * 3 and cols.max() > 23.5 + 2 * 5  # up: small rows; right: large columns
    assert out["silhouette"][0].sum() == 2 * 4  # two 2 x 2 px squares, nothing of the 0.4 voxel
    near = torch.zeros(1, n, n, n, dtype=torch.bool)
    near[0, 8, 12, 8] = True  # +a1: toward the camera at azimuth 0
    far = torch.zeros_like(near)
    far[0, 8, 3, 8] = True
    dn = project(near, cam, size=48)["depth"]
    df = project(far, cam, size=48)["depth"]
    assert dn[dn != 0].max() < df[df != 0].min()


def test_projection_is_fast():
    torch.manual_seed(0)
    vox = torch.zeros(32, 32, 32, 32, dtype=torch.bool)
    for b in range(32):  # tables of varying size, as programs make them
        t = _table(32)
        vox[b] = torch.roll(t, shifts=(b % 3 - 1, b % 5 - 2), dims=(1, 2))
    cams = [ViewCamera(float(11 * b), float(b % 40), 3.5, 63.5, 63.5, 128) for b in range(32)]
    project(vox, cams, size=128)
    best = min(_timed(lambda: project(vox, cams, size=128)) for _ in range(3))
    assert best < 0.25, best  # ~0.02 s alone on one core; slack for a busy machine


def _timed(fn) -> float:
    t = time.perf_counter()
    fn()
    return time.perf_counter() - t


# ---------------------------------------------------------------- camera fit
@pytest.mark.parametrize("az, el", [(40.0, 20.0), (250.0, 8.0)])
def test_fit_camera_recovers_a_known_camera(az, el):
    shape = _table(32)
    true = ViewCamera(az, el, 2.6, 47.5, 46.0, 96)
    sil = project(shape[None], true)["silhouette"][0]
    cam, iou = fit_camera(shape.float(), sil)
    err = abs((cam.azimuth - az + 90.0) % 180.0 - 90.0)  # the table looks the same after a half turn
    assert err <= 15.0 and abs(cam.elevation - el) <= 10.0, (cam, true)
    assert iou > 0.9, iou
    check = silhouette_iou(project(shape[None], cam)["silhouette"], sil[None])
    assert abs(float(check) - iou) < 1e-6  # the IoU it returns is that of the camera it returns
    assert cam.size == 96 and abs(cam.scale / true.scale - 1) < 0.1


def test_fit_camera_with_candidates_and_weights():
    shape = _table(32)
    true = ViewCamera(100.0, 15.0, 2.6, 47.5, 47.5, 96)
    sil = project(shape[None], true)["silhouette"][0]
    cands = [0.0, 45.0, 90.0, 135.0, 180.0, 225.0, 270.0, 315.0]
    cam, iou = fit_camera(shape.float(), sil, azimuths=cands, weights=[0.01, 0.01, 0.9, 0.01, 0.01, 0.01, 0.03, 0.02])
    assert abs((cam.azimuth - 100.0 + 180.0) % 360.0 - 180.0) <= 15.0 and iou > 0.9, (cam, iou)
    with pytest.raises(ShapeError, match="weights: expected one per azimuth candidate"):
        fit_camera(shape.float(), sil, azimuths=cands, weights=[1.0])
    with pytest.raises(InputError, match="no"):
        fit_camera(torch.zeros(32, 32, 32), sil)
    with pytest.raises(InputError, match="foreground"):
        fit_camera(shape.float(), torch.zeros(96, 96, dtype=torch.bool))


# ---------------------------------------------------------------- scores
def test_evidence_ranks_the_true_shape_above_the_legless_one():
    true, legless = _table(32), _table(32, legs=False)
    cam = ViewCamera(30.0, 20.0, 3.0, 63.5, 60.0, 128)
    photo = project(true[None], cam)
    sil = photo["silhouette"][0]
    # the photo's relative depth: camera depth minus its mean over the silhouette
    depth = torch.where(sil, photo["depth"][0] - photo["depth"][0][sil].mean(), torch.zeros(()))
    cands = torch.stack([legless, true])
    s = evidence_scores(cands, cam, silhouette=sil, depth=depth, raw_prob=true.float())
    assert set(s) == {"silhouette_iou", "depth_error", "raw_iou", "raw_recall", "raw_violation"}
    assert s["raw_iou"][1] == 1.0 and s["raw_iou"][0] < 1.0
    assert all(v.shape == (2,) for v in s.values())
    assert s["silhouette_iou"][1] > 0.999 and s["silhouette_iou"][0] < 0.8
    assert s["raw_recall"][1] == 1.0 and s["raw_recall"][0] < 0.8
    assert s["depth_error"][1] < 1e-6 and torch.all(s["raw_violation"] == 0)
    score = combined_score(s)
    assert score.shape == (2,) and score[1] > score[0]
    # an implausible true shape loses its lead only by the plausibility weight
    from img2prog.core import constants as C

    marked = combined_score(s, plausible=torch.tensor([True, False]))
    assert torch.allclose(marked, score - torch.tensor([0.0, C.EVIDENCE_WEIGHTS["implausible"]]))
    only_sil = evidence_scores(cands, cam, silhouette=sil)
    assert set(only_sil) == {"silhouette_iou"} and combined_score(only_sil)[1] > combined_score(only_sil)[0]


def test_violation_punishes_visible_empty_space_not_hidden_space():
    n = 32
    box = torch.zeros(n, n, n, dtype=torch.bool)
    box[8:24, 8:24, 8:24] = True
    shell = box.clone()
    shell[10:22, 10:22, 10:22] = False  # raw voxels sure the inside is empty
    cam = ViewCamera(20.0, 15.0, 3.0, 63.5, 63.5, 128)
    sil = project(box[None], cam)["silhouette"][0]
    raw = shell.float()
    stray = box.clone()
    stray[27:30, 2:5, 2:5] = True  # a block beside the box: the photo shows empty space there
    s = evidence_scores(torch.stack([box, stray]), cam, silhouette=sil, raw_prob=raw)
    assert s["raw_violation"][0] == 0  # the solid inside is hidden behind the silhouette
    assert s["raw_violation"][1] == pytest.approx(27 / int(stray.sum()))
    assert s["raw_recall"][0] == 1.0


def test_shape_errors():
    v = _table(16)
    cam = ViewCamera(0.0, 10.0, 2.0, 23.5, 23.5, 48)
    with pytest.raises(ShapeError, match=r"voxels: expected shape \(B, N, N, N\), got \(16, 16, 16\)"):
        project(v, cam)
    with pytest.raises(ShapeError, match="cameras: expected one per shape"):
        project(v[None].expand(2, -1, -1, -1), [cam])
    sil = project(v[None], cam)["silhouette"][0]
    with pytest.raises(ShapeError, match="silhouette"):
        fit_camera(v.float(), sil[None])
    with pytest.raises(ShapeError, match="raw_prob"):
        fit_camera(v[None].float(), sil)
    with pytest.raises(ShapeError, match="candidates"):
        evidence_scores(v, cam, silhouette=sil)
    with pytest.raises(ShapeError, match="depth"):
        evidence_scores(v[None], cam, silhouette=sil, depth=torch.zeros(47, 48))
    with pytest.raises(ShapeError, match="raw_prob"):
        evidence_scores(v[None], cam, silhouette=sil, raw_prob=torch.zeros(32, 32, 32))
    with pytest.raises(ShapeError, match="plausible"):
        combined_score({"silhouette_iou": torch.ones(3)}, plausible=torch.ones(2, dtype=torch.bool))
    with pytest.raises(InputError, match="silhouette_iou"):
        combined_score({"raw_recall": torch.ones(3)})


def test_view_camera_round_trips_through_json():
    cam = ViewCamera(12.5, -3.0, 2.75, 60.25, 61.0, 128)
    d = json.loads(json.dumps(cam.to_dict()))
    assert d == {"azimuth": 12.5, "elevation": -3.0, "scale": 2.75, "cu": 60.25, "cv": 61.0, "size": 128}
    assert ViewCamera.from_dict(d) == cam
