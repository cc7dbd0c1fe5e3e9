"""Photos -> 2.5D sketches -> voxels in the program frame (``img2prog reconstruct``).

The photo is prepared as MarrNet prepares it: the object mask's bounding box, padded by
:data:`~img2prog.core.constants.CROP_PAD` of its longer side, cropped square and
resized to the networks' size (:mod:`img2prog.io.images`).  Where the mask comes from
is recorded in the output (``mask_source``):

* ``"given"``: ``--mask`` (or a Pix3D entry's mask);
* ``"alpha"``: the photo's own alpha channel, when it is not fully opaque;
* ``"predicted"``: no mask: the sketch estimator runs once on the whole photo
  (letterboxed), its silhouette (threshold 0.3) gives the box, and it runs again on
  that crop; the voxel head then uses the predicted silhouette.

Pix3D (Sun et al., CVPR 2018; CC BY 4.0) photos and annotations are read by
:func:`reconstruct_pix3d`, which also scores the voxels against each entry's
``voxel.mat`` (:func:`pix3d_scores`, the Pix3D protocol of the anchors sheet).
"""
from __future__ import annotations

import json
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch

from img2prog.core import constants as C
from img2prog.core.errors import InputError
from img2prog.core.precision import autocast

__all__ = ["ImageStage", "reconstruct_photo", "prepare_photo", "reconstruct_prepared", "write_reconstruction", "reconstruct_pix3d", "pix3d_scores",
           "protocol_grid"]


@dataclass
class ImageStage:
    """The two image networks, ready to run (see :meth:`load`)."""

    sketch: Any  # img2prog.models.sketch.SketchEstimator
    head: Any  # img2prog.models.sketch.VoxelHead
    device: torch.device

    @classmethod
    def load(cls, sketch_weights=None, voxel_weights=None, *, device=None) -> "ImageStage":
        """From checkpoints (default: the weights shipped in the package)."""
        from img2prog.inference import shipped_weights
        from img2prog.training.image import load_sketch, load_voxel_head

        dev = torch.device(device or "cpu")
        sketch = load_sketch(Path(sketch_weights) if sketch_weights else shipped_weights("sketch"), device=dev)
        head = load_voxel_head(Path(voxel_weights) if voxel_weights else shipped_weights("voxel"), device=dev)
        if sketch.cfg.size != head.cfg.size:
            raise InputError(f"the sketch estimator makes {sketch.cfg.size}px maps, the voxel head takes "
                             f"{head.cfg.size}px: use a matching pair of weights")
        return cls(sketch, head, dev)

    @property
    def size(self) -> int:
        return self.sketch.cfg.size

    @torch.no_grad()
    def sketches(self, rgb: np.ndarray) -> dict[str, np.ndarray]:
        """``(S, S, 3)`` uint8 crop -> ``depth (S, S)``, ``normal (3, S, S)``, ``prob (S, S)``."""
        return {k: v[0] for k, v in self.sketch_batch(np.asarray(rgb)[None]).items()}

    @torch.no_grad()
    def sketch_batch(self, rgb: np.ndarray) -> dict[str, np.ndarray]:
        """``(B, S, S, 3)`` uint8 crops -> ``depth (B, S, S)``, ``normal (B, 3, S, S)``,
        ``prob (B, S, S)``, in one pass of the estimator."""
        from img2prog.training.image import predict_sketch

        x = torch.from_numpy(np.ascontiguousarray(np.asarray(rgb).transpose(0, 3, 1, 2))).float().div(255.0)
        out = predict_sketch(self.sketch, x.to(self.device), bf16=self.device.type == "cpu")
        return {"depth": out["depth"][:, 0].float().cpu().numpy(), "normal": out["normal"].float().cpu().numpy(),
                "prob": out["prob"][:, 0].float().cpu().numpy()}

    @torch.no_grad()
    def voxels(self, depth: np.ndarray, normal: np.ndarray, mask: np.ndarray) -> np.ndarray:
        """A sketch (depth re-centred on ``mask``) -> ``(N, N, N)`` float occupancy probabilities."""
        return self.voxel_batch(np.asarray(depth)[None], np.asarray(normal)[None], np.asarray(mask)[None])[0]

    @torch.no_grad()
    def voxel_batch(self, depth: np.ndarray, normal: np.ndarray, mask: np.ndarray) -> np.ndarray:
        """Sketches ``depth (B, S, S)``, ``normal (B, 3, S, S)``, ``mask (B, S, S)`` ->
        ``(B, N, N, N)`` float occupancy probabilities, in one pass of the head (``N`` its
        grid; the program stage reads a finer head's through
        :func:`~img2prog.models.sketch.pool_to_grid`)."""
        from img2prog.data.image_batches import relative_depth
        from img2prog.models.sketch import sketch_to_voxel_input

        d = torch.from_numpy(np.asarray(depth, np.float32))[:, None]
        m = torch.from_numpy(np.asarray(mask, bool))[:, None]
        x = sketch_to_voxel_input(relative_depth(d, m), torch.from_numpy(np.asarray(normal, np.float32)), m)
        with autocast(self.device, enabled=self.device.type == "cpu"):
            prob = self.head(x.to(self.device)).sigmoid()
        return prob.float().cpu().numpy()


