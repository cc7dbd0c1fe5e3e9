"""The paper's evaluation on real shapes (``img2prog evaluate real``).

On one half of a Pix3D split (the test half by default; adaptation never reads it), per
Pix3D category and overall: IoU at 0.5 of each program's symbolic execution with its
input, Chamfer distance, EMD, stable, connected (:func:`img2prog.metrics.shape_metrics`),
for

* the network alone (greedy decoding, no search, not settled: the paper's protocol),
  shipped and adapted;
* the default search (the shipped pair; the adapted generator with the shipped second);
* a nearest-neighbour baseline: of ``nn_count`` template shapes of all six categories
  (a seed stream no training draws), the one with the best IoU with each input.

Each row is kept in ``OUT/rows/<variant>.json`` as it is done (with a hash of the weights
and options): ``resume`` skips the rows already there.
"""
from __future__ import annotations

import hashlib
import json
from pathlib import Path

import numpy as np
import torch

from img2prog.core import constants as C
from img2prog.core.errors import InputError

__all__ = ["evaluate_real", "nearest_templates", "NN_SEED", "evaluation_markdown"]

NN_SEED = 71_000_003
"""The template stream of the nearest-neighbour baseline (no trainer draws it)."""

METRICS = ("iou", "chamfer", "emd", "stable", "connected")


def _split_shapes(root: Path, split: str, *, categories=None) -> list[tuple[str, np.ndarray]]:
    from img2prog.io.voxels import load_shape
    from img2prog.render.pix3d import load_split

    train, test = load_split(root)
    names = {"train": train, "test": test}.get(split)
    if names is None:
        raise InputError(f"--split {split!r}: expected train or test")
    names = [n for n in names if categories is None or n.split("/", 1)[0] in categories]
    out = []
    for n in names:
        path = root / "model" / n / "voxel.mat"
        if not path.is_file():
            raise InputError(f"{path}: no such file: expected each model of split.json under {root / 'model'}")
        out.append((n, load_shape(path)))
    if not out:
        raise InputError(f"{root / 'split.json'}: no models in the {split} half")
    return out


@torch.no_grad()
def nearest_templates(shapes: np.ndarray, *, count: int = 50_000, seed: int = NN_SEED, chunk: int = 2048,
                      progress: bool = False) -> tuple[np.ndarray, np.ndarray]:
    """For ``shapes`` (n, 32, 32, 32) bool: the best-IoU shape of ``count`` template
    shapes of all six categories (an even mix; sample i from ``default_rng([seed, i])``)
    and that IoU: ``((n, 32, 32, 32) bool, (n,) float)``.  Intersections by a matrix
    product, chunk by chunk (a chunk is drawn, compared and dropped)."""
    from tqdm import tqdm

    from img2prog.data.programs import sample_blocks
    from img2prog.data.sampling import CATEGORIES
    from img2prog.executor.symbolic import execute

    a = torch.from_numpy(np.asarray(shapes, bool).reshape(len(shapes), -1)).float()
    na = a.sum(1)
    best = torch.full((len(a),), -1.0)
    best_vox = torch.zeros(len(a), a.shape[1], dtype=torch.bool)
    mix = {c: 1.0 for c in CATEGORIES}
    for s in tqdm(range(0, count, chunk), desc="nearest neighbour", unit="chunk", disable=not progress):
        n = min(chunk, count - s)
        blocks, _ = sample_blocks(mix, n, [seed, s], settle=False)
        vox = execute(torch.from_numpy(blocks)).reshape(n, -1)
        b = vox.float()
        inter = a @ b.T
        iou = inter / (na[:, None] + b.sum(1)[None] - inter).clamp(min=1)
        v, i = iou.max(1)
        better = v > best
        best = torch.where(better, v, best)
        best_vox[better] = vox[i[better]]
    return best_vox.view(len(a), *shapes.shape[1:]).numpy(), best.numpy()


def _programs(model, x: torch.Tensor, search: dict, batch: int = 64) -> torch.Tensor:
    from img2prog.executor.symbolic import execute

    out = [model.infer(x[s:s + batch].float(), **search)["blocks"] for s in range(0, len(x), batch)]
    return execute(torch.cat(out))


def _scored(names, shapes, preds) -> list[dict]:
    from img2prog.metrics.shape import shape_metrics

    rows = []
    for n, v, p in zip(names, shapes, preds):
        m = shape_metrics(v, p) if p.any() else {"iou": 0.0, "chamfer": None, "emd": None, "stable": False,
                                                  "connected": False}
        rows.append({"name": n, "category": n.split("/", 1)[0], **{k: m[k] for k in METRICS}})
    return rows


def _means(rows: list[dict]) -> dict:
    out = {"count": len(rows)}
    for k in METRICS:
        v = [float(r[k]) for r in rows if r[k] is not None]
        out[k] = float(np.mean(v)) if v else None
    return out


def _key(*parts) -> str:
    from img2prog.inference import model_digest

    h = hashlib.sha256(json.dumps([str(p) for p in parts if not isinstance(p, torch.nn.Module)]).encode())
    for p in parts:
        if isinstance(p, torch.nn.Module):
            h.update(model_digest(p).encode())
    return h.hexdigest()


