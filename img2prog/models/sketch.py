"""The image stage's networks (MarrNet-style): photo -> 2.5D sketch -> 32^3 voxels.

* :class:`SketchEstimator`: RGB ``(B, 3, S, S)`` in [0, 1] -> depth ``(B, 1, S, S)``,
  unit normals ``(B, 3, S, S)`` and silhouette logits ``(B, 1, S, S)``; a ResNet-18
  layout encoder and one U-Net decoder per output (skips from every encoder stage).
* :class:`VoxelHead`: the sketch (depth + normals, background zeroed by the
  silhouette) ``(B, 4, S, S)`` -> occupancy logits ``(B, N, N, N)`` in the canonical
  program frame (index ``[a0, a1, a2]``, a0 up), so that its output feeds the program
  generator directly; a ResNet-18 layout encoder -> a ``latent``-d code -> 3D
  transposed convolutions.  A head finer than the program grid (``grid=64``) is read
  by the program stage through :func:`pool_to_grid` (max-pooled to 32^3).

Depth is *relative*: camera z minus its mean over the foreground, in world units (the
program grid's side is 1), 0 on the background.  A photo's absolute distance is
unknowable from its pixels; its relief is not.  Normals are in the OpenGL camera frame
(+x right, +y up, +z toward the viewer), 0 on the background.

Widths are sized for CPUs and the shipped-weights budget (``width=32`` is half of
ResNet-18's 64); both networks run channels_last (from ``C.CHANNELS_LAST_MIN_WIDTH``) and under
bf16 autocast.
"""
from __future__ import annotations

from dataclasses import asdict, dataclass

import torch
from torch import nn
from torch.nn import functional as F

from img2prog.core import constants as C
from img2prog.core.check import check_shape
from img2prog.core.errors import ShapeError

__all__ = ["SketchConfig", "SketchEstimator", "VoxelHeadConfig", "VoxelHead", "ResNetEncoder",
           "sketch_to_voxel_input", "pool_to_grid"]

# ImageNet statistics: the encoders normalise their RGB input as the reference's do.
_MEAN = (0.485, 0.456, 0.406)
_STD = (0.229, 0.224, 0.225)


class _Config:
    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict):
        d = dict(d)
        for k, v in d.items():
            if isinstance(v, list):
                d[k] = tuple(v)
        return cls(**d)


@dataclass
class SketchConfig(_Config):
    """Architecture of :class:`SketchEstimator`."""

    size: int = C.IMAGE_SIZE
    width: int = 32  # ResNet-18 has 64
    decoder: tuple[int, int, int, int, int] = (128, 64, 32, 16, 8)  # at /16, /8, /4, /2, /1; thin late stages: 1.6x faster


@dataclass
class VoxelHeadConfig(_Config):
    """Architecture of :class:`VoxelHead`.

    ``channels`` has one width per resolution, coarsest first, the last at ``grid``:
    ``k`` widths make ``k - 1`` transposed convolutions from ``grid / 2^(k-1)``.  The
    default (4 widths at N/8 .. N) is the shipped 32^3 head; the ``fine`` 64^3 head has
    5, from 4^3 (its code stays 128 x 4^3)."""

    size: int = C.IMAGE_SIZE
    grid: int = C.GRID_SIZE
    width: int = 32
    latent: int = 200  # as ShapeHD's
    channels: tuple[int, ...] = (128, 64, 32, 16)  # at N/8, N/4, N/2, N

    @property
    def base(self) -> int:
        """The side of the code's grid, before the first transposed convolution."""
        return self.grid // 2 ** (len(self.channels) - 1)


def _image_format(width: int) -> torch.memory_format:
    """channels_last for an encoder of this width, unless too narrow for it
    (``C.CHANNELS_LAST_MIN_WIDTH``)."""
    return torch.channels_last if width >= C.CHANNELS_LAST_MIN_WIDTH else torch.contiguous_format


class _Basic(nn.Module):
    """ResNet's basic block (two 3x3 convolutions and a shortcut)."""

    def __init__(self, cin: int, cout: int, stride: int):
        super().__init__()
        self.conv1 = nn.Conv2d(cin, cout, 3, stride, 1, bias=False)
        self.bn1 = nn.BatchNorm2d(cout)
        self.conv2 = nn.Conv2d(cout, cout, 3, 1, 1, bias=False)
        self.bn2 = nn.BatchNorm2d(cout)
        self.short = None
        if stride != 1 or cin != cout:
            self.short = nn.Sequential(nn.Conv2d(cin, cout, 1, stride, bias=False), nn.BatchNorm2d(cout))

    def forward(self, x):
        h = F.relu(self.bn1(self.conv1(x)), inplace=True)
        h = self.bn2(self.conv2(h))
        return F.relu(h + (x if self.short is None else self.short(x)), inplace=True)