def reconstruct_photo(stage: ImageStage, image: str | os.PathLike | np.ndarray, *,
                      mask: str | os.PathLike | np.ndarray | None = None, bbox=None) -> dict:
    """One photo -> its sketches and voxels.

    Args:
        image: a PNG or JPEG (any size; RGB, RGBA or grey-scale), or an ``(H, W, 3)``
            uint8 array.
        mask: a mask file or an ``(H, W)`` bool array the size of the photo.
        bbox: ``(x0, y0, x1, y1)``: crop this box instead of the mask's (Pix3D's).

    Returns:
        ``crop (S, S, 3) uint8``, ``depth``, ``normal (3, S, S)``, ``prob`` (predicted
        silhouette), ``silhouette (S, S) bool`` (the one the voxel head used),
        ``voxels (N, N, N) float`` probabilities, ``box`` (cx, cy, side) in photo pixels,
        ``mask_source``, ``image_size`` (W, H).
    """
    return reconstruct_prepared(stage, [prepare_photo(stage, image, mask=mask, bbox=bbox)])[0]


def prepare_photo(stage: ImageStage, image: str | os.PathLike | np.ndarray, *,
                  mask: str | os.PathLike | np.ndarray | None = None, bbox=None) -> dict:
    """The crop of a photo the networks see (:func:`reconstruct_photo`'s first step):
    ``crop``, ``silhouette`` (None where it is to be predicted), ``box``,
    ``mask_source``, ``image_size``.  Without a mask or an alpha channel the sketch
    estimator runs here once on the whole photo to find the object."""
    from img2prog.io.images import crop_square, fit_square, mask_bbox, paste_back, read_image, read_mask, square_box

    if isinstance(image, np.ndarray):
        rgb, alpha = np.asarray(image, np.uint8), None
        if rgb.ndim != 3 or rgb.shape[2] != 3:
            raise InputError(f"image: expected an (H, W, 3) uint8 array, got shape {rgb.shape}")
    else:
        rgb, alpha = read_image(image)
    H, W = rgb.shape[:2]
    S = stage.size
    if mask is not None:
        if isinstance(mask, np.ndarray):
            m = np.asarray(mask, bool)
            if m.shape != (H, W):
                raise InputError(f"mask: is {m.shape[1]}x{m.shape[0]} (WxH), the image is {W}x{H}")
            if not m.any():
                raise InputError("mask: empty mask (no foreground pixel)")
        else:
            m = read_mask(mask, shape=(H, W))
        source = "given"
    elif alpha is not None and (alpha < 255).any() and (alpha > 127).any():
        m, source = alpha > 127, "alpha"
    else:  # no mask: find the object with the estimator's own silhouette on the whole photo
        whole, box0 = fit_square(rgb, S, fill="replicate")
        prob0 = stage.sketches(whole)["prob"]
        m = paste_back((prob0 >= C.SILHOUETTE_THRESHOLD).astype(np.uint8), box0, (H, W)) > 0
        if not m.any():
            raise InputError(f"{image}: no object found (the predicted silhouette is empty); give --mask")
        source = "predicted"
    box = square_box(bbox if bbox is not None else mask_bbox(m), pad=C.CROP_PAD)
    crop = crop_square(rgb, box, S, interpolation="area", fill="replicate")
    sil = None if source == "predicted" else crop_square(m, box, S)
    name = "image" if isinstance(image, np.ndarray) else str(image)
    return {"crop": crop, "silhouette": sil, "box": tuple(float(v) for v in box), "mask_source": source,
            "image_size": (W, H), "name": name}


