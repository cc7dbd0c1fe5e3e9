"""Training batches of the image stage: the packed set (and its cache), mask boxes, the
test-time crop (which must agree with the photo path), augmentation, voxels."""
import shutil

import numpy as np
import pytest
import torch
import torch.nn.functional as F

pytest.importorskip("pyrender")

from img2prog.core import constants as C  # noqa: E402
from img2prog.core.errors import InputError  # noqa: E402
from img2prog.data.image_batches import (PACK_NAME, ImageAugment, image_batch, mask_boxes,  # noqa: E402
                                         pack_rendered, relative_depth)

SIZE = 64  # the rendered pictures
S = 32  # the batches (the tiny presets' network size)


@pytest.fixture(scope="module")
def pack(rendered):
    return pack_rendered(rendered, progress=False)


def _copy(rendered, dst):
    """A copy of the set without its pack cache."""
    shutil.copytree(rendered, dst, ignore=shutil.ignore_patterns(PACK_NAME))
    return dst


# ---------------------------------------------------------------- pack_rendered
def test_pack_shapes_dtypes_and_contents(rendered, pack):
    from img2prog.data.rendered import RenderedDataset, load_sample
    from img2prog.data.sampling import CATEGORIES

    want = {"rgb": ((8, 3, SIZE, SIZE), torch.uint8), "depth": ((8, 1, SIZE, SIZE), torch.float16),
            "normal": ((8, 3, SIZE, SIZE), torch.int8), "mask": ((8, 1, SIZE, SIZE), torch.bool),
            "voxels": ((4, 32, 32, 32), torch.bool), "program": ((8,), torch.int64), "category": ((8,), torch.int64),
            "K": ((8, 3, 3), torch.float32), "extrinsics": ((8, 4, 4), torch.float32)}
    assert {k: (tuple(v.shape), v.dtype) for k, v in pack.items()} == want
    ds = RenderedDataset(rendered)
    # two views per program: rows 0,0,1,1,2,2,3,3 of the voxels
    assert pack["program"].tolist() == [0, 0, 1, 1, 2, 2, 3, 3]
    for k in (0, 3, 6):
        e = ds.entries[k]
        s = load_sample(rendered, e)
        assert pack["category"][k] == CATEGORIES.index(e["category"])
        assert np.array_equal(pack["rgb"][k].permute(1, 2, 0).numpy(), s["rgb"])
        assert np.array_equal(pack["mask"][k, 0].numpy(), s["mask"])
        assert np.allclose(pack["depth"][k, 0].float().numpy(), s["depth"], atol=2e-3)  # fp16 of z ~ 2
        assert np.abs(pack["normal"][k].float().numpy().transpose(1, 2, 0) / 127 - s["normal"]).max() < 0.005
        assert np.array_equal(pack["voxels"][pack["program"][k]].numpy(), s["voxels"])
        assert np.allclose(pack["K"][k].numpy(), s["K"]) and np.allclose(pack["extrinsics"][k].numpy(), s["extrinsics"])
    assert torch.equal(pack["depth"] > 0, pack["mask"])  # camera z on the object, 0 elsewhere
    assert (pack["normal"][pack["mask"].expand(-1, 3, -1, -1) == 0] == 0).all()


