"""Training batches for the image stage, made from a rendered set held in memory.

A rendered set (``img2prog render-dataset``) is decoded once into compact tensors
(:func:`pack_rendered`, cached next to the set as ``packed-v1.pt``: uint8 RGB, fp16
depth, int8 normals, bool masks and voxels) so that a training step costs no PNG
decoding.  :func:`image_batch` then makes a batch the way photos are prepared at test
time (:mod:`img2prog.io.images`): a square crop around the mask's bounding box with
padding, resized to the network's size; with ``augment`` the crop's padding and
centre are jittered (some crops take the whole frame, as the no-mask path does), and
the RGB picture gets colour jitter, blur, noise and grey-scale conversion (kornia).
Depth becomes *relative* (camera z minus its foreground mean; see
:mod:`img2prog.models.sketch`).  The voxels are the canonical program-frame grid, which
no crop changes; the batch carries the render's camera with the crop folded into its
intrinsics (:func:`crop_intrinsics`), for the reprojection loss.
"""
from __future__ import annotations

import os
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import torch
from torch.nn import functional as F

from img2prog.core import constants as C
from img2prog.core.errors import InputError

__all__ = ["pack_rendered", "ImageAugment", "image_batch", "relative_depth", "mask_boxes", "crop_intrinsics",
           "unpack_bits"]

PACK_NAME = "packed-v1.pt"
_NORMAL_SCALE = 127.0


def pack_rendered(root: str | os.PathLike, *, cache: bool = True, progress: bool = True) -> dict[str, torch.Tensor]:
    """All samples of a rendered set as tensors (read from, or written to, its cache).

    Returns ``rgb (M, 3, S, S) uint8``, ``depth (M, 1, S, S) float16`` (camera z, 0 =
    background), ``normal (M, 3, S, S) int8`` (x127), ``mask (M, 1, S, S) bool``,
    ``voxels (P, N, N, N) bool`` (one per program), ``program (M,) int64`` (its row in
    ``voxels``), ``category (M,) int64``, ``K (M, 3, 3)`` and ``extrinsics (M, 4, 4)``
    float32 (each view's stored camera; a cache written before they were packed gets
    them from the views' meta files, no picture decoded).
    """
    from tqdm import tqdm

    from img2prog.data.rendered import RenderedDataset, load_sample
    from img2prog.data.sampling import CATEGORIES

    root = Path(root)
    path = root / PACK_NAME
    ds = RenderedDataset(root)  # validates the set and reads its index
    if cache and path.is_file():
        try:
            pack = torch.load(path, weights_only=True)
            if isinstance(pack, dict) and len(pack.get("program", ())) == len(ds):
                if "extrinsics" not in pack:
                    pack.update(_cameras(ds))
                    _save(path, pack)
                return pack
        except Exception:  # a stale or broken cache is rebuilt, never trusted
            pass
    M = len(ds)
    if M == 0:
        raise InputError(f"{root}: the rendered set holds no samples")
    first = load_sample(root, ds.entries[0])
    S = first["rgb"].shape[0]
    rgb = torch.empty(M, 3, S, S, dtype=torch.uint8)
    depth = torch.empty(M, 1, S, S, dtype=torch.float16)
    normal = torch.empty(M, 3, S, S, dtype=torch.int8)
    mask = torch.empty(M, 1, S, S, dtype=torch.bool)
    program = torch.empty(M, dtype=torch.int64)
    category = torch.empty(M, dtype=torch.int64)
    rows: dict[str, int] = {}
    voxels = []
    for k, e in enumerate(tqdm(ds.entries, desc=f"pack {root.name}", disable=not progress, dynamic_ncols=True)):
        s = load_sample(root, e, meta=ds._meta_of(e))
        rgb[k] = torch.from_numpy(np.ascontiguousarray(s["rgb"].transpose(2, 0, 1)))
        depth[k, 0] = torch.from_numpy(s["depth"])
        normal[k] = torch.from_numpy(np.rint(s["normal"].transpose(2, 0, 1) * _NORMAL_SCALE).astype(np.int8))
        mask[k, 0] = torch.from_numpy(s["mask"])
        if e["voxels"] not in rows:
            rows[e["voxels"]] = len(voxels)
            voxels.append(torch.from_numpy(np.asarray(s["voxels"], bool)))
        program[k] = rows[e["voxels"]]
        category[k] = CATEGORIES.index(e["category"])
    pack = {"rgb": rgb, "depth": depth, "normal": normal, "mask": mask, "voxels": torch.stack(voxels),
            "program": program, "category": category, **_cameras(ds)}
    if cache:
        _save(path, pack)
    return pack


