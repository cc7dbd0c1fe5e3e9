"""Reading a rendered set back (``img2prog render-dataset``) as a torch ``Dataset``.

Each item is one sample (one view of one program), a dict of tensors:

=============  ==================  ==================================================
key            shape, dtype        meaning
=============  ==================  ==================================================
rgb            (3, S, S) float32   sRGB in [0, 1] (augmented when ``augment=True``)
depth          (1, S, S) float32   linear camera z, world units (grid side = 1); 0 = bg
normal         (3, S, S) float32   unit normal, OpenGL camera frame, on the mask; 0 = bg
mask           (1, S, S) float32   1 on the object (exactly depth > 0)
voxels         (1, 32, 32, 32) f32 the shape, in the canonical program frame or the
                                   view frame (``voxel_frame``); ``"both"`` adds
                                   ``view_voxels``
K              (3, 3) float32      OpenCV intrinsics
extrinsics     (4, 4) float32      world -> OpenCV camera
category       () int64            index into :data:`img2prog.data.sampling.CATEGORIES`
id             () int64            the sample's id in the index
=============  ==================  ==================================================

Augmentations (``augment=True``) are photometric only, on the RGB picture: mild
colour jitter, Gaussian blur and noise (:func:`img2prog.render.scene.degrade`), drawn
from torch's generator so that ``DataLoader`` workers and ``torch.manual_seed``
control them; the geometry (depth, normals, mask, K, voxels) is never changed.
``program`` text is available from :meth:`RenderedDataset.program`.
"""
from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np
import torch
from torch.utils.data import Dataset

from img2prog.core import constants as C
from img2prog.core.errors import Img2ProgError, InputError

__all__ = ["RenderedDataset", "load_sample", "refuse_test_set", "VOXEL_FRAMES", "TEST_SEED"]

VOXEL_FRAMES = ("canonical", "view", "both")
TEST_SEED = C.RENDER_TEST_SEED


def refuse_test_set(root: str | os.PathLike) -> None:
    """Raise :class:`InputError` if ``root`` is a rendered set of seed :data:`TEST_SEED`
    or of the Pix3D test half (what every trainer calls on every set it is given)."""
    path = Path(root) / "dataset.json"
    try:
        config = json.loads(path.read_text())["config"]
        seed = config["seed"]
    except (OSError, ValueError, KeyError, TypeError):
        raise InputError(f"{root}: not a rendered set (no readable dataset.json)") from None
    if seed == TEST_SEED:
        raise InputError(f"{root}: a seed-{TEST_SEED} set is the held-out test set; train and validate on other seeds")
    if config.get("pix3d_half") == "test":
        raise InputError(f"{root}: a set of the Pix3D test half is for evaluation only; train on the train half")


def _imread(path: Path) -> np.ndarray:
    import cv2

    img = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if img is None:
        raise InputError(f"{path}: missing or not a readable PNG")
    return np.ascontiguousarray(img[..., ::-1]) if img.ndim == 3 else img


def load_sample(root: str | os.PathLike, entry: dict, *, meta: dict | None = None) -> dict:
    """One sample of a set as numpy arrays (decoded, not augmented).

    Returns a dict with ``rgb`` (S, S, 3) uint8, ``depth`` (S, S) float32, ``normal``
    (S, S, 3) float32, ``mask`` (S, S) bool, ``voxels`` and ``view_voxels``
    (32, 32, 32) bool, ``K`` (3, 3), ``extrinsics`` (4, 4), ``camera`` (the meta of
    the view) and ``entry``.
    """
    from img2prog.render.scene import decode_depth, decode_normals

    root = Path(root)
    if meta is None:
        meta = _read_json(root / entry["meta"])
    view = meta["views"][entry["view"]]
    mask = _imread(root / entry["mask"]) > 0
    depth = decode_depth(_imread(root / entry["depth"]), meta.get("depth_scale", C.RENDER_DEPTH_SCALE))
    normal = decode_normals(_imread(root / entry["normal"]), mask)
    vv = np.load(root / entry["view_voxels"], mmap_mode="r")
    return {
        "rgb": _imread(root / entry["rgb"]), "depth": depth, "normal": normal, "mask": mask,
        "voxels": np.load(root / entry["voxels"]), "view_voxels": np.asarray(vv[entry["view"]]),
        "K": np.asarray(view["camera"]["K"]), "extrinsics": np.asarray(view["camera"]["extrinsics_cv"]),
        "camera": view["camera"], "entry": entry,
    }