def test_pack_cache_written_reused_and_rebuilt_when_stale(rendered, pack, tmp_path, monkeypatch):
    import img2prog.data.rendered as R

    root = _copy(rendered, tmp_path / "set")
    assert not (root / PACK_NAME).exists()
    pack_rendered(root, cache=False, progress=False)
    assert not (root / PACK_NAME).exists()  # cache=False writes nothing
    first = pack_rendered(root, progress=False)
    assert (root / PACK_NAME).is_file()
    assert all(torch.equal(first[k], pack[k]) for k in pack)

    def no_decoding(*a, **k):
        raise AssertionError("decoded a sample although the cache is valid")

    with monkeypatch.context() as m:
        m.setattr(R, "load_sample", no_decoding)
        again = pack_rendered(root, progress=False)  # from the cache: no PNG decoded
        assert all(torch.equal(again[k], pack[k]) for k in pack)
        with pytest.raises(AssertionError, match="decoded a sample"):
            pack_rendered(root, cache=False, progress=False)  # cache=False ignores the cache

    # A stale cache (another, smaller set) is rebuilt, and the rebuilt one replaces it.
    stale = {k: v[:4] for k, v in pack.items()}
    torch.save(stale, root / PACK_NAME)
    rebuilt = pack_rendered(root, progress=False)
    assert len(rebuilt["program"]) == 8 and all(torch.equal(rebuilt[k], pack[k]) for k in pack)
    assert len(torch.load(root / PACK_NAME, weights_only=True)["program"]) == 8
    # So is a broken one.
    (root / PACK_NAME).write_bytes(b"not a torch file")
    assert torch.equal(pack_rendered(root, progress=False)["rgb"], pack["rgb"])
    # A cache written before the cameras were packed gets them from the meta files alone.
    torch.save({k: v for k, v in pack.items() if k not in ("K", "extrinsics")}, root / PACK_NAME)
    with monkeypatch.context() as m:
        m.setattr(R, "load_sample", no_decoding)
        upgraded = pack_rendered(root, progress=False)
    assert all(torch.equal(upgraded[k], pack[k]) for k in pack)
    assert "extrinsics" in torch.load(root / PACK_NAME, weights_only=True)  # and written back


def test_pack_of_a_folder_that_is_not_a_set(tmp_path):
    with pytest.raises(InputError, match="not a rendered set"):
        pack_rendered(tmp_path, progress=False)


# ---------------------------------------------------------------- boxes and depth
def test_mask_boxes_known_answers():
    m = torch.zeros(3, 1, 5, 6, dtype=torch.bool)
    m[0, 0, 1:3, 2:5] = True  # rows 1-2, columns 2-4
    m[1, 0, 4, 5] = True  # one pixel in the bottom-right corner
    # m[2] empty: the whole picture
    assert mask_boxes(m).tolist() == [[2, 1, 5, 3], [5, 4, 6, 5], [0, 0, 6, 5]]
    assert mask_boxes(m).dtype == torch.float32
    full = torch.ones(1, 1, 4, 7, dtype=torch.bool)
    assert mask_boxes(full).tolist() == [[0, 0, 7, 4]]
    # agrees with the photo path's mask_bbox
    from img2prog.io.images import mask_bbox

    rng = np.random.default_rng(0)
    r = rng.random((4, 1, 9, 11)) > 0.9
    assert mask_boxes(torch.from_numpy(r)).tolist() == [list(mask_bbox(x[0])) for x in r]


def test_relative_depth_known_answer():
    d = torch.tensor([[1.0, 2.0], [3.0, 7.0]]).view(1, 1, 2, 2)
    m = torch.tensor([[1.0, 1.0], [1.0, 0.0]]).view(1, 1, 2, 2)
    assert relative_depth(d, m).view(-1).tolist() == [-1.0, 0.0, 1.0, 0.0]
    assert relative_depth(d, torch.zeros_like(m)).abs().sum() == 0  # empty mask: all zero, no NaN


