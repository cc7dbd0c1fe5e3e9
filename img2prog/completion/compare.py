"""Raw against program-completed voxels over many photos (``img2prog compare``).

Each rendered view of a set (its mask given, as a photo with a mask) or each Pix3D
entry (its mask and bbox; Pix3D, Sun et al., CVPR 2018, CC BY 4.0) goes through the
``photo`` path (:mod:`img2prog.completion.photo`), the networks loaded once and run on
batches, and both the raw voxels and the completed program's execution are scored
against the truth: the set's canonical voxels (IoU at 0.5 in the program frame) or the
entry's ``voxel.mat`` (the Pix3D protocol of :func:`img2prog.reconstruct.pix3d_scores`:
each grid cropped to its box and resampled; the raw grid's threshold searched over the
set, the completed one is binary).  CD and EMD follow the same protocol (marching
cubes at 0.1, 1,024 points, normalised); stable and connected as
:mod:`img2prog.metrics.shape` defines them.

Writes ``compare.json``, ``report.md`` and ``report.html`` (:mod:`img2prog.completion.report`)
and the pictures under ``pictures/``.  Resumable: ``compare-progress.jsonl`` holds a
run key and one line per input scored; ``--resume`` keeps those lines and goes on.
"""
from __future__ import annotations

import hashlib
import json
import os
from pathlib import Path

import numpy as np

from img2prog.core import constants as C
from img2prog.core.errors import InputError

__all__ = ["compare_renders", "compare_pix3d", "compare_items", "render_items", "pix3d_item", "PROGRESS_FILE"]

PROGRESS_FILE = "compare-progress.jsonl"
PIX3D = "Pix3D (Sun et al., CVPR 2018), CC BY 4.0"
_PICTURE = 128  # side of each picture in the report


def render_items(root: Path, count: int | None = None) -> list[dict]:
    """The first ``count`` views of a rendered set (all without it) as items of
    :func:`compare_items` (their masks given, scored in the program frame)."""
    from img2prog.data.rendered import RenderedDataset

    ds = RenderedDataset(root)
    entries = ds.entries if count is None else ds.entries[:count]
    if not entries:
        raise InputError(f"{root}: the rendered set holds no samples")
    return [{"name": f"{e['category']}/{Path(e['meta']).parent.name}/v{int(e['view']):02d}", "category": e["category"],
             "entry": e, "ds": ds, "load": _load_render, "protocol": False} for e in entries]


def _load_render(item: dict) -> tuple[dict, np.ndarray]:
    from img2prog.data.rendered import load_sample

    ds, e = item["ds"], item["entry"]
    s = load_sample(ds.root, e, meta=ds._meta_of(e))
    return {"image": s["rgb"], "mask": s["mask"]}, np.asarray(s["voxels"], bool)


def _load_pix3d(item: dict) -> tuple[dict, np.ndarray | None]:
    from img2prog.io.voxels import load_shape

    e = item["entry"]
    truth = load_shape(e.voxel).astype(np.float32) if e.voxel is not None and Path(e.voxel).is_file() else None
    return {"image": e.img, "mask": e.mask, "bbox": e.bbox}, truth


def _run_key(models, source: str, kind: str, names: list[str]) -> str:
    from img2prog.inference import model_digest

    h = hashlib.sha256(json.dumps({"source": str(Path(source).resolve()), "kind": kind, "names": names,
                                   "levels": C.COMPLETION_INPUT_LEVELS}).encode())
    for net in (models.stage.sketch, models.stage.head, models.completion, models.viewpoint):
        if net is not None:
            h.update(model_digest(net).encode())
    return h.hexdigest()


def _png(img: np.ndarray) -> bytes:
    import cv2

    ok, buf = cv2.imencode(".png", np.ascontiguousarray(img[..., ::-1]))
    if not ok:
        raise InputError("could not encode a picture as PNG")
    return buf.tobytes()


def _pictures(rec: dict, done: dict, truth: np.ndarray | None) -> dict[str, bytes]:
    import cv2

    from img2prog.completion.photo import _outline_picture
    from img2prog.vis.voxels import render_voxels

    S = _PICTURE
    blank = np.full((S, S, 3), 255, np.uint8)

    def shape(v):
        v = np.asarray(v) >= 0.5
        return render_voxels(v, size=S) if v.any() else blank

    crop = cv2.resize(rec["crop"], (S, S), interpolation=cv2.INTER_AREA)
    outline = done.get("outline")
    if outline is not None:
        outline = cv2.resize(outline.astype(np.uint8), (S, S), interpolation=cv2.INTER_NEAREST)
    pics = {"photo": _outline_picture(crop, outline), "raw": shape(rec["voxels"]), "completed": shape(done["completed"])}
    if truth is not None:
        from img2prog.reconstruct import protocol_grid

        t = truth if truth.shape[0] == C.GRID_SIZE else protocol_grid(truth)
        pics["truth"] = shape(t) if t is not None else blank
    return {k: _png(v) for k, v in pics.items()}


