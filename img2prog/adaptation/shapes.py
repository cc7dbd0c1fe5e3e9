"""The real shapes adaptation reads: files or folders of voxel shapes, of a Pix3D tree only
its split's *train* half.

A shape lies in a Pix3D tree when a folder above it holds ``split.json`` and the shape is
``model/<category>/<NAME>/voxel.mat`` below it; its name is then ``category/NAME``, the
split's spelling.  A folder given as a source keeps its train-half models and leaves the
test half unread (the count is logged); a test-half file named on its own is refused.
Shapes elsewhere (a user's own ``.npz``) are taken as they are.
"""
from __future__ import annotations

import hashlib
import os
from pathlib import Path

import numpy as np

from img2prog.core.errors import InputError

__all__ = ["pix3d_name", "adaptation_shapes", "split_rows"]


def pix3d_name(path: str | os.PathLike) -> tuple[Path, str] | None:
    """``(pix3d root, "category/NAME")`` of a model file in a Pix3D tree, else None."""
    p = Path(path).resolve()
    for root in p.parents:
        if (root / "split.json").is_file():
            try:
                rel = p.relative_to(root / "model")
            except ValueError:
                return None
            parts = rel.parts[:-1] if rel.name.lower() == "voxel.mat" else (*rel.parts[:-1], rel.stem)
            return (root, "/".join(parts)) if len(parts) == 2 else None
    return None


def _listed(src: Path) -> tuple[list[Path], bool]:
    from img2prog.inference import SHAPE_EXTS

    if src.is_dir():
        files = sorted(p for p in src.rglob("*") if p.suffix.lower() in SHAPE_EXTS and p.is_file())
        if not files:
            raise InputError(f"{src}: no shape files ({', '.join(SHAPE_EXTS)}) in this folder")
        return files, False
    if src.is_file():
        return [src], True
    raise InputError(f"{src}: no such file or folder")


def adaptation_shapes(sources, *, log=None) -> list[tuple[str, np.ndarray]]:
    """``[(name, (32, 32, 32) bool)]`` in the program frame from files and folders;
    Pix3D test-half models are left out of folders and refused as files (one-line
    :class:`InputError`), as are models in neither half."""
    from img2prog.inference import find_shapes
    from img2prog.render.pix3d import load_split

    out, skipped, seen = [], 0, set()
    for src in map(Path, sources):
        files, explicit = _listed(src)
        for f in files:
            hit = pix3d_name(f)
            name = None
            if hit is not None:
                root, name = hit
                train, test = load_split(root)
                if name not in train:
                    half = "the test half" if name in test else "neither half"
                    if explicit:
                        raise InputError(f"{f}: pix3d model {name!r} is in {half} of {root / 'split.json'}: "
                                         "expected a train-half model (adaptation never reads the test half)")
                    skipped += 1
                    continue
            found = find_shapes(f)
            for i, (sub, vox) in enumerate(found):
                label = name if name is not None and len(found) == 1 else f"{f.parent.name}/{sub}"
                if label in seen:
                    continue
                seen.add(label)
                out.append((label, np.asarray(vox, bool)))
    if not out:
        raise InputError(f"{', '.join(map(str, sources))}: no train-half shapes to adapt on")
    if skipped and log is not None:
        log(f"kept {len(out)} shape(s); left {skipped} Pix3D model(s) of the split's test half (or of neither "
            "half) unread")
    return out


def split_rows(names, share: float) -> tuple[list[int], list[int]]:
    """``(train rows, validation rows)``: about ``share`` of the shapes, chosen by a hash of
    their names (the same shapes whatever the order or the other sources), held out for
    the periodic check; at least one shape stays in training."""
    if share <= 0 or len(names) < 2:
        return list(range(len(names))), []
    order = sorted(range(len(names)), key=lambda i: hashlib.sha1(f"img2prog-adapt:{names[i]}".encode()).hexdigest())
    k = min(max(1, round(share * len(names))), len(names) - 1)
    val = sorted(order[:k])
    return sorted(order[k:]), val