def _save(path: Path, pack: dict) -> None:
    import io

    from img2prog.io.atomic import atomic_write_bytes

    buf = io.BytesIO()
    torch.save(pack, buf)
    atomic_write_bytes(path, buf.getvalue())


def _cameras(ds) -> dict[str, torch.Tensor]:
    """``K (M, 3, 3)`` and ``extrinsics (M, 4, 4)`` float32 of every sample of ``ds``
    (a :class:`~img2prog.data.rendered.RenderedDataset`), from the views' meta files."""
    K, E = [], []
    for e in ds.entries:
        cam = ds._meta_of(e)["views"][e["view"]]["camera"]
        K.append(cam["K"])
        E.append(cam["extrinsics_cv"])
    return {"K": torch.tensor(K, dtype=torch.float32).view(-1, 3, 3),
            "extrinsics": torch.tensor(E, dtype=torch.float32).view(-1, 4, 4)}


def unpack_bits(packed: torch.Tensor, n: int) -> torch.Tensor:
    """``(..., ceil(n / 8))`` uint8, bit ``k % 8`` of byte ``k // 8`` = voxel ``k`` (the
    executor's ``packed=True`` layout) -> ``(..., n)`` bool."""
    bits = (packed[..., None] >> torch.arange(8, dtype=torch.uint8, device=packed.device)) & 1
    return bits.flatten(-2)[..., :n].bool()


def crop_intrinsics(K: torch.Tensor, cx: torch.Tensor, cy: torch.Tensor, side: torch.Tensor, *,  # noqa: N803
                    size: int) -> torch.Tensor:
    """The intrinsics ``(B, 3, 3)`` of square crops resized to ``size`` px, from the
    picture's ``K (B, 3, 3)`` (OpenCV: pixel ``u``'s centre at ``u``) and each crop's
    centre ``cx, cy`` and ``side`` ``(B,)`` in the picture's pixel-edge units (pixel
    ``u`` spans ``[u, u + 1)``, as :func:`image_batch` cuts them): crop pixel
    ``j = a (u + 0.5 - cx) + size / 2 - 0.5`` with ``a = size / side``.  A plain resize
    from ``S`` to ``size`` px is the crop ``cx = cy = side / 2 = S / 2``."""
    a = size / side.to(K.dtype)
    A = torch.zeros(len(K), 3, 3, dtype=K.dtype, device=K.device)  # noqa: N806
    A[:, 0, 0] = A[:, 1, 1] = a
    A[:, 0, 2] = a * (0.5 - cx.to(K.dtype)) + size / 2 - 0.5
    A[:, 1, 2] = a * (0.5 - cy.to(K.dtype)) + size / 2 - 0.5
    A[:, 2, 2] = 1
    return A @ K


@dataclass
class ImageAugment:
    """Random crop geometry and photometric changes of :func:`image_batch`."""

    pad: tuple[float, float] = (0.05, 0.3)  # crop padding range (C.CROP_PAD at test time)
    shift: float = 0.06  # crop centre jitter, x the crop side
    full_frame: float = 0.15  # share of crops that take the whole picture (no-mask path)
    brightness: float = 0.3
    contrast: float = 0.3
    saturation: float = 0.3
    hue: float = 0.05
    grayscale: float = 0.05
    blur: float = 0.3  # probability of a Gaussian blur (sigma 0.1..1.2 px)
    noise: float = 0.03  # standard deviation of added Gaussian noise

    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict) -> "ImageAugment":
        return cls(**{k: tuple(v) if isinstance(v, list) else v for k, v in d.items()})


def mask_boxes(mask: torch.Tensor) -> torch.Tensor:
    """``(B, 1, H, W)`` bool -> ``(B, 4)`` float half-open boxes ``x0, y0, x1, y1`` of the
    on pixels (the whole picture for an empty mask)."""
    B, _, H, W = mask.shape
    cols = mask.any(2)[:, 0]  # (B, W)
    rows = mask.any(3)[:, 0]  # (B, H)
    ar_w = torch.arange(W, device=mask.device)
    ar_h = torch.arange(H, device=mask.device)
    big = torch.tensor(10 ** 9, device=mask.device)
    x0 = torch.where(cols, ar_w, big).amin(1)
    x1 = torch.where(cols, ar_w, -big).amax(1) + 1
    y0 = torch.where(rows, ar_h, big).amin(1)
    y1 = torch.where(rows, ar_h, -big).amax(1) + 1
    empty = ~cols.any(1)
    box = torch.stack([x0, y0, x1, y1], 1).float()
    whole = torch.tensor([0.0, 0.0, W, H], device=mask.device)
    return torch.where(empty[:, None], whole, box)