def reconstruct_prepared(stage: ImageStage, prepared: list[dict]) -> list[dict]:
    """Prepared crops (:func:`prepare_photo`) -> :func:`reconstruct_photo`'s results,
    the networks run once on the whole batch."""
    if not prepared:
        return []
    sk = stage.sketch_batch(np.stack([p["crop"] for p in prepared]))
    sils = []
    for k, p in enumerate(prepared):
        sil = p["silhouette"]
        if sil is None:
            sil = sk["prob"][k] >= C.SILHOUETTE_THRESHOLD
            if not sil.any():
                raise InputError(f"{p['name']}: no object found in the crop (the predicted silhouette is empty); "
                                 f"give --mask")
        sils.append(np.asarray(sil, bool))
    vox = stage.voxel_batch(sk["depth"], sk["normal"], np.stack(sils))
    return [{"crop": p["crop"], "depth": sk["depth"][k], "normal": sk["normal"][k], "prob": sk["prob"][k],
             "silhouette": sils[k], "voxels": vox[k], "box": p["box"], "mask_source": p["mask_source"],
             "image_size": p["image_size"]} for k, p in enumerate(prepared)]


def sketch_tiles(result: dict, *, tile: int = 256, title: str | None = None) -> tuple[list, list]:
    """The crop, depth, normals and silhouette of a reconstruction as ``tile`` px pictures,
    and their titles (the first tiles of every summary picture)."""
    import cv2

    from img2prog.vis.maps import depth_picture, mask_picture, normal_picture

    sil = result["silhouette"]
    tiles = [result["crop"], depth_picture(result["depth"], sil), normal_picture(result["normal"], sil),
             mask_picture(sil)]
    tiles = [cv2.resize(np.ascontiguousarray(t), (tile, tile), interpolation=cv2.INTER_NEAREST) for t in tiles]
    return tiles, [title or "photo", "depth", "normals", f"silhouette ({result['mask_source']})"]


def summary_picture(result: dict, *, tile: int = 256, title: str | None = None) -> np.ndarray:
    """photo (the crop) | depth | normals | silhouette | voxels, one row."""
    from img2prog.vis.voxels import render_grid, render_voxels

    tiles, names = sketch_tiles(result, tile=tile, title=title)
    occ = result["voxels"] >= 0.5
    tiles.append(render_voxels(occ) if occ.any() else np.full((tile, tile, 3), 255, np.uint8))
    return render_grid(tiles, titles=names + ["voxels"], cols=5)


def write_reconstruction(result: dict, out: str | os.PathLike, *, extra: dict | None = None) -> dict:
    """Write ``depth.png``, ``normals.png``, ``silhouette.png``, ``voxels.npz`` (key
    ``voxels`` bool, threshold 0.5, program frame; ``prob`` float32, the probabilities
    themselves: what a resumed Pix3D run scores again), ``mesh.obj``,
    ``summary.png`` and ``info.json`` into ``out``; returns the info."""
    from img2prog.executor.mesh import export_mesh, voxels_to_mesh
    from img2prog.io.atomic import atomic_path, atomic_write_text, ensure_folder
    from img2prog.vis.maps import depth_picture, mask_picture, normal_picture
    from img2prog.vis.voxels import save_png

    out = ensure_folder(out)
    sil = result["silhouette"]
    save_png(out / "depth.png", depth_picture(result["depth"], sil))
    save_png(out / "normals.png", normal_picture(result["normal"], sil))
    save_png(out / "silhouette.png", mask_picture(sil))
    occ = result["voxels"] >= 0.5
    with atomic_path(out / "voxels.npz") as tmp:
        with open(tmp, "wb") as f:
            np.savez_compressed(f, voxels=occ, prob=np.asarray(result["voxels"], np.float32))
    if occ.any():
        export_mesh(voxels_to_mesh(occ), out / "mesh.obj")
    save_png(out / "summary.png", summary_picture(result, title=(extra or {}).get("name")))
    info = {"mask_source": result["mask_source"], "image_size": list(result["image_size"]),
            "crop_box": {"cx": result["box"][0], "cy": result["box"][1], "side": result["box"][2]},
            "voxels_on": int(occ.sum()), "mesh": "mesh.obj" if occ.any() else None, **(extra or {})}
    atomic_write_text(out / "info.json", json.dumps(info, indent=1) + "\n")
    return info


