"""Voxel targets finer than the rendered sets' 32^3 grids, for a fine voxel head.

A rendered set stores each shape at 32^3 (``voxels.npy``).  A template sample's finer
grid is its program drawn again at ``F^3`` (``F = 32 f``) by the symbolic executor's
scaled rule (a voxel is on when its centre lies in the part; boxes, backs and arms
are exact subdivisions, discs and segments come out rounder), then kept inside the
stored grid's cells: voxels outside an occupied 32^3 cell are dropped and an occupied
cell left empty (none was, on the templates) is filled whole, so that max-pooled back
to 32^3 it *is* the stored grid.  A Pix3D sample (no program) is the stored grid
upsampled by nearest neighbour.  About 0.3 ms a program at 64^3; built once per run,
held bit-packed (``F^3 / 8`` bytes a shape).
"""
from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import torch

from img2prog.core.check import check_shape
from img2prog.core.errors import InputError, ShapeError

__all__ = ["fine_voxels", "add_fine_voxels", "refine_grid"]


def _upsample(v: torch.Tensor, f: int) -> torch.Tensor:
    return v.repeat_interleave(f, 1).repeat_interleave(f, 2).repeat_interleave(f, 3)


def refine_grid(fine: torch.Tensor, coarse: torch.Tensor) -> torch.Tensor:
    """``fine (B, F, F, F)`` bool kept inside the occupied cells of ``coarse (B, N, N, N)``
    bool (``F = f N``), an occupied cell with nothing left filled whole: the result
    max-pools to ``coarse`` exactly."""
    check_shape(coarse, ["B", "N", "N", "N"], name="coarse")
    check_shape(fine, ["B", "F", "F", "F"], name="fine")
    n, m = coarse.shape[-1], fine.shape[-1]
    if len(fine) != len(coarse) or m % n:
        raise ShapeError(f"fine: expected (B, f N, ...) for coarse {tuple(coarse.shape)}, got {tuple(fine.shape)}")
    f = m // n
    up = _upsample(coarse, f)
    out = fine & up
    pooled = torch.nn.functional.max_pool3d(out[:, None].float(), f)[:, 0] > 0.5
    return out | _upsample(coarse & ~pooled, f)


def fine_voxels(root: str | os.PathLike, voxels: torch.Tensor, *, grid: int, batch: int = 256) -> torch.Tensor:
    """The ``grid^3`` targets of a rendered set's shapes, bit-packed along a2:
    ``(P, grid, grid, grid / 8)`` uint8 (bit ``k % 8`` of byte ``k // 8``), row ``p`` the
    shape of ``voxels[p]`` (``(P, N, N, N)`` bool, as :func:`~img2prog.data.image_batches.pack_rendered`
    orders them: by first appearance in the set's index).  See the module doc."""
    from img2prog.data.rendered import RenderedDataset
    from img2prog.dsl.text import parse_program
    from img2prog.executor.symbolic import execute

    check_shape(voxels, ["P", "N", "N", "N"], name="voxels")
    n = voxels.shape[-1]
    if grid % n or grid % 8:
        raise InputError(f"fine grid: expected a multiple of the set's {n} and of 8, got {grid}")
    root = Path(root)
    ds = RenderedDataset(root)
    programs: dict[str, str | None] = {}
    for e in ds.entries:  # the pack's order: each voxels file at its first sample
        programs.setdefault(e["voxels"], e.get("program"))
    if len(programs) != len(voxels):
        raise InputError(f"{root}: the set holds {len(programs)} shapes, the pack {len(voxels)}: rebuild the pack")
    paths = list(programs.values())
    out = np.empty((len(paths), grid, grid, grid // 8), np.uint8)
    for s in range(0, len(paths), batch):
        chunk = paths[s:s + batch]
        coarse = voxels[s:s + len(chunk)].bool()
        drawn = _upsample(coarse, grid // n).clone()
        have = [k for k, p in enumerate(chunk) if p is not None]
        if have:
            progs = []
            for k in have:
                path = root / chunk[k]
                try:
                    progs.append(parse_program(path.read_text(), source=str(path)))
                except OSError:
                    raise InputError(f"{path}: missing or unreadable (run render-dataset again to resume)") from None
            idx = torch.tensor(have)
            drawn[idx] = refine_grid(execute(progs, size=grid), coarse[idx])
        out[s:s + len(chunk)] = np.packbits(drawn.numpy(), axis=-1, bitorder="little")
    return torch.from_numpy(out)


def add_fine_voxels(pack: dict, root: str | os.PathLike, *, grid: int) -> dict:
    """``pack`` with ``voxels_fine`` (:func:`fine_voxels` at ``grid``) added in place,
    unless it holds that grid already; returns it."""
    have = pack.get("voxels_fine")
    if have is None or have.shape[1] != grid:
        pack["voxels_fine"] = fine_voxels(root, pack["voxels"], grid=grid)
    return pack
