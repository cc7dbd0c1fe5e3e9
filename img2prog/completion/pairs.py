"""Training pairs for completion: what the image stage makes of a rendered view, and
that view's true template program.

Every sample of a rendered set (``img2prog render-dataset``) goes through the photo
path with its mask given (:func:`img2prog.reconstruct.prepare_photo`, then the two image
networks in batches), as ``img2prog photo`` and ``img2prog compare`` run it.  The voxel
probabilities are kept as ``uint8`` (x255) so that a set of 12,000 views packs into
about 400 MB; they are cached in the set folder under a key of the image weights.
"""
from __future__ import annotations

import hashlib
import os
from pathlib import Path

import numpy as np
import torch

from img2prog.core.errors import InputError

__all__ = ["PAIRS_NAME", "build_pairs", "read_programs"]

PAIRS_NAME = "completion-pairs-v1.pt"


def read_programs(root: str | os.PathLike, entries: list[dict]) -> tuple[torch.Tensor, torch.Tensor]:
    """The template program of each sample in ``entries`` as blocks: ``(P, K, 3, 8)``
    int64, one per program, and ``(M,)`` the row of each sample."""
    from img2prog.dsl.encoding import to_blocks
    from img2prog.dsl.text import parse_program

    root = Path(root)
    rows: dict[str, int] = {}
    blocks, index = [], []
    for e in entries:
        key = e.get("program")
        if key is None:
            raise InputError(f"{root}: sample {e['id']} is Pix3D model {e.get('pix3d_model')!r}, which has no "
                             "program: expected a set of template programs (render-dataset without --pix3d)")
        if key not in rows:
            path = root / key
            try:
                text = path.read_text()
            except OSError:
                raise InputError(f"{path}: missing or unreadable (run render-dataset again to resume)") from None
            rows[key] = len(blocks)
            blocks.append(torch.from_numpy(to_blocks(parse_program(text, source=str(path)))))
        index.append(rows[key])
    return torch.stack(blocks), torch.tensor(index, dtype=torch.int64)


def build_pairs(root: str | os.PathLike, stage, *, batch: int = 64, cache: bool = True,
                progress: bool = True) -> dict[str, torch.Tensor]:
    """The completion pairs of a rendered set (read from, or written to, its cache).

    Returns ``prob (M, N, N, N) uint8`` (the voxel head's probabilities x 255, program
    frame), ``blocks (P, K, 3, 8) int64`` (the true programs), ``program (M,)`` (each
    sample's row in ``blocks``), ``category (M,)`` (index into
    :data:`img2prog.data.sampling.CATEGORIES`) and ``camera (M, 2)`` float32 (azimuth,
    elevation in degrees, of the render).
    """
    from tqdm import tqdm

    from img2prog.data.rendered import RenderedDataset, load_sample
    from img2prog.data.sampling import CATEGORIES
    from img2prog.inference import model_digest
    from img2prog.io.atomic import atomic_write_bytes
    from img2prog.reconstruct import prepare_photo, reconstruct_prepared

    root = Path(root)
    ds = RenderedDataset(root)
    if len(ds) == 0:
        raise InputError(f"{root}: the rendered set holds no samples")
    key = model_digest(stage.head, hashlib.sha256(model_digest(stage.sketch).encode()))
    path = root / PAIRS_NAME
    if cache and path.is_file():
        try:
            pairs = torch.load(path, weights_only=True)
            if pairs.get("key") == key and len(pairs["program"]) == len(ds):
                return {k: v for k, v in pairs.items() if k != "key"}
        except Exception:  # a stale or broken cache is rebuilt, never trusted
            pass
    blocks, program = read_programs(root, ds.entries)
    from img2prog.models.sketch import pool_to_grid
    from img2prog.training.image import program_grid

    M, N = len(ds), program_grid(stage.head.cfg.grid)  # a finer head's grid max-pooled to the program's
    prob = torch.empty(M, N, N, N, dtype=torch.uint8)
    camera = torch.empty(M, 2, dtype=torch.float32)
    category = torch.tensor([CATEGORIES.index(e["category"]) for e in ds.entries], dtype=torch.int64)
    for s in tqdm(range(0, M, batch), desc=f"pairs {root.name}", unit="batch", disable=not progress,
                  dynamic_ncols=True):
        prepared = []
        for k in range(s, min(s + batch, M)):
            e = ds.entries[k]
            sample = load_sample(root, e, meta=ds._meta_of(e))
            cam = sample["camera"]
            camera[k] = torch.tensor([cam["azimuth_deg"], cam["elevation_deg"]])
            prepared.append(prepare_photo(stage, sample["rgb"], mask=sample["mask"]))
        vox = pool_to_grid(torch.from_numpy(np.stack([r["voxels"] for r in reconstruct_prepared(stage, prepared)])),
                           grid=N).numpy()
        prob[s:s + len(prepared)] = torch.from_numpy(np.rint(np.clip(vox, 0, 1) * 255).astype(np.uint8))
    pairs = {"prob": prob, "blocks": blocks, "program": program, "category": category, "camera": camera}
    if cache:
        import io

        buf = io.BytesIO()
        torch.save({**pairs, "key": key}, buf)
        atomic_write_bytes(path, buf.getvalue())
    return pairs