# ---------------------------------------------------------------- the test-time crop
def test_image_batch_without_augment(pack):
    idx = list(range(8))
    b = image_batch(pack, idx, size=S)
    assert {k: tuple(v.shape) for k, v in b.items()} == {
        "rgb": (8, 3, S, S), "depth": (8, 1, S, S), "normal": (8, 3, S, S), "mask": (8, 1, S, S),
        "voxels": (8, 32, 32, 32), "category": (8,), "K": (8, 3, 3), "extrinsics": (8, 4, 4), "inside": (8, 1, S, S)}
    assert all(b[k].dtype == torch.float32 for k in ("rgb", "depth", "normal", "mask", "voxels", "K", "inside"))
    assert torch.equal(b["extrinsics"], pack["extrinsics"]) and (b["inside"] == 1).all()  # no crop leaves the frame
    assert 0 <= b["rgb"].min() and b["rgb"].max() <= 1
    assert set(b["mask"].unique().tolist()) == {0.0, 1.0}
    on = b["mask"] > 0.5
    fg = on.flatten(1).sum(1)
    assert (fg > 20).all()
    # depth: zero mean over each picture's foreground, exactly 0 on its background
    mean = (b["depth"] * on).flatten(1).sum(1) / fg
    assert mean.abs().max() < 1e-5
    assert (b["depth"][~on] == 0).all() and b["depth"][on].abs().max() > 0.01
    assert b["depth"].abs().max() < 1.0  # relative, in world units: the grid's side is 1
    # normals: unit on the foreground (int8 quantised), 0 off it
    n = b["normal"].norm(dim=1, keepdim=True)
    assert (n[on] - 1).abs().max() < 0.02 and (n[~on] == 0).all()
    assert torch.equal(b["category"], pack["category"])
    # deterministic, and the same for an index given as a tensor
    again = image_batch(pack, torch.tensor(idx), size=S)
    assert all(torch.equal(b[k], again[k]) for k in b)


def test_image_batch_crop_agrees_with_the_photo_path(pack):
    from img2prog.io.images import crop_square, mask_bbox, square_box

    b = image_batch(pack, list(range(8)), size=S)
    for k in range(8):
        m = pack["mask"][k, 0].numpy()
        ref = crop_square(m, square_box(mask_bbox(m), pad=C.CROP_PAD), S)
        agree = np.mean(ref == (b["mask"][k, 0].numpy() > 0.5))
        assert agree >= 0.97, (k, agree)
    # and the RGB crop too (bilinear vs area/linear: close, not equal)
    rgb = pack["rgb"][2].permute(1, 2, 0).numpy()
    m = pack["mask"][2, 0].numpy()
    ref = crop_square(rgb, square_box(mask_bbox(m), pad=C.CROP_PAD), S, interpolation="linear").astype(np.float32) / 255
    assert np.abs(ref - b["rgb"][2].permute(1, 2, 0).numpy()).mean() < 0.03


def test_image_batch_crop_frames_the_object(pack):
    # The object's box in the crop is the padded square's centre part: its longer side
    # spans 1 / (1 + 2 * CROP_PAD) of the crop.
    b = image_batch(pack, list(range(8)), size=S)
    box = mask_boxes(b["mask"] > 0.5)
    longest = torch.maximum(box[:, 2] - box[:, 0], box[:, 3] - box[:, 1])
    assert torch.allclose(longest, torch.full_like(longest, S / (1 + 2 * C.CROP_PAD)), atol=1.5)


def test_image_batch_voxels_are_the_programs_canonical_grids(rendered, pack):
    from img2prog.render.dataset import read_index

    entries = read_index(rendered)
    idx = [7, 0, 4]
    b = image_batch(pack, idx, size=S, augment=ImageAugment(), generator=torch.Generator().manual_seed(1))
    for row, k in enumerate(idx):
        want = np.load(rendered / entries[k]["voxels"])
        assert np.array_equal(b["voxels"][row].numpy() > 0.5, want), k
    assert not torch.equal(b["voxels"][0], b["voxels"][1])  # a table and a chair


@pytest.mark.parametrize("augment", [None, ImageAugment(full_frame=0.3, pad=(0.05, 0.8))])
def test_the_crops_intrinsics_put_the_object_on_its_crop_mask(pack, augment):
    """Every rendered foreground pixel, unprojected with the picture's camera and projected
    again with the batch's K (the crop's), lands on the crop's mask."""
    from img2prog.render.camera import project, unproject

    s = SIZE  # at the pictures' own resolution the crop's nearest samples keep thin legs
    b = image_batch(pack, list(range(8)), size=s, augment=augment, generator=torch.Generator().manual_seed(2))
    for k in range(8):
        pts = unproject(pack["depth"][k, 0].float().numpy(), pack["K"][k].numpy(), pack["extrinsics"][k].numpy())
        uv, _ = project(pts, b["K"][k].numpy(), b["extrinsics"][k].numpy())

        def hits(shift):
            ij = np.rint(uv + shift).astype(int)
            ok = (ij >= 0).all(1) & (ij < s).all(1)
            return ok.mean(), (b["mask"][k, 0].numpy()[ij[ok, 1], ij[ok, 0]] > 0.5).mean()

        ok, hit = hits(0.0)
        assert ok > 0.99 and hit > 0.93, (k, ok, hit)  # (crops wider than 64 px sample thin legs away)
        assert all(hit >= hits(np.array(d))[1] for d in ((0.5, 0), (-0.5, 0), (0, 0.5), (0, -0.5)))  # no offset
    # where a crop leaves the picture, inside says so
    out = b["inside"] < 0.5
    assert set(b["inside"].unique().tolist()) <= {0.0, 1.0} and not (b["mask"][out] > 0).any()