def _read_json(path: Path) -> dict:
    try:
        return json.loads(Path(path).read_text())
    except FileNotFoundError:
        raise InputError(f"{path}: missing (the set is incomplete; run render-dataset again to resume)") from None
    except (OSError, ValueError) as e:
        raise InputError(f"{path}: unreadable ({e.__class__.__name__})") from None


class RenderedDataset(Dataset):
    """The samples of a rendered set (see the module doc for the items).

    Args:
        root: the set folder (holds ``dataset.json`` and ``index.jsonl``).
        augment: photometric augmentations of the RGB picture on (True) or off.
        voxel_frame: ``"canonical"`` (program frame), ``"view"`` (rotated into the
            view's frame) or ``"both"`` (``voxels`` canonical + ``view_voxels``).
        categories: keep only these categories (default all of the set).
        strength: scale of the augmentations (1 = mild).
    """

    def __init__(self, root: str | os.PathLike, *, augment: bool = False, voxel_frame: str = "canonical",
                 categories=None, strength: float = 1.0):
        from img2prog.data.sampling import CATEGORIES
        from img2prog.render.dataset import read_index

        if voxel_frame not in VOXEL_FRAMES:
            raise Img2ProgError(f"voxel_frame: expected one of {', '.join(VOXEL_FRAMES)}, got {voxel_frame!r}")
        self.root = Path(root)
        self.entries = read_index(self.root)
        if categories is not None:
            cats = [categories] if isinstance(categories, str) else list(categories)
            unknown = [c for c in cats if c not in CATEGORIES]
            if unknown:
                raise Img2ProgError(f"unknown category {unknown[0]!r}: expected one of {', '.join(CATEGORIES)}")
            self.entries = [e for e in self.entries if e["category"] in cats]
        self.augment = bool(augment)
        self.voxel_frame = voxel_frame
        self.strength = float(strength)
        self.config = _read_json(self.root / "dataset.json")
        self._meta: dict[str, dict] = {}
        self._categories = CATEGORIES

    def __len__(self) -> int:
        return len(self.entries)

    def _meta_of(self, entry: dict) -> dict:
        key = entry["meta"]
        if key not in self._meta:
            if len(self._meta) > 256:
                self._meta.clear()
            self._meta[key] = _read_json(self.root / key)
        return self._meta[key]

    def program(self, k: int) -> str:
        """The program text of sample ``k`` (a Pix3D sample has none: InputError)."""
        entry = self.entries[k]
        if entry.get("program") is None:
            raise InputError(f"{self.root}: sample {entry['id']} is Pix3D model {entry.get('pix3d_model')!r}, "
                             "which has no program: expected a template sample")
        path = self.root / entry["program"]
        try:
            return path.read_text()
        except OSError:
            raise InputError(f"{path}: missing or unreadable") from None

    def __getitem__(self, k: int) -> dict:
        if not -len(self) <= k < len(self):
            raise IndexError(f"sample {k} out of range (the set has {len(self)})")
        entry = self.entries[k]
        s = load_sample(self.root, entry, meta=self._meta_of(entry))
        rgb = s["rgb"]
        if self.augment:
            from img2prog.render.scene import degrade

            seed = int(torch.randint(0, 2 ** 62, (), dtype=torch.int64))
            rgb = degrade(rgb, np.random.default_rng(seed), strength=self.strength)
        out = {
            "rgb": torch.from_numpy(np.ascontiguousarray(rgb.transpose(2, 0, 1))).float().div_(255.0),
            "depth": torch.from_numpy(s["depth"])[None],
            "normal": torch.from_numpy(np.ascontiguousarray(s["normal"].transpose(2, 0, 1))),
            "mask": torch.from_numpy(s["mask"].astype(np.float32))[None],
            "K": torch.from_numpy(s["K"].astype(np.float32)),
            "extrinsics": torch.from_numpy(s["extrinsics"].astype(np.float32)),
            "category": torch.tensor(self._categories.index(entry["category"]), dtype=torch.int64),
            "id": torch.tensor(int(entry["id"]), dtype=torch.int64),
        }
        canonical = torch.from_numpy(s["voxels"].astype(np.float32))[None]
        view = torch.from_numpy(s["view_voxels"].astype(np.float32))[None]
        if self.voxel_frame == "canonical":
            out["voxels"] = canonical
        elif self.voxel_frame == "view":
            out["voxels"] = view
        else:
            out["voxels"], out["view_voxels"] = canonical, view
        return out