def _plausibility(v: np.ndarray) -> dict:
    from img2prog.metrics.shape import is_connected, is_stable

    v = np.asarray(v) >= 0.5
    return {"stable": bool(v.any() and is_stable(v)), "connected": bool(v.any() and is_connected(v))}


def _shape_scores(truth: np.ndarray, pred: np.ndarray, *, protocol: bool, threshold: float = 0.5) -> dict:
    """IoU, CD, EMD of ``pred`` against ``truth`` (program frame, or the Pix3D protocol)."""
    from img2prog.metrics.shape import chamfer_distance, emd, iou
    from img2prog.reconstruct import protocol_grid

    pred = np.asarray(pred, np.float32)
    if protocol:
        g, q = protocol_grid(truth), protocol_grid(pred, threshold=threshold)
        i = 0.0 if g is None or q is None else iou(g, q)
    else:
        i = iou(np.asarray(truth) >= 0.5, pred >= threshold)
    ok = bool((pred >= C.PIX3D_MC_LEVEL).any()) and bool(np.asarray(truth).any())
    lv = C.PIX3D_MC_LEVEL
    return {"iou": float(i), "chamfer": chamfer_distance(truth, pred, level=lv) if ok else None,
            "emd": emd(truth, pred, level=lv) if ok else None}


def _score_job(job) -> tuple[dict, dict]:
    """(truth, raw probabilities, completed, protocol) -> the raw and completed scores."""
    truth, raw_p, comp, protocol = job
    raw = {**(_shape_scores(truth, raw_p, protocol=protocol) if truth is not None else {}), **_plausibility(raw_p)}
    done = {**(_shape_scores(truth, comp, protocol=protocol) if truth is not None else {}), **_plausibility(comp)}
    return raw, done


def compare_items(models, items: list[dict], out: str | os.PathLike, *, kind: str, source: str, batch: int = 32,
                  workers: int = 0, resume: bool = False, progress: bool = True, log=None,
                  attribution: str | None = None) -> dict:
    """Score ``items`` (dicts with ``name``, ``category``, ``load`` -- a callable of the
    item returning the photo's ``{"image", "mask", "bbox"}`` and its true voxels or None
    -- and ``protocol``: the Pix3D protocol, or IoU at 0.5 in the program frame) and
    write the report into ``out``; returns the result (``compare.json``).  The scores
    are computed by ``workers`` processes (0: one per core; 1: in this one)."""
    from tqdm import tqdm

    from img2prog.completion.photo import complete_reconstructions
    from img2prog.completion.report import summarize, write_report
    from img2prog.dsl.encoding import from_blocks
    from img2prog.dsl.text import format_program
    from img2prog.io.atomic import atomic_write_bytes, atomic_write_text, ensure_folder
    from img2prog.io.progress import append_log, read_log, start_log
    from img2prog.reconstruct import prepare_photo, reconstruct_prepared

    out = ensure_folder(out)
    names = [it["name"] for it in items]
    if len(set(names)) != len(names):
        raise InputError(f"{source}: two inputs share a name; expected one entry per photo")
    key = _run_key(models, source, kind, names)
    log_path = out / PROGRESS_FILE
    rows = []
    if resume:
        rows = read_log(log_path, key, command="img2prog compare", valid=lambda r: r.get("name") in names,
                        differs="a comparison of other inputs or weights") or []
        rows = rows[:len(items)]
        if log is not None and rows:
            log(f"resuming {out}: {len(rows)} of {len(items)} input(s) done")
    if not rows:
        start_log(log_path, key)
    done_names = {r["name"] for r in rows}
    todo = [it for it in items if it["name"] not in done_names]
    bar = tqdm(total=len(items), initial=len(rows), desc="compare", unit="photo", disable=not progress,
               dynamic_ncols=True)
    workers = max(1, min(workers if workers else (os.cpu_count() or 1), len(todo)))
    pool = None
    if workers > 1:
        import multiprocessing as mp
        from concurrent.futures import ProcessPoolExecutor

        pool = ProcessPoolExecutor(workers, mp_context=mp.get_context("spawn"))

    def pool_map(fn, jobs):
        return list(map(fn, jobs)) if pool is None else list(pool.map(fn, jobs))
    for s in range(0, len(todo), batch):
        chunk = todo[s:s + batch]
        loaded = [it["load"](it) for it in chunk]
        jobs, pending = [], []
        prepared = [prepare_photo(models.stage, a["image"], mask=a.get("mask"), bbox=a.get("bbox")) for a, _ in loaded]
        recs = reconstruct_prepared(models.stage, prepared)
        dones = complete_reconstructions(models, recs)
        for it, (_, truth), rec, done in zip(chunk, loaded, recs, dones):
            row = {"name": it["name"], "category": it["category"], "mask_source": rec["mask_source"],
                   "silhouette_iou": done["silhouette_iou"], "raw_silhouette_iou": done["raw_silhouette_iou"],
                   "chosen": done["chosen"], "program": format_program(from_blocks(done["blocks"].numpy()))}
            raw_p = _at_grid(rec["voxels"], models.completion.cfg.grid)  # scored on the completed program's grid
            comp = np.asarray(done["completed"], np.float32)
            protocol = it["protocol"]
            jobs.append((truth, raw_p, comp, protocol))
            if protocol:  # the raw grid's threshold is searched over the set at the end: keep its probabilities
                np.save(_raw_path(out, it["name"]), raw_p.astype(np.float16))
            pics = _pictures(rec, done, truth)
            folder = ensure_folder(out / "pictures" / it["name"])
            for k, v in pics.items():
                atomic_write_bytes(folder / f"{k}.png", v)
            row["pictures"] = {k: f"pictures/{it['name']}/{k}.png" for k in pics}
            pending.append(row)
        # the scores (EMD's assignment is most of a photo's time) in parallel, then logged in order
        for row, (raw_s, comp_s) in zip(pending, pool_map(_score_job, jobs)):
            row["raw"], row["completed"] = raw_s, comp_s
            append_log(log_path, row)
            rows.append(row)
            bar.update(1)
    bar.close()
    if pool is not None:
        pool.shutdown()
    _pix3d_protocol(rows, items, out)
    for r in rows:
        ri, ci = r["raw"].get("iou"), r["completed"].get("iou")
        r["gain"] = None if ri is None or ci is None else ci - ri
    result = {"source": str(source), "kind": kind, "attribution": attribution, **summarize(rows), "inputs": rows}
    atomic_write_text(out / "compare.json", json.dumps(result, indent=1) + "\n")
    pictures = {}
    for r in rows:
        pictures[r["name"]] = {k: (out / p).read_bytes() for k, p in r["pictures"].items() if (out / p).is_file()}
    write_report(result, out, pictures)
    return result


