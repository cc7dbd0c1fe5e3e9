"""Photo -> program: the image stage's raw voxels completed by a shape program
(``img2prog photo``; ``img2prog compare`` runs the same on many photos in batches).

1. The image stage (:mod:`img2prog.reconstruct`): crop, 2.5D sketch, raw voxels.
2. Candidates: the completion generator (:mod:`img2prog.completion.training`) decodes
   the raw probabilities, and the raw grid thresholded at a few levels
   (``C.COMPLETION_INPUT_LEVELS``); each decoding is a program.
3. A camera for the crop: the viewpoint head's likeliest azimuths, fitted to the
   silhouette with the raw voxels (:func:`img2prog.completion.evidence.fit_camera`).
4. Each candidate's execution is scored on the photo's evidence
   (:func:`~img2prog.completion.evidence.evidence_scores`: the silhouette and depth
   reprojected through that camera, the confident raw voxels, plausibility); the best
   is the completed program.
"""
from __future__ import annotations

import os
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch

from img2prog.core import constants as C
from img2prog.core.errors import InputError

__all__ = ["PhotoModels", "complete_reconstructions", "run_photo", "write_photo", "summary_picture"]


@dataclass
class PhotoModels:
    """Every network ``photo`` runs, loaded once (:meth:`load`)."""

    stage: Any  # img2prog.reconstruct.ImageStage
    completion: Any  # img2prog.models.generator.ProgramGenerator
    viewpoint: Any  # img2prog.completion.viewpoint.ViewpointHead, or None
    device: torch.device

    @classmethod
    def load(cls, *, sketch_weights=None, voxel_weights=None, completion_weights=None, viewpoint_weights=None,
             device=None) -> "PhotoModels":
        """From checkpoints (default: the weights shipped in the package)."""
        from img2prog.inference import load_generator, shipped_weights
        from img2prog.reconstruct import ImageStage

        dev = torch.device(device or "cpu")
        stage = ImageStage.load(sketch_weights, voxel_weights, device=dev)
        completion = load_generator(completion_weights or shipped_weights("completion"), device=dev)
        if stage.head.cfg.grid % completion.cfg.grid or completion.cfg.grid > stage.head.cfg.grid:
            raise InputError(f"the completion generator reads {completion.cfg.grid}^3 grids, the voxel head writes "
                             f"{stage.head.cfg.grid}^3: use a matching pair of weights (the head's grid a multiple "
                             "of the generator's)")
        vp_path = Path(viewpoint_weights) if viewpoint_weights else shipped_weights("viewpoint")
        viewpoint = None
        if viewpoint_weights or vp_path.is_file():
            from img2prog.completion.viewpoint import load_viewpoint

            viewpoint = load_viewpoint(vp_path, device=dev)
        return cls(stage, completion, viewpoint, dev)


def _candidate_inputs(prob: torch.Tensor) -> torch.Tensor:
    """``(B, N, N, N)`` raw probabilities -> ``(B, L, 1, N, N, N)``: the probabilities
    themselves, then the grid on from each level of ``C.COMPLETION_INPUT_LEVELS``."""
    views = [prob] + [(prob >= t).float() for t in C.COMPLETION_INPUT_LEVELS]
    return torch.stack(views, 1).unsqueeze(2)


