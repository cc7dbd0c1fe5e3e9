"""Pix3D models as rendered training shapes (``render-dataset --pix3d DIR``), train half only.

Pix3D (Sun, Wu, Zhang, Zhang, Zhang, Xue, Tenenbaum, Freeman; CVPR 2018) is licensed
CC BY 4.0.  ``DIR`` has Pix3D's layout: ``model/<category>/<NAME>/voxel.mat`` (128^3)
and ``split.json`` (``{"train": [...], "test": [...]}``, names ``category/NAME``).

* **Only the train half is rendered.**  A model named in the test half, or in neither,
  is refused (:class:`~img2prog.core.errors.InputError`, one line): nothing trained on
  a rendered set may have seen a test model.
* **Categories**: each Pix3D category is rendered as the template category it is
  (:data:`PIX3D_CATEGORIES`: desk -> table, bookcase and wardrobe -> cabinet); misc
  and tool have none and are never rendered.  ``--count N`` takes the first N train
  models of each template category in the order of ``sha1("img2prog-render:" + name)``
  (a fixed shuffle that mixes desks into tables and model sources).
* **Supervision**: the model's voxels in the program frame, exactly as
  :func:`img2prog.io.voxels.load_shape` reads a ``voxel.mat`` (the fixed rotation to a0
  up / back toward +a1, then :func:`~img2prog.io.voxels.normalize_to_frame`).
* **Mesh**: scikit-image marching cubes of the same 128^3 grid at level 0.5, Taubin
  smoothing (trimesh, 10 iterations), then placed by the same box as the voxels
  (:func:`~img2prog.io.voxels.frame_box`), so mesh and voxels coincide in the world
  frame; smooth per-vertex normals.  One part, ``Shape`` (Pix3D has no parts).
"""
from __future__ import annotations

import hashlib
import json
import os
from functools import lru_cache
from pathlib import Path

import numpy as np

from img2prog.core.errors import InputError

__all__ = ["PIX3D_CATEGORIES", "PIX3D_PART", "PIX3D_CITATION", "load_split", "check_train_models",
           "select_models", "pix3d_shape", "split_digest"]

PIX3D_CATEGORIES: dict[str, str] = {"chair": "chair", "sofa": "sofa", "bed": "bed", "table": "table",
                                    "desk": "table", "bookcase": "cabinet", "wardrobe": "cabinet"}
"""Pix3D category -> the template category its renders are labelled with."""
PIX3D_PART = "Shape"
PIX3D_CITATION = "Pix3D (Sun et al., CVPR 2018), CC BY 4.0"
_SMOOTH_ITERATIONS = 10


@lru_cache(maxsize=8)
def _read_split(path: str, mtime_ns: int) -> tuple[tuple[str, ...], tuple[str, ...]]:
    try:
        data = json.loads(Path(path).read_text())
        train, test = tuple(data["train"]), tuple(data["test"])
    except (OSError, ValueError, KeyError, TypeError) as e:
        raise InputError(f"{path}: expected a Pix3D split.json with train and test lists, got "
                         f"{type(e).__name__}") from None
    if not all(isinstance(n, str) for n in train + test):
        raise InputError(f"{path}: expected model names 'category/NAME' in train and test")
    both = sorted(set(train) & set(test))
    if both:
        raise InputError(f"{path}: {both[0]!r} is in both halves: expected disjoint train and test")
    return train, test


def load_split(root: str | os.PathLike) -> tuple[tuple[str, ...], tuple[str, ...]]:
    """``(train, test)`` model names of ``root/split.json``."""
    path = Path(root) / "split.json"
    if not path.is_file():
        raise InputError(f"{path}: no such file: expected a Pix3D folder with split.json (--pix3d)")
    return _read_split(str(path), path.stat().st_mtime_ns)


def split_digest(root: str | os.PathLike) -> str:
    """sha1 of ``split.json`` (recorded in a set's ``dataset.json``)."""
    return hashlib.sha1((Path(root) / "split.json").read_bytes()).hexdigest()


def check_train_models(root: str | os.PathLike, names) -> tuple[str, ...]:
    """``names`` if every one is a train-half model with a template category; else a
    one-line :class:`InputError` (a test-half model is never rendered for training)."""
    train, test = load_split(root)
    train_set, test_set = set(train), set(test)
    out = []
    for name in names:
        if name in test_set:
            raise InputError(f"pix3d model {name!r} is in the test half of split.json: expected a train-half "
                             "model (the test half is never rendered for training)")
        if name not in train_set:
            raise InputError(f"pix3d model {name!r}: expected a train-half model of split.json "
                             "('category/NAME'), got a name in neither half")
        cat = name.split("/", 1)[0]
        if cat not in PIX3D_CATEGORIES:
            raise InputError(f"pix3d model {name!r}: expected a category of {', '.join(PIX3D_CATEGORIES)} "
                             f"(Pix3D's {cat!r} has no template category)")
        out.append(name)
    return tuple(out)