# ---------------------------------------------------------------- Pix3D
def protocol_grid(voxels: np.ndarray, *, threshold: float = 0.5, size: int = C.GRID_SIZE) -> np.ndarray | None:
    """The Pix3D protocol's view of a grid: threshold, crop the bounding box, pad to a
    cube and resample to ``size``^3 (grids larger than ``size`` are max-pooled to it
    first, as 128^3 ones are pooled 4x).  None for an empty grid."""
    from img2prog.io.voxels import downsample, normalize_to_frame

    v = np.asarray(voxels, np.float32)
    if v.shape[0] > size:
        v = downsample(v >= threshold, size).astype(np.float32)
        threshold = 0.5
    occ = v >= threshold
    if not occ.any():
        return None
    return normalize_to_frame(occ, size=size, longest=size, margin=0)


def pix3d_scores(preds: list[np.ndarray], targets: list[np.ndarray], *,
                 thresholds=np.arange(0.01, 0.505, 0.01)) -> dict:
    """Pix3D protocol scores of predicted probability grids against true grids (both in
    the program frame): IoU at the threshold with the best mean IoU (searched in
    0.01..0.50), and CD / EMD (marching cubes at 0.1, 1,024 points, normalised).

    Returns ``{"iou", "threshold", "cd", "emd", "per_shape": [{"iou", "cd", "emd"}...]}``.
    """
    from img2prog.metrics.shape import chamfer_distance, emd, iou

    gts = [protocol_grid(t) for t in targets]
    best = (-1.0, 0.5, None)
    for th in thresholds:
        ious = []
        for p, g in zip(preds, gts):
            q = protocol_grid(p, threshold=float(th))
            ious.append(0.0 if q is None or g is None else iou(g, q))
        if np.mean(ious) > best[0]:
            best = (float(np.mean(ious)), float(th), ious)
    rows = []
    for p, t, i in zip(preds, targets, best[2]):
        ok = (np.asarray(p) >= C.PIX3D_MC_LEVEL).any()
        lv = C.PIX3D_MC_LEVEL
        rows.append({"iou": i, "cd": chamfer_distance(t, p, level=lv) if ok else None,
                     "emd": emd(t, p, level=lv) if ok else None})

    def mean(k):
        vals = [r[k] for r in rows if r[k] is not None]
        return float(np.mean(vals)) if vals else None

    return {"iou": best[0], "threshold": best[1], "cd": mean("cd"), "emd": mean("emd"), "per_shape": rows}


PIX3D_PROGRESS_FILE = "reconstruct-progress.json"
"""How many entries ``reconstruct_pix3d`` has written, and under which run key: what
``resume`` continues from."""