class ResNetEncoder(nn.Module):
    """ResNet-18 layout: 7x7/2 stem, 3x3/2 max-pool, four stages of two basic blocks.

    ``(B, C_in, S, S)`` -> five feature maps at strides 2, 4, 8, 16, 32 with
    ``width x (1, 1, 2, 4, 8)`` channels (S must be divisible by 32).
    """

    def __init__(self, cin: int, width: int):
        super().__init__()
        w = width
        self.stem = nn.Sequential(nn.Conv2d(cin, w, 7, 2, 3, bias=False), nn.BatchNorm2d(w), nn.ReLU(inplace=True))
        self.pool = nn.MaxPool2d(3, 2, 1)
        self.stages = nn.ModuleList()
        cprev = w
        for i, c in enumerate((w, 2 * w, 4 * w, 8 * w)):
            self.stages.append(nn.Sequential(_Basic(cprev, c, 1 if i == 0 else 2), _Basic(c, c, 1)))
            cprev = c
        self.channels = (w, w, 2 * w, 4 * w, 8 * w)

    def forward(self, x: torch.Tensor) -> list[torch.Tensor]:
        feats = [self.stem(x)]
        h = self.pool(feats[0])
        for stage in self.stages:
            h = stage(h)
            feats.append(h)
        return feats


class _Decoder(nn.Module):
    """U-Net decoder: from stride 32 up to stride 1, concatenating the encoder's maps."""

    def __init__(self, enc: tuple[int, ...], chans: tuple[int, ...], cout: int):
        super().__init__()
        skips = enc[-2::-1]  # strides 16, 8, 4, 2
        self.ups = nn.ModuleList()
        cprev = enc[-1]
        for i, c in enumerate(chans):
            cskip = skips[i] if i < len(skips) else 0
            self.ups.append(nn.Sequential(
                nn.Conv2d(cprev + cskip, c, 3, 1, 1, bias=False), nn.BatchNorm2d(c), nn.ReLU(inplace=True),
                nn.Conv2d(c, c, 3, 1, 1, bias=False), nn.BatchNorm2d(c), nn.ReLU(inplace=True)))
            cprev = c
        self.head = nn.Conv2d(cprev, cout, 3, 1, 1)

    def forward(self, feats: list[torch.Tensor]) -> torch.Tensor:
        h = feats[-1]
        skips = feats[-2::-1]
        for i, up in enumerate(self.ups):
            h = F.interpolate(h, scale_factor=2.0, mode="bilinear", align_corners=False)
            if i < len(skips):
                h = torch.cat([h, skips[i]], 1)
            h = up(h)
        return self.head(h)


def _check_image(x: torch.Tensor, channels: int, size: int, name: str) -> None:
    check_shape(x, ["B", str(channels), str(size), str(size)], name=name)


class SketchEstimator(nn.Module):
    """RGB -> 2.5D sketch.

    Input ``rgb (B, 3, S, S)`` float in [0, 1] (ImageNet normalisation happens inside).
    ``forward`` returns ``{"depth": (B, 1, S, S), "normal": (B, 3, S, S) unit vectors,
    "silhouette": (B, 1, S, S) logits}``, all float32.
    """

    def __init__(self, cfg: SketchConfig | None = None):
        super().__init__()
        self.cfg = cfg = cfg or SketchConfig()
        if cfg.size % 32:
            raise ValueError(f"SketchConfig.size: expected a multiple of 32, got {cfg.size}")
        self.encoder = ResNetEncoder(3, cfg.width)
        enc = self.encoder.channels
        self.depth = _Decoder(enc, cfg.decoder, 1)
        self.normal = _Decoder(enc, cfg.decoder, 3)
        self.silhouette = _Decoder(enc, cfg.decoder, 1)
        self.register_buffer("mean", torch.tensor(_MEAN).view(1, 3, 1, 1), persistent=False)
        self.register_buffer("std", torch.tensor(_STD).view(1, 3, 1, 1), persistent=False)
        self._fmt = _image_format(cfg.width)
        self.to(memory_format=self._fmt)

    def forward(self, rgb: torch.Tensor) -> dict[str, torch.Tensor]:
        _check_image(rgb, 3, self.cfg.size, "rgb")
        x = ((rgb - self.mean) / self.std).contiguous(memory_format=self._fmt)
        feats = self.encoder(x)
        normal = self.normal(feats).float()
        return {"depth": self.depth(feats).float(),
                "normal": F.normalize(normal, dim=1, eps=1e-6),
                "silhouette": self.silhouette(feats).float()}