@torch.no_grad()
def complete_reconstructions(models: PhotoModels, recs: list[dict], *, evidence: bool = True) -> list[dict]:
    """Raw reconstructions (:func:`img2prog.reconstruct.reconstruct_prepared`) -> the
    completed program of each.

    Returns per photo: ``blocks (K, 3, 8)`` int64, ``completed (N, N, N)`` bool, ``camera``
    (:class:`~img2prog.completion.evidence.ViewCamera` or None), ``silhouette_iou`` of the
    completed program against the crop's silhouette (and that of the raw voxels),
    ``candidates`` (each candidate's scores and which was chosen) and ``seconds``.
    Without ``evidence`` the first candidate (the raw probabilities decoded) is taken.
    """
    from img2prog.completion.evidence import combined_score, evidence_scores, project, silhouette_iou
    from img2prog.executor.symbolic import execute
    from img2prog.metrics.shape import is_connected, is_stable

    if not recs:
        return []
    dev = models.device
    N = models.completion.cfg.grid
    t0 = time.perf_counter()
    from img2prog.models.sketch import pool_to_grid

    # a head finer than the program grid: its probabilities max-pooled to it
    prob = pool_to_grid(torch.from_numpy(np.stack([np.asarray(r["voxels"], np.float32) for r in recs])).to(dev),
                        grid=N)
    B = len(recs)
    inputs = _candidate_inputs(prob)  # (B, L, 1, N, N, N)
    L = inputs.shape[1] if evidence else 1
    blocks_shape = (models.completion.cfg.blocks, C.NUM_STEPS, C.ROW_WIDTH)
    blocks = models.completion.infer(inputs[:, :L].reshape(B * L, 1, N, N, N))["blocks"].view(B, L, *blocks_shape)
    if evidence and C.COMPLETION_POLISH_ROUNDS:
        # each decoding fitted to the raw grid with every part kept: faces move onto what
        # the voxel head saw, the parts it missed stay where the program put them
        from img2prog.search import polish_programs

        raw = (prob >= 0.5).repeat_interleave(L, 0)
        fitted = polish_programs(raw, blocks.reshape(B * L, *blocks_shape), rounds=C.COMPLETION_POLISH_ROUNDS,
                                 drops=False).view(B, L, *blocks_shape)
        blocks = torch.cat([blocks, fitted], 1)
        L = 2 * L
    drawn = execute(blocks.reshape(B * L, *blocks_shape), size=N).view(B, L, N, N, N)
    t_decode = time.perf_counter() - t0
    cams, t_cams = _cameras(models, recs, prob) if evidence else ([None] * B, 0.0)
    out = []
    for b, r in enumerate(recs):
        t1 = time.perf_counter()
        cam = cams[b]
        rows = []
        pick = 0
        sil = torch.from_numpy(np.asarray(r["silhouette"], bool)).to(dev)
        if cam is not None:
            sc = evidence_scores(drawn[b], cam, silhouette=sil, depth=torch.from_numpy(
                np.asarray(r["depth"], np.float32) * np.asarray(r["silhouette"], np.float32)).to(dev),
                raw_prob=prob[b])
            total = combined_score(sc)
            # the implausibility penalty, checked best first: stability costs a hull test
            # per shape, and the first candidate is plausible almost always
            plausible = [None] * L
            while plausible[pick := int(total.argmax())] is None:
                d = drawn[b, pick].cpu().numpy()
                plausible[pick] = bool(d.any()) and is_connected(d) and is_stable(d)
                total[pick] -= C.EVIDENCE_WEIGHTS["implausible"] * (not plausible[pick])
            rows = [{"input": _input_name(k), "score": float(total[k]), "plausible": plausible[k],
                     **{key: float(v[k]) for key, v in sc.items()}} for k in range(L)]
        completed = drawn[b, pick]
        info = {"blocks": blocks[b, pick].cpu(), "completed": completed.cpu().numpy(), "camera": cam,
                "chosen": _input_name(pick), "candidates": rows,
                "seconds": {"decode": t_decode / B, "camera": t_cams / B, "evidence": time.perf_counter() - t1}}
        if cam is not None:
            proj = project(torch.stack([completed, prob[b] >= 0.5]), cam, size=sil.shape[-1])["silhouette"]
            ious = silhouette_iou(proj, sil[None])
            info.update(silhouette_iou=float(ious[0]), raw_silhouette_iou=float(ious[1]), outline=proj[0].cpu().numpy())
        else:
            info.update(silhouette_iou=None, raw_silhouette_iou=None, outline=None)
        out.append(info)
    return out


def _input_name(k: int) -> str:
    """What candidate ``k`` decoded (and whether it was then fitted to the raw grid)."""
    n = 1 + len(C.COMPLETION_INPUT_LEVELS)
    base = "probabilities" if k % n == 0 else f"raw >= {C.COMPLETION_INPUT_LEVELS[k % n - 1]:g}"
    return base + (", fitted" if k >= n else "")


def _cameras(models: PhotoModels, recs: list[dict], prob: torch.Tensor) -> tuple[list, float]:
    """The crop camera of each photo: the viewpoint head's likeliest azimuths (all of
    them without a head), fitted to the silhouette with the raw voxels; None where the
    raw grid is empty; and the seconds it took."""
    from img2prog.completion.evidence import fit_camera

    t0 = time.perf_counter()
    priors = [None] * len(recs)
    if models.viewpoint is not None:
        from img2prog.data.image_batches import relative_depth
        from img2prog.models.sketch import sketch_to_voxel_input

        d = torch.from_numpy(np.stack([r["depth"] for r in recs]).astype(np.float32))[:, None]
        m = torch.from_numpy(np.stack([r["silhouette"] for r in recs]).astype(bool))[:, None]
        n = torch.from_numpy(np.stack([r["normal"] for r in recs]).astype(np.float32))
        x = sketch_to_voxel_input(relative_depth(d, m), n, m).to(models.device)
        pred = models.viewpoint.predict(x)
        k = min(C.VIEWPOINT_TOP_AZIMUTHS, pred["azimuth_prob"].shape[1])
        top = pred["azimuth_prob"].topk(k, dim=1)
        az = pred["azimuths_deg"]
        priors = [(az[top.indices[b]].tolist(), top.values[b].tolist()) for b in range(len(recs))]
    cams = []
    for b, r in enumerate(recs):
        occ = prob[b] >= 0.5
        sil = torch.from_numpy(np.asarray(r["silhouette"], bool)).to(models.device)
        if not bool(occ.any()) or not bool(sil.any()):
            cams.append(None)
            continue
        azs, ws = priors[b] if priors[b] is not None else (None, None)
        cam, _ = fit_camera(prob[b], sil, azimuths=azs, weights=ws)
        cams.append(cam)
    return cams, time.perf_counter() - t0