def _at_grid(prob, n: int) -> np.ndarray:
    """Raw probabilities (N, N, N) max-pooled to ``n``^3 (a head finer than the program grid)."""
    import torch

    from img2prog.models.sketch import pool_to_grid

    return pool_to_grid(torch.from_numpy(np.asarray(prob, np.float32))[None], grid=n)[0].numpy()


def _raw_path(out: Path, name: str) -> Path:
    from img2prog.io.atomic import ensure_folder

    return ensure_folder(out / "pictures" / name) / "raw_prob.npy"


def _pix3d_protocol(rows: list[dict], items: list[dict], out: Path) -> None:
    """The Pix3D protocol's IoU of the raw grids scored by it: one threshold for all of
    them, the best mean IoU in 0.01..0.50 (:func:`img2prog.reconstruct.pix3d_scores`)."""
    from img2prog.reconstruct import pix3d_scores

    by_name = {it["name"]: it for it in items}
    scored = [r for r in rows if "iou" in r["raw"] and by_name[r["name"]]["protocol"]]
    if not scored:
        return
    preds = [np.load(_raw_path(out, r["name"])).astype(np.float32) for r in scored]
    truths = [by_name[r["name"]]["load"](by_name[r["name"]])[1] for r in scored]
    sc = pix3d_scores(preds, truths)
    for r, s in zip(scored, sc["per_shape"]):
        r["raw"]["iou"] = float(s["iou"])
        r["raw"]["threshold"] = sc["threshold"]


def compare_renders(models, root: str | os.PathLike, out: str | os.PathLike, *, count: int | None = None,
                    batch: int = 32, workers: int = 0, resume: bool = False, progress: bool = True, log=None) -> dict:
    """Every view of a rendered set (its mask given) through ``photo``, raw and completed
    scored against the set's canonical voxels; writes the report into ``out``."""
    root = Path(root)
    if not (root / "dataset.json").is_file():
        raise InputError(f"--renders {root}: not a rendered set (no dataset.json; make one with img2prog render-dataset)")
    items = render_items(root, count)
    return compare_items(models, items, out, kind="renders", source=str(root), batch=batch, workers=workers,
                         resume=resume, progress=progress, log=log)


def compare_pix3d(models, json_path: str | os.PathLike, out: str | os.PathLike, *, batch: int = 32,
                  workers: int = 0, resume: bool = False, progress: bool = True, log=None) -> dict:
    """Every entry of a ``pix3d.json`` (its mask and bbox) through ``photo``, raw and
    completed scored against its ``voxel.mat`` under the Pix3D protocol."""
    from img2prog.io.voxels import load_pix3d_entries

    entries = load_pix3d_entries(json_path)
    if not entries:
        raise InputError(f"{json_path}: no entries")
    items = [pix3d_item(e) for e in entries]
    return compare_items(models, items, out, kind="pix3d", source=str(json_path), batch=batch, workers=workers,
                         resume=resume, progress=progress, log=log, attribution=PIX3D)


def pix3d_item(entry) -> dict:
    """A Pix3D entry (:class:`img2prog.io.voxels.Pix3DEntry`) as an item of :func:`compare_items`."""
    return {"name": f"{entry.category}/{Path(entry.img).stem}", "category": entry.category, "entry": entry,
            "load": _load_pix3d, "protocol": True}