def test_unpack_bits_is_the_executors_packed_layout():
    from img2prog.data.image_batches import unpack_bits
    from img2prog.dsl.text import parse_program
    from img2prog.executor.symbolic import execute

    p = parse_program("Draw(Top, Square, P=(0, 0, 0), G=(1, 2))\nDraw(Leg, Cuboid, P=(-15, -3, 2), G=(13, 2, 1))")
    for n in (16, 64):
        assert torch.equal(unpack_bits(execute(p, size=n, packed=True), n), execute(p, size=n))


# ---------------------------------------------------------------- finer targets
def test_fine_voxels_pool_to_the_stored_grid_and_follow_the_programs(rendered, pack):
    from img2prog.data.fine_voxels import add_fine_voxels
    from img2prog.data.image_batches import unpack_bits
    from img2prog.dsl.text import parse_program
    from img2prog.executor.symbolic import execute
    from img2prog.render.dataset import read_index

    mine = add_fine_voxels(dict(pack), rendered, grid=64)
    fine = mine["voxels_fine"]
    assert fine.shape == (4, 64, 64, 8) and fine.dtype == torch.uint8 and "voxels_fine" not in pack
    grids = unpack_bits(fine, 64)
    pooled = F.max_pool3d(grids[:, None].float(), 2)[:, 0] > 0.5
    assert torch.equal(pooled, pack["voxels"])  # exactly the stored 32^3 grids
    firsts = {}
    for e in read_index(rendered):
        firsts.setdefault(e["voxels"], e["program"])
    drawn = execute([parse_program((rendered / p).read_text()) for p in firsts.values()], size=64)
    assert (grids <= drawn).all()  # nothing the program does not draw at 64^3 (no empty cell was filled)
    assert ((grids == drawn).flatten(1).float().mean(1) > 0.99).all()
    # a batch carries them as floats
    b = image_batch(mine, [1, 6], size=S)
    assert b["voxels_fine"].shape == (2, 64, 64, 64) and torch.equal(b["voxels_fine"] > 0.5, grids[[0, 3]])
    assert add_fine_voxels(mine, rendered, grid=64)["voxels_fine"] is fine  # already there


def test_refine_grid_clips_and_fills():
    from img2prog.data.fine_voxels import refine_grid

    coarse = torch.zeros(1, 2, 2, 2, dtype=torch.bool)
    coarse[0, 0, 0, 0] = coarse[0, 1, 1, 1] = True
    fine = torch.zeros(1, 4, 4, 4, dtype=torch.bool)
    fine[0, 0, 0, 0] = True  # inside cell (0, 0, 0)
    fine[0, 0, 3, 0] = True  # in an empty cell: dropped
    out = refine_grid(fine, coarse)
    want = torch.zeros(1, 4, 4, 4, dtype=torch.bool)
    want[0, 0, 0, 0] = True
    want[0, 2:, 2:, 2:] = True  # cell (1, 1, 1) had nothing: filled whole
    assert torch.equal(out, want)
    assert torch.equal(F.max_pool3d(out[:, None].float(), 2)[:, 0] > 0.5, coarse)