def check_models(root: str | os.PathLike, names, *, half: str = "train") -> tuple[str, ...]:
    """:func:`check_train_models` for ``half="train"``; for ``"test"`` (a set rendered
    only to be evaluated on, that every trainer refuses), ``names`` if each is a
    test-half model with a template category."""
    if half == "train":
        return check_train_models(root, names)
    if half != "test":
        raise InputError(f"pix3d half {half!r}: expected train or test")
    _, test = load_split(root)
    for name in names:
        if name not in set(test):
            raise InputError(f"pix3d model {name!r}: expected a test-half model of split.json (--pix3d-half test)")
        if name.split("/", 1)[0] not in PIX3D_CATEGORIES:
            raise InputError(f"pix3d model {name!r}: expected a category of {', '.join(PIX3D_CATEGORIES)}")
    return tuple(names)


def _order(name: str) -> str:
    return hashlib.sha1(f"img2prog-render:{name}".encode()).hexdigest()


def select_models(root: str | os.PathLike, categories, count: int, models=None, *,
                  half: str = "train") -> dict[str, tuple[str, ...]]:
    """The models of ``half`` a set renders: ``{template category: (name, ...)}``, up to
    ``count`` per category; ``models`` (names) instead of all the half."""
    train, test = load_split(root)
    if half not in ("train", "test"):
        raise InputError(f"pix3d half {half!r}: expected train or test")
    pool = check_models(root, models, half=half) if models is not None else tuple(
        n for n in (train if half == "train" else test) if n.split("/", 1)[0] in PIX3D_CATEGORIES)
    if models is not None:
        outside = [n for n in pool if PIX3D_CATEGORIES[n.split("/", 1)[0]] not in categories]
        if outside:
            want = PIX3D_CATEGORIES[outside[0].split("/", 1)[0]]
            raise InputError(f"pix3d model {outside[0]!r} is a {want}: expected a model of the categories "
                             f"{','.join(categories)} (add {want} to --categories)")
    out = {}
    for cat in categories:
        names = [n for n in dict.fromkeys(pool) if PIX3D_CATEGORIES[n.split("/", 1)[0]] == cat]
        if models is None:
            names.sort(key=_order)
        out[cat] = tuple(names[:count])
    return out


def _voxel_path(root: str | os.PathLike, name: str) -> Path:
    return Path(root) / "model" / name / "voxel.mat"


def pix3d_shape(root: str | os.PathLike, name: str, *, half: str = "train"):
    """``(parts, voxels)`` of one model of ``half``: ``parts`` as
    :func:`img2prog.render.scene.shape_parts` gives them (one part, ``Shape``,
    per-vertex normals (F, 3, 3)), ``voxels`` (32, 32, 32) bool in the program frame."""
    import skimage.measure
    import trimesh

    from img2prog.io.voxels import frame_box, load_voxels, normalize_to_frame
    from img2prog.render.camera import voxel_to_world

    check_models(root, [name], half=half)
    raw = load_voxels(_voxel_path(root, name))
    if not raw.any():
        raise InputError(f"{_voxel_path(root, name)}: expected an occupied grid, got an empty one")
    canonical = normalize_to_frame(raw)
    lo, ext, n_out, start = frame_box(raw)
    crop = raw[lo[0]:lo[0] + ext[0], lo[1]:lo[1] + ext[1], lo[2]:lo[2] + ext[2]]
    verts, faces, _, _ = skimage.measure.marching_cubes(np.pad(crop, 1).astype(np.float32), 0.5)
    # Padded index j is the centre of crop voxel j - 1, i.e. continuous crop coordinate j - 0.5.
    verts = start + (verts - 0.5) * (n_out / ext)
    mesh = trimesh.Trimesh(voxel_to_world(verts), faces, process=False)
    trimesh.smoothing.filter_taubin(mesh, iterations=_SMOOTH_ITERATIONS)
    if mesh.volume < 0:
        mesh.invert()
    tri = np.asarray(mesh.vertices)[np.asarray(mesh.faces)].astype(np.float32)
    normals = np.asarray(mesh.vertex_normals)[np.asarray(mesh.faces)].astype(np.float32)
    return [(PIX3D_PART, tri, normals)], canonical
