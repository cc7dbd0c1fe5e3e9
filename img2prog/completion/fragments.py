"""Synthetic fragments of template shapes: what a voxel head makes of a photo, roughly.

A reconstruction from one photo loses thin parts (legs, bars), the side away from the
camera, and its surface is soft and noisy.  :func:`make_fragments` does each of these
to executed template programs, at random, so that a generator trained on (fragment,
program) pairs learns to put the parts back.  Everything is batched torch, drawn from a
``torch.Generator`` (deterministic in the trainer's seed).
"""
from __future__ import annotations

from dataclasses import dataclass

import torch
from torch.nn import functional as F

from img2prog.core.check import check_shape

__all__ = ["FragmentConfig", "make_fragments", "part_grids", "thin_parts"]


@dataclass(frozen=True)
class FragmentConfig:
    """How often, and how strongly, each degradation is applied (per shape)."""

    drop_thin: float = 0.5  # drop each thin part (legs, bars, thin boards) with this chance ...
    drop_share: float = 0.6  # ... and of the dropped thin parts, this share whole, the rest cut short
    carve: float = 0.5  # carve off the side away from a random camera
    carve_depth: tuple[float, float] = (0.1, 0.45)  # share of the shape's depth carved
    noise: float = 0.5  # flip surface voxels
    noise_rate: tuple[float, float] = (0.02, 0.15)
    morph: float = 0.3  # erode or dilate once
    soften: float = 0.8  # blur into probabilities, as a voxel head writes them


def _shifted(x: torch.Tensor, dim: int, step: int) -> torch.Tensor:
    """``x`` moved by ``step`` (+-1) voxels along ``dim``, zeros shifted in (bool grids)."""
    out = torch.zeros_like(x)
    n = x.shape[dim]
    if step > 0:
        out.narrow(dim, step, n - step).copy_(x.narrow(dim, 0, n - step))
    else:
        out.narrow(dim, 0, n + step).copy_(x.narrow(dim, -step, n + step))
    return out


def _erode(x: torch.Tensor, dims) -> torch.Tensor:
    """Erosion of bool grids by a radius-1 line along each of ``dims`` (max-pool free:
    ``max_pool3d`` on the CPU costs ~40x these shifts)."""
    for d in dims:
        x = x & _shifted(x, d, 1) & _shifted(x, d, -1)
    return x


def _dilate(x: torch.Tensor, dims) -> torch.Tensor:
    for d in dims:
        x = x | _shifted(x, d, 1) | _shifted(x, d, -1)
    return x


def part_grids(blocks: torch.Tensor, *, size: int) -> torch.Tensor:
    """``(B, K, 3, 8)`` programs -> ``(B, K, N, N, N)`` bool, each block drawn alone."""
    from img2prog.executor.symbolic import execute

    check_shape(blocks, ["B", "K", "3", "8"], name="blocks")
    B, K = blocks.shape[:2]
    one = torch.zeros(B * K, K, *blocks.shape[2:], dtype=blocks.dtype, device=blocks.device)
    one[:, 0] = blocks.reshape(B * K, *blocks.shape[2:])
    return execute(one, size=size).reshape(B, K, size, size, size)


def thin_parts(parts: torch.Tensor) -> torch.Tensor:
    """``(B, K, N, N, N)`` part grids -> ``(B, K)`` bool: parts drawn that are thin along
    two axes or more (legs, bars: at most 2 voxels; a board is thin along one only):
    an erosion along such an axis leaves under a tenth of the part."""
    B, K, N = parts.shape[0], parts.shape[1], parts.shape[-1]
    flat = parts.reshape(B * K, N, N, N)
    live = flat.flatten(1).any(1).nonzero().squeeze(1)
    out = torch.zeros(B * K, dtype=torch.bool, device=parts.device)
    if live.numel() == 0:
        return out.reshape(B, K)
    x = flat[live]
    on = torch.count_nonzero(x.flatten(1), dim=1)
    thin_axes = sum((torch.count_nonzero(_erode(x, (d,)).flatten(1), dim=1) <= 0.1 * on).long() for d in (1, 2, 3))
    out[live] = thin_axes >= 2
    return out.reshape(B, K)


def _surface(x: torch.Tensor) -> torch.Tensor:
    """Voxels on (inner) or next to (outer) the boundary of ``(B, 1, N, N, N)`` bool grids."""
    return _dilate(x, (2, 3, 4)) & ~_erode(x, (2, 3, 4))