def test_fine_voxels_of_a_shape_without_a_program_are_upsampled(rendered, tmp_path):
    import json

    from img2prog.data.fine_voxels import fine_voxels
    from img2prog.data.image_batches import unpack_bits

    root = _copy(rendered, tmp_path / "set")
    lines = [json.loads(ln) for ln in (root / "index.jsonl").read_text().splitlines()]
    for e in lines[:2]:  # the first shape's two views: a Pix3D-like sample
        del e["program"]
    (root / "index.jsonl").write_text("".join(json.dumps(e) + "\n" for e in lines))
    p = pack_rendered(root, cache=False, progress=False)
    grids = unpack_bits(fine_voxels(root, p["voxels"], grid=64), 64)
    v = p["voxels"][0]
    assert torch.equal(grids[0], v.repeat_interleave(2, 0).repeat_interleave(2, 1).repeat_interleave(2, 2))
    with pytest.raises(InputError, match="fine grid: expected a multiple of the set's 32 and of 8, got 48"):
        fine_voxels(root, p["voxels"], grid=48)


# ---------------------------------------------------------------- augmentation
def test_image_batch_with_augment(pack):
    idx = [0, 1, 2, 3, 4, 5, 6, 7, 0, 1, 2, 3]
    aug = ImageAugment(blur=0.5, grayscale=0.3, full_frame=0.3)

    def batch(seed):
        return image_batch(pack, idx, size=S, augment=aug, generator=torch.Generator().manual_seed(seed))

    a, a2, c = batch(5), batch(5), batch(6)
    assert all(torch.equal(a[k], a2[k]) for k in a)  # the same generator seed: the same batch
    assert not torch.equal(a["rgb"], c["rgb"]) and not torch.equal(a["mask"], c["mask"])
    plain = image_batch(pack, idx, size=S)
    assert not torch.equal(a["rgb"], plain["rgb"])
    for b in (a, c):
        assert b["rgb"].shape == (12, 3, S, S)
        assert b["rgb"].min() >= 0 and b["rgb"].max() <= 1
        on = b["mask"] > 0.5
        fg = on.flatten(1).sum(1)
        assert (fg > 0).all()
        assert ((b["depth"] * on).flatten(1).sum(1) / fg).abs().max() < 1e-5
        assert (b["depth"][~on] == 0).all()
        n = b["normal"].norm(dim=1, keepdim=True)
        assert (n[on] - 1).abs().max() < 0.02 and (n[~on] == 0).all()
        assert torch.equal(b["voxels"], plain["voxels"])  # no crop changes the canonical grid


def test_augment_full_frame_and_no_photometric_change():
    # A synthetic pack: a square object in a 64px picture.  full_frame=1 takes the whole
    # picture, as the no-mask path does; zero jitter leaves the colours as they are.
    pack = {"rgb": torch.full((1, 3, 64, 64), 100, dtype=torch.uint8), "depth": torch.zeros(1, 1, 64, 64, dtype=torch.float16),
            "normal": torch.zeros(1, 3, 64, 64, dtype=torch.int8), "mask": torch.zeros(1, 1, 64, 64, dtype=torch.bool),
            "voxels": torch.zeros(1, 4, 4, 4, dtype=torch.bool), "program": torch.zeros(1, dtype=torch.int64),
            "category": torch.zeros(1, dtype=torch.int64)}
    pack["mask"][0, 0, 16:32, 24:40] = True
    pack["depth"][0, 0, 16:32, 24:40] = 2.0
    pack["normal"][0, 2, 16:32, 24:40] = 127
    calm = ImageAugment(full_frame=1.0, brightness=0, contrast=0, saturation=0, hue=0, grayscale=0, blur=0, noise=0)
    b = image_batch(pack, [0], size=32, augment=calm, generator=torch.Generator().manual_seed(0))
    want = torch.zeros(32, 32)
    want[8:16, 12:20] = 1  # the whole 64px frame at half scale
    assert torch.equal(b["mask"][0, 0], want)
    assert torch.allclose(b["rgb"], torch.full_like(b["rgb"], 100 / 255), atol=1e-5)


def test_augment_config_round_trip():
    a = ImageAugment(pad=(0.1, 0.2), noise=0.0)
    import json

    assert ImageAugment.from_dict(json.loads(json.dumps(a.to_dict()))) == a