def evaluate_real(pix3d, out, *, split: str = "test", adapted=None, weights=None, nn_count: int = 50_000,
                  device=None, progress: bool = True, resume: bool = False, categories=None, log=print) -> dict:
    """Run the evaluation and write ``OUT/evaluation.json`` and ``OUT/evaluation.md``.

    ``weights``: the generator called "shipped" (default: the shipped one); ``adapted``: an
    adapted generator checkpoint (``img2prog adapt``'s ``best.pt``; its rows are left out
    without it); ``nn_count`` template shapes for the baseline (0: no baseline)."""
    from img2prog.inference import SECOND_GENERATOR, load_generator, load_generators, shipped_weights
    from img2prog.io.atomic import atomic_write_text

    root, out = Path(pix3d), Path(out)
    shapes = _split_shapes(root, split, categories=categories)
    names = [n for n, _ in shapes]
    vox = np.stack([v for _, v in shapes])
    x = torch.from_numpy(vox).unsqueeze(1).to(device or "cpu")
    alone = {"refine": 0, "polish": 0, "retry": 0, "settle": False}
    search = {"refine": C.REFINE_SLOTS, "polish": C.POLISH_ROUNDS, "retry": C.RETRY_BLOCKS, "settle": True}
    second = shipped_weights(SECOND_GENERATOR)
    second = second if second.is_file() else False
    variants = [("network alone, shipped", lambda: load_generator(weights, device=device), alone),
                ("default search, shipped", lambda: load_generators(weights, second=second, device=device), search)]
    if adapted:
        variants[1:1] = [("network alone, adapted", lambda: load_generator(adapted, device=device), alone)]
        variants.append(("default search, adapted", lambda: load_generators(adapted, second=second, device=device),
                         search))
    rows_dir = out / "rows"
    rows_dir.mkdir(parents=True, exist_ok=True)
    table = {}
    for name, make, opts in variants + ([("nearest neighbour", None, {"count": nn_count})] if nn_count else []):
        model = make() if make else None
        key = _key(name, split, names, opts, *([model] if model is not None else []))
        path = rows_dir / (name.replace(", ", "-").replace(" ", "_") + ".json")
        kept = json.loads(path.read_text()) if resume and path.is_file() else None
        if kept is not None and kept.get("key") == key:
            log(f"{name}: kept from {path}")
            rows = kept["rows"]
        else:
            log(f"{name}: {len(names)} shape(s)")
            if model is None:
                preds, _ = nearest_templates(vox, count=nn_count, progress=progress)
            else:
                preds = _programs(model, x, opts).cpu().numpy()
            rows = _scored(names, vox, preds)
            atomic_write_text(path, json.dumps({"key": key, "rows": rows}) + "\n")
        cats = sorted({r["category"] for r in rows})
        table[name] = {"overall": _means(rows), "categories": {c: _means([r for r in rows if r["category"] == c])
                                                               for c in cats},
                       "shapes": rows}
    result = {"pix3d": str(root), "split": split, "count": len(names), "nn_count": nn_count,
              "weights": str(weights or "shipped"), "adapted": str(adapted) if adapted else None,
              "attribution": "Pix3D (Sun et al., CVPR 2018), CC BY 4.0", "variants": table}
    atomic_write_text(out / "evaluation.json", json.dumps(result, indent=1) + "\n")
    atomic_write_text(out / "evaluation.md", evaluation_markdown(result))
    return result


def evaluation_markdown(result: dict) -> str:
    """The README's tables from :func:`evaluate_real`'s result: IoU per category, then
    the overall CD, EMD, stable and connected."""
    variants = result["variants"]
    cats = sorted({c for v in variants.values() for c in v["categories"]})
    first = next(iter(variants.values()))["categories"]

    def f(v, d=3):
        return "-" if v is None else f"{v:.{d}f}"

    lines = [f"Pix3D {result['split']} half ({result['count']} models; {result['attribution']}): IoU at 0.5 of "
             "each program's execution with its input", "",
             "| | all | " + " | ".join(f"{c} ({first[c]['count']})" for c in cats) + " |",
             "|---|---:|" + "---:|" * len(cats)]
    for name, v in variants.items():
        lines.append(f"| {name} | {f(v['overall']['iou'])} | " + " | ".join(
            f(v["categories"][c]["iou"]) if c in v["categories"] else "-" for c in cats) + " |")
    lines += ["", "| | CD | EMD | stable | connected |", "|---|---:|---:|---:|---:|"]
    for name, v in variants.items():
        o = v["overall"]
        lines.append(f"| {name} | {f(o['chamfer'], 4)} | {f(o['emd'], 4)} | {f(o['stable'])} | {f(o['connected'])} |")
    if result.get("nn_count"):
        lines += ["", f"Nearest neighbour: the best IoU of {result['nn_count']:,} template shapes (all six "
                  "categories) with each model."]
    return "\n".join(lines) + "\n"