def make_fragments(blocks: torch.Tensor, *, size: int, generator: torch.Generator | None = None,
                   cfg: FragmentConfig = FragmentConfig()) -> torch.Tensor:
    """Executed programs ``(B, K, 3, 8)`` -> degraded grids ``(B, 1, N, N, N)`` float in [0, 1].

    Each shape gets, independently at random: its thin parts dropped or cut short from
    the floor up, its far side from a random camera carved off, surface voxels flipped,
    one erosion or dilation, and a blur into soft probabilities.  Shapes whose fragment
    comes out empty keep their clean grid.
    """
    check_shape(blocks, ["B", "K", "3", "8"], name="blocks")
    g = generator
    dev = blocks.device
    B, N = blocks.shape[0], size

    def coin(p: float, *shape) -> torch.Tensor:
        return torch.rand(*(shape or (B,)), generator=g).to(dev) < p

    parts = part_grids(blocks, size=N)
    clean = parts.any(1)
    # thin parts: dropped, or cut at a random height (a0 is up: keep the part above it)
    thin = thin_parts(parts) & coin(cfg.drop_thin, B, parts.shape[1])
    whole = coin(cfg.drop_share, *thin.shape)
    a0 = torch.arange(N, device=dev).view(1, 1, N, 1, 1)
    heights = torch.where(parts.any((3, 4)), a0.view(1, 1, N).expand(B, parts.shape[1], N),
                          torch.full((1,), N, device=dev))
    bottom = heights.amin(-1)
    top = torch.where(parts.any((3, 4)), a0.view(1, 1, N).expand(B, parts.shape[1], N),
                      torch.full((1,), -1, device=dev)).amax(-1)
    frac = torch.rand(thin.shape, generator=g).to(dev) * 0.7 + 0.2
    cut = (bottom + (top - bottom + 1) * frac).long()  # keep a0 >= cut
    keep = torch.ones_like(parts)
    keep &= ~(thin & whole)[..., None, None, None]
    short = (thin & ~whole)[..., None, None, None] & (a0 < cut[..., None, None, None])
    keep &= ~short
    x = (parts & keep).any(1, keepdim=True)  # (B, 1, N, N, N) bool
    # carve the far side from a random camera (elevation 0-45 degrees, any azimuth)
    az = torch.rand(B, generator=g).to(dev) * 2 * torch.pi
    el = torch.rand(B, generator=g).to(dev) * torch.pi / 4
    d = torch.stack([torch.sin(el), torch.cos(el) * torch.cos(az), torch.cos(el) * torch.sin(az)], 1)
    axis = torch.arange(N, device=dev, dtype=torch.float32) + 0.5 - N / 2
    c = torch.stack(torch.meshgrid(axis, axis, axis, indexing="ij"), -1)  # (N, N, N, 3)
    s = torch.einsum("ijkc,bc->bijk", c, d)[:, None]  # toward the camera: larger
    on = x
    big = torch.finfo(s.dtype).max
    smin = torch.where(on, s, torch.full_like(s, big)).flatten(1).amin(1)
    smax = torch.where(on, s, torch.full_like(s, -big)).flatten(1).amax(1)
    lo_d, hi_d = cfg.carve_depth
    depth = lo_d + (hi_d - lo_d) * torch.rand(B, generator=g).to(dev)
    thresh = smin + (smax - smin) * depth
    carve = coin(cfg.carve).view(B, 1, 1, 1, 1) & (s < thresh.view(B, 1, 1, 1, 1))
    x = x & ~carve
    # surface noise
    lo_r, hi_r = cfg.noise_rate
    rate = (lo_r + (hi_r - lo_r) * torch.rand(B, generator=g).to(dev)).view(B, 1, 1, 1, 1)
    flip = _surface(x) & (torch.rand(x.shape, generator=g).to(dev) < rate) & coin(cfg.noise).view(B, 1, 1, 1, 1)
    x = x ^ flip
    # one erosion or dilation
    morph = coin(cfg.morph).view(B, 1, 1, 1, 1)
    grow = coin(0.5).view(B, 1, 1, 1, 1)
    x = torch.where(morph, torch.where(grow, _dilate(x, (2, 3, 4)), _erode(x, (2, 3, 4))), x)
    # keep the clean shape where nothing is left
    empty = ~x.flatten(1).any(1)
    x = torch.where(empty.view(B, 1, 1, 1, 1), clean[:, None], x).float()
    # soften: a blur into probabilities, as the voxel head writes them
    soft = coin(cfg.soften).view(B, 1, 1, 1, 1)
    sigma = 0.4 + 0.8 * torch.rand(B, generator=g).to(dev)
    x = torch.where(soft, _blur(x, sigma), x)
    return x.clamp_(0, 1)


def _blur(x: torch.Tensor, sigma: torch.Tensor) -> torch.Tensor:
    """Separable Gaussian blur of ``(B, 1, N, N, N)`` with a sigma per shape (radius 2)."""
    B = x.shape[0]
    t = torch.arange(-2, 3, device=x.device, dtype=x.dtype)
    k = torch.exp(-0.5 * (t[None] / sigma[:, None]) ** 2)
    k = k / k.sum(1, keepdim=True)  # (B, 5)
    y = x.transpose(0, 1)  # (1, B, N, N, N): one group per shape
    for dim in range(3):
        shape = [B, 1, 1, 1, 1]
        shape[2 + dim] = 5
        pad = [0, 0, 0, 0, 0, 0]
        pad[2 * (2 - dim)] = pad[2 * (2 - dim) + 1] = 2
        y = F.conv3d(F.pad(y, pad, mode="replicate"), k.view(shape), groups=B)
    return y.transpose(0, 1)