def reconstruct_pix3d(stage: ImageStage, json_path: str | os.PathLike, out: str | os.PathLike, *,
                      progress: bool = True, write: bool = True, resume: bool = False, log=None) -> dict:
    """Every entry of a ``pix3d.json``: crop by its bbox, use its mask, reconstruct, and
    score against its ``voxel.mat`` (program frame, :func:`pix3d_scores`).  Writes one
    folder per entry (``out/<category>/<image stem>/``) and ``out/results.json``.

    With ``write``, ``out/reconstruct-progress.json`` counts the entries written so far
    (their folders hold all a score needs: ``voxels.npz``'s probabilities, ``info.json``).
    With ``resume`` too, those entries are read back, not reconstructed again, where the
    run is the same (the same ``pix3d.json`` and weights: a run key over both; another is
    an :class:`~img2prog.core.errors.InputError`), so a killed run ends with what an
    uninterrupted one writes; ``log`` (a callable) hears how many were kept."""
    from tqdm import tqdm

    from img2prog.io.atomic import atomic_write_text
    from img2prog.io.progress import write_progress
    from img2prog.io.voxels import load_shape, load_pix3d_entries

    if resume and not write:
        raise ValueError("reconstruct_pix3d: resume needs write (a resumed run reads back what it wrote)")
    entries = load_pix3d_entries(json_path)
    if not entries:
        raise InputError(f"{json_path}: no entries")
    out = Path(out)
    run_key = _pix3d_run_key(stage, json_path) if write else None
    done = _pix3d_resumed(out / PIX3D_PROGRESS_FILE, run_key, len(entries)) if resume else 0
    if done and log is not None:
        log(f"resuming {out}: {done} of {len(entries)} photo(s) done")
    rows, preds, gts, cats = [], [], [], []
    for i, e in enumerate(tqdm(entries, desc="reconstruct", unit="photo", disable=not progress)):
        name = f"{e.category}/{Path(e.img).stem}"
        res = _written_entry(out / name) if i < done else reconstruct_photo(stage, e.img, mask=e.mask, bbox=e.bbox)
        row = {"name": name, "image": str(e.img), "category": e.category, "mask_source": res["mask_source"],
               "truncated": e.truncated, "occluded": e.occluded}
        if e.voxel is not None and Path(e.voxel).is_file():
            preds.append(res["voxels"])
            gts.append(load_shape(e.voxel).astype(np.float32))
            cats.append(e.category)
            row["scored"] = True
        if write and i >= done:
            write_reconstruction(res, out / name, extra={"name": name, "pix3d": "Pix3D (Sun et al., CVPR 2018), "
                                                                            "CC BY 4.0"})
            write_progress(out / PIX3D_PROGRESS_FILE, run_key, photos=i + 1)  # after the entry's files
        rows.append(row)
    result = {"source": str(json_path), "attribution": "Pix3D (Sun et al., CVPR 2018), CC BY 4.0", "photos": rows}
    if preds:
        sc = pix3d_scores(preds, gts)
        k = 0
        for row in rows:
            if row.get("scored"):
                row.update(sc["per_shape"][k])
                k += 1
        result["all"] = {key: sc[key] for key in ("iou", "threshold", "cd", "emd")} | {"photos": len(preds)}
        result["by_category"] = {}
        for c in sorted(set(cats)):
            sel = [i for i, x in enumerate(cats) if x == c]
            s = pix3d_scores([preds[i] for i in sel], [gts[i] for i in sel])
            result["by_category"][c] = {key: s[key] for key in ("iou", "threshold", "cd", "emd")} | {"photos": len(sel)}
    if write:
        out.mkdir(parents=True, exist_ok=True)
        atomic_write_text(out / "results.json", json.dumps(result, indent=1) + "\n")
    return result


def _pix3d_run_key(stage: ImageStage, json_path) -> str:
    """A hash of what decides ``reconstruct_pix3d``'s output: the ``pix3d.json`` (its
    path and bytes) and both networks' weights."""
    import hashlib

    from img2prog.inference import model_digest

    h = hashlib.sha256(str(Path(json_path).resolve()).encode())
    h.update(Path(json_path).read_bytes())
    h.update(model_digest(stage.sketch).encode())
    return model_digest(stage.head, h)


def _pix3d_resumed(path: Path, key: str, count: int) -> int:
    """How many entries a killed ``reconstruct_pix3d`` recorded in ``path`` under run key
    ``key`` (0 when there is no such file)."""
    from img2prog.io.progress import read_progress

    def valid(state):
        n = state["photos"]
        return isinstance(n, int) and 0 <= n <= count

    state = read_progress(path, key, command="img2prog reconstruct --pix3d", valid=valid,
                          differs="a run of another pix3d.json or other weights")
    return 0 if state is None else state["photos"]


def _written_entry(folder: Path) -> dict:
    """What a resumed Pix3D run needs of an entry written before: its voxel
    probabilities and mask source."""
    try:
        with np.load(folder / "voxels.npz") as z:
            prob = z["prob"]
        info = json.loads((folder / "info.json").read_text())
        source = info["mask_source"]
    except (OSError, ValueError, KeyError, TypeError) as e:
        raise InputError(f"{folder}: recorded as done, but its voxels.npz / info.json cannot be read ({e}); "
                         f"run without --resume to start over")
    if prob.dtype != np.float32 or prob.ndim != 3:
        raise InputError(f"{folder}/voxels.npz: expected float32 (N, N, N) probabilities, got {prob.dtype} "
                         f"{prob.shape}; run without --resume to start over")
    return {"voxels": prob, "mask_source": source}