def run_photo(models: PhotoModels, image: str | os.PathLike | np.ndarray, *, mask=None, bbox=None) -> dict:
    """One photo through the whole path: the reconstruction (:func:`img2prog.reconstruct.reconstruct_photo`'s
    keys) and its completion (:func:`complete_reconstructions`' keys), with ``seconds``
    per stage."""
    from img2prog.reconstruct import prepare_photo, reconstruct_prepared

    t0 = time.perf_counter()
    prepared = prepare_photo(models.stage, image, mask=mask, bbox=bbox)
    rec = reconstruct_prepared(models.stage, [prepared])[0]
    t1 = time.perf_counter()
    done = complete_reconstructions(models, [rec])[0]
    seconds = {"image_stage": t1 - t0, **done.pop("seconds")}
    return {**rec, **done, "seconds": seconds}


def _outline_picture(crop: np.ndarray, outline: np.ndarray | None) -> np.ndarray:
    """The completed program's silhouette outline drawn over the crop."""
    import cv2

    pic = np.ascontiguousarray(crop.copy())
    if outline is not None and outline.any():
        contours, _ = cv2.findContours(outline.astype(np.uint8), cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
        cv2.drawContours(pic, contours, -1, (255, 40, 40), 1)
    return pic


def summary_picture(result: dict, *, tile: int = 256, title: str | None = None) -> np.ndarray:
    """crop | depth | normals | silhouette | raw | completed | outline over the photo, one row."""
    import cv2

    from img2prog.reconstruct import sketch_tiles
    from img2prog.vis.voxels import render_grid, render_voxels

    tiles, names = sketch_tiles(result, tile=tile, title=title)
    blank = np.full((tile, tile, 3), 255, np.uint8)
    raw = np.asarray(result["voxels"]) >= 0.5
    tiles.append(render_voxels(raw, size=tile) if raw.any() else blank)
    tiles.append(render_voxels(result["completed"], size=tile) if result["completed"].any() else blank)
    over = _outline_picture(cv2.resize(result["crop"], (tile, tile), interpolation=cv2.INTER_AREA),
                            None if result.get("outline") is None else
                            cv2.resize(result["outline"].astype(np.uint8), (tile, tile), interpolation=cv2.INTER_NEAREST))
    tiles.append(over)
    sil_iou = result.get("silhouette_iou")
    names += ["raw voxels", "completed (program)",
              "outline" + ("" if sil_iou is None else f" (silhouette IoU {sil_iou:.2f})")]
    return render_grid(tiles, titles=names, cols=7)


def write_photo(result: dict, out: str | os.PathLike, *, extra: dict | None = None) -> dict:
    """Write ``program.prog``, ``raw.npz`` (``voxels`` bool at 0.5 and ``prob`` float32, program
    frame), ``completed.npz`` (``voxels``: the program's execution), ``raw.obj``,
    ``completed.obj``, ``summary.png`` and ``info.json`` into ``out`` (each file written
    to a temporary name, then renamed); returns the info."""
    import json

    from img2prog.dsl.encoding import from_blocks
    from img2prog.dsl.text import format_program
    from img2prog.executor.mesh import export_mesh, primitives_to_mesh, voxels_to_mesh
    from img2prog.executor.symbolic import unroll
    from img2prog.io.atomic import atomic_path, atomic_write_text, ensure_folder
    from img2prog.vis.voxels import save_png

    out = ensure_folder(out)
    extra = dict(extra or {})
    prog = from_blocks(np.asarray(result["blocks"]))
    atomic_write_text(out / "program.prog", format_program(prog) + "\n")
    raw = np.asarray(result["voxels"]) >= 0.5
    for name, arrays in (("raw.npz", {"voxels": raw, "prob": np.asarray(result["voxels"], np.float32)}),
                         ("completed.npz", {"voxels": np.asarray(result["completed"], bool)})):
        with atomic_path(out / name) as tmp:
            with open(tmp, "wb") as f:
                np.savez_compressed(f, **arrays)
    meshes = {}
    if raw.any():
        export_mesh(voxels_to_mesh(raw), out / "raw.obj")
        meshes["raw"] = "raw.obj"
    if np.asarray(result["completed"]).any():
        export_mesh(primitives_to_mesh(unroll(prog)), out / "completed.obj")
        meshes["completed"] = "completed.obj"
    save_png(out / "summary.png", summary_picture(result, title=extra.get("name")))
    cam = result.get("camera")
    info = {"mask_source": result["mask_source"], "image_size": list(result["image_size"]),
            "crop_box": {"cx": result["box"][0], "cy": result["box"][1], "side": result["box"][2]},
            "camera": None if cam is None else {"model": "orthographic crop camera (img2prog.completion.evidence)",
                                                **cam.to_dict()},
            "evidence": {"silhouette_iou": result.get("silhouette_iou"),
                         "raw_silhouette_iou": result.get("raw_silhouette_iou"),
                         "chosen": result.get("chosen"), "candidates": result.get("candidates", [])},
            "voxels_on": {"raw": int(raw.sum()), "completed": int(np.count_nonzero(result["completed"]))},
            "meshes": meshes, "seconds": result.get("seconds", {}), **extra}
    atomic_write_text(out / "info.json", json.dumps(info, indent=1) + "\n")
    return info