def _square_grids(cx, cy, side, H: int, W: int, size: int) -> torch.Tensor:
    """``grid_sample`` grids (B, size, size, 2) that crop squares (centre, side in pixels)."""
    t = (torch.arange(size, device=cx.device, dtype=torch.float32) + 0.5) / size - 0.5  # (size,)
    x = cx[:, None] + side[:, None] * t[None]  # (B, size) pixel coords of output centres
    y = cy[:, None] + side[:, None] * t[None]
    gx = (2 * x / W - 1)[:, None, :].expand(-1, size, -1)  # align_corners=False convention
    gy = (2 * y / H - 1)[:, :, None].expand(-1, -1, size)
    return torch.stack([gx, gy], -1)


def relative_depth(depth: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """Camera z minus its foreground mean, 0 off the mask; ``(B, 1, S, S)``."""
    m = mask.to(depth.dtype)
    mean = (depth * m).sum((1, 2, 3), keepdim=True) / m.sum((1, 2, 3), keepdim=True).clamp_min(1)
    return (depth - mean) * m


def image_batch(pack: dict, idx, *, size: int = C.IMAGE_SIZE, augment: ImageAugment | None = None,
                generator: torch.Generator | None = None, device=None) -> dict[str, torch.Tensor]:
    """Batch ``idx`` (sample rows of ``pack``), cropped as photos are at test time.

    Returns ``rgb (B, 3, s, s)`` float [0, 1], ``depth (B, 1, s, s)`` relative,
    ``normal (B, 3, s, s)``, ``mask (B, 1, s, s)`` float 0/1, ``voxels (B, N, N, N)``
    float, ``category (B,)``; ``s = size``.  Without ``augment`` every crop is the
    test-time one (mask box, padding :data:`~img2prog.core.constants.CROP_PAD`).  With
    the pack's cameras also ``K (B, 3, 3)`` (the crop's intrinsics at ``s`` px,
    :func:`crop_intrinsics`), ``extrinsics (B, 4, 4)`` (world -> OpenCV camera) and
    ``inside (B, 1, s, s)`` float (1 where the crop lies inside the picture); with a
    finer grid in the pack (``voxels_fine``, :func:`img2prog.data.fine_voxels.add_fine_voxels`)
    also ``voxels_fine (B, F, F, F)`` float.
    """
    idx = torch.as_tensor(idx, dtype=torch.int64)
    dev = torch.device(device or "cpu")
    rgb = pack["rgb"][idx].to(dev).float().div_(255.0)
    depth = pack["depth"][idx].to(dev).float()
    normal = pack["normal"][idx].to(dev).float().div_(_NORMAL_SCALE)
    mask = pack["mask"][idx].to(dev)
    B, _, H, W = rgb.shape
    box = mask_boxes(mask)
    cx, cy = (box[:, 0] + box[:, 2]) / 2, (box[:, 1] + box[:, 3]) / 2
    longest = torch.maximum(box[:, 2] - box[:, 0], box[:, 3] - box[:, 1])
    g = generator
    if augment is None:
        side = longest * (1 + 2 * C.CROP_PAD)
    else:
        lo, hi = augment.pad
        pad = lo + (hi - lo) * torch.rand(B, generator=g).to(dev)
        side = longest * (1 + 2 * pad)
        cx = cx + augment.shift * side * (2 * torch.rand(B, generator=g).to(dev) - 1)
        cy = cy + augment.shift * side * (2 * torch.rand(B, generator=g).to(dev) - 1)
        full = torch.rand(B, generator=g).to(dev) < augment.full_frame
        cx = torch.where(full, torch.full_like(cx, W / 2), cx)
        cy = torch.where(full, torch.full_like(cy, H / 2), cy)
        side = torch.where(full, torch.full_like(side, float(max(H, W))), side)
    grid = _square_grids(cx, cy, side, H, W, size)
    # RGB: bilinear, border replicated (a photo's crop past its edge repeats the edge);
    # the geometry maps: nearest, zero outside (no blend of depth with background).
    rgb = F.grid_sample(rgb, grid, mode="bilinear", padding_mode="border", align_corners=False)
    cameras = "extrinsics" in pack
    maps = [depth, normal, mask.float()] + ([torch.ones_like(depth)] if cameras else [])
    geo = F.grid_sample(torch.cat(maps, 1), grid, mode="nearest", padding_mode="zeros", align_corners=False)
    depth, normal, mask = geo[:, :1], geo[:, 1:4], geo[:, 4:5]
    if augment is not None:
        rgb = _photometric(rgb, augment, g)
    rows = pack["program"][idx]
    out = {"rgb": rgb, "depth": relative_depth(depth, mask), "normal": normal * mask, "mask": mask,
           "voxels": pack["voxels"][rows].to(dev).float(), "category": pack["category"][idx].to(dev)}
    if cameras:
        out["K"] = crop_intrinsics(pack["K"][idx].to(dev), cx, cy, side, size=size)
        out["extrinsics"] = pack["extrinsics"][idx].to(dev)
        out["inside"] = geo[:, 5:6]
    if "voxels_fine" in pack:
        fine = pack["voxels_fine"][rows].to(dev)
        out["voxels_fine"] = unpack_bits(fine, fine.shape[1]).float()
    return out


def _hue_matrices(angle: torch.Tensor) -> torch.Tensor:
    """(B,) radians -> (B, 3, 3) RGB hue rotations (a rotation about the grey axis in YIQ)."""
    to_yiq = torch.tensor([[0.299, 0.587, 0.114], [0.596, -0.274, -0.322], [0.211, -0.523, 0.312]],
                          device=angle.device)
    c, s = torch.cos(angle), torch.sin(angle)
    rot = torch.zeros(len(angle), 3, 3, device=angle.device)
    rot[:, 0, 0] = 1
    rot[:, 1, 1], rot[:, 1, 2], rot[:, 2, 1], rot[:, 2, 2] = c, -s, s, c
    return torch.linalg.inv(to_yiq) @ rot @ to_yiq


def _photometric(rgb: torch.Tensor, aug: ImageAugment, g: torch.Generator | None) -> torch.Tensor:
    """Colour jitter, grey-scale, blur and noise, drawn per sample from ``g``.

    The colour changes are per-sample affine maps of the RGB values (brightness offset,
    contrast about the mean, saturation about the grey value, hue as a rotation about
    the grey axis): a few tensor ops, 5x cheaper here than HSV round trips."""
    from kornia import filters

    B, dev = len(rgb), rgb.device

    def u(scale):  # one factor per sample in [1 - scale, 1 + scale], shaped for broadcasting
        return (1 + scale * (2 * torch.rand(B, generator=g) - 1)).to(dev)[:, None, None, None]

    grey_w = torch.tensor([0.299, 0.587, 0.114], device=dev)[None, :, None, None]
    rgb = rgb + (u(aug.brightness) - 1) * 0.5
    mean = rgb.mean((1, 2, 3), keepdim=True)
    rgb = mean + u(aug.contrast) * (rgb - mean)
    grey = (rgb * grey_w).sum(1, keepdim=True)
    sat = u(aug.saturation) * (torch.rand(B, generator=g) >= aug.grayscale).to(dev)[:, None, None, None]
    rgb = grey + sat * (rgb - grey)
    if aug.hue > 0:
        angle = (aug.hue * 2 * np.pi * (2 * torch.rand(B, generator=g) - 1)).to(dev)
        rgb = torch.einsum("bij,bjhw->bihw", _hue_matrices(angle), rgb)
    blur = (torch.rand(B, generator=g) < aug.blur).to(dev)
    if bool(blur.any()):
        sigma = (0.1 + 1.1 * torch.rand(B, generator=g)).to(dev)
        blurred = filters.gaussian_blur2d(rgb, (5, 5), torch.stack([sigma, sigma], 1))
        rgb = torch.where(blur[:, None, None, None], blurred, rgb)
    noise = aug.noise * torch.rand(B, generator=g).to(dev)
    rgb = rgb + noise[:, None, None, None] * torch.randn(rgb.shape, generator=g).to(dev)
    return rgb.clamp_(0, 1)