def sketch_to_voxel_input(depth: torch.Tensor, normal: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """The voxel head's input: ``(B, 4, S, S)`` = depth and normals, zero off the mask.

    ``depth (B, 1, S, S)``, ``normal (B, 3, S, S)``, ``mask (B, 1, S, S)`` (bool or 0/1).
    """
    check_shape(depth, ["B", "1", "S", "S"], name="depth")
    check_shape(normal, ["B", "3", "S", "S"], name="normal")
    check_shape(mask, ["B", "1", "S", "S"], name="mask")
    if not (depth.shape[0] == normal.shape[0] == mask.shape[0] and depth.shape[-1] == normal.shape[-1] == mask.shape[-1]):
        raise ShapeError(f"depth, normal, mask: expected the same B and S, got {tuple(depth.shape)}, "
                         f"{tuple(normal.shape)}, {tuple(mask.shape)}")
    m = mask.to(depth.dtype)
    return torch.cat([depth * m, normal * m], 1)


class VoxelHead(nn.Module):
    """2.5D sketch -> canonical-frame voxels.

    Input ``(B, 4, S, S)`` from :func:`sketch_to_voxel_input`; returns occupancy logits
    ``(B, N, N, N)`` float32, index ``[a0, a1, a2]`` of the program frame.
    """

    def __init__(self, cfg: VoxelHeadConfig | None = None):
        super().__init__()
        self.cfg = cfg = cfg or VoxelHeadConfig()
        if len(cfg.channels) < 2:
            raise ValueError(f"VoxelHeadConfig.channels: expected at least 2 widths, got {len(cfg.channels)}")
        step = 2 ** (len(cfg.channels) - 1)
        if cfg.size % 32 or cfg.grid % step:
            raise ValueError(f"VoxelHeadConfig: expected size % 32 == 0 and grid % {step} == 0, got {cfg.size}, "
                             f"{cfg.grid}")
        self.encoder = ResNetEncoder(4, cfg.width)
        ch = tuple(cfg.channels)
        self.base = cfg.base
        self.code = nn.Sequential(nn.Linear(self.encoder.channels[-1], cfg.latent), nn.ReLU(inplace=True),
                                  nn.Linear(cfg.latent, ch[0] * self.base ** 3), nn.ReLU(inplace=True))

        def up(a, b):
            return nn.Sequential(nn.ConvTranspose3d(a, b, 4, 2, 1, bias=False), nn.BatchNorm3d(b), nn.ReLU(inplace=True))

        self.deconv = nn.Sequential(*(up(a, b) for a, b in zip(ch, ch[1:])), nn.Conv3d(ch[-1], 1, 3, 1, 1))
        self._fmt = _image_format(cfg.width)
        self.encoder.to(memory_format=self._fmt)
        self.deconv.to(memory_format=torch.channels_last_3d)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        _check_image(x, 4, self.cfg.size, "sketch")
        feats = self.encoder(x.contiguous(memory_format=self._fmt))
        z = self.code(feats[-1].mean((2, 3)))
        b = self.base
        h = z.view(len(z), -1, b, b, b).contiguous(memory_format=torch.channels_last_3d)
        return self.deconv(h)[:, 0].float()


def pool_to_grid(x: torch.Tensor, *, grid: int = C.GRID_SIZE) -> torch.Tensor:
    """``(B, N, N, N)`` occupancy -> ``(B, grid, grid, grid)`` by max-pooling ``N / grid``
    cells (unchanged when ``N == grid``): a fine head's output as the program stage reads it.

    Works on probabilities or on logits alike (the sigmoid is increasing, so the pooled
    logits are the logits of the pooled probabilities); bool grids stay bool.  ``N``
    must be a multiple of ``grid``.
    """
    check_shape(x, ["B", "N", "N", "N"], name="voxels")
    n = x.shape[-1]
    if n == grid:
        return x
    if grid < 1 or n % grid:
        raise ShapeError(f"voxels: expected a side that is a multiple of {grid}, got {n}")
    if x.dtype == torch.bool:
        return F.max_pool3d(x[:, None].float(), n // grid)[:, 0] > 0.5
    return F.max_pool3d(x[:, None], n // grid)[:, 0]
