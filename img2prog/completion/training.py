"""The completion generator: a program generator fine-tuned to put back what the image
stage missed (``img2prog train completion``).

Its batches pair an *incomplete* shape with the *true* template program:

* what the image stage makes of rendered views (:mod:`img2prog.completion.pairs`: the
  voxel head's probabilities from predicted sketches, its mask given) -- the shapes the
  generator meets in ``img2prog photo``;
* synthetic fragments of fresh template programs (:mod:`img2prog.completion.fragments`:
  thin parts dropped or cut, the far side carved off, surface noise, erosion and
  dilation, softened into probabilities);
* a few clean template shapes, so that a complete input still reads as itself.

It starts from the shipped generator (same network, warm start) and is trained by the
one training loop (:mod:`img2prog.training.loop`), teacher-forced as the generator is.
Its held-out check decodes a validation set's pairs with the network alone and scores
the executions against the true shapes (IoU): the figure completion is for.
"""
from __future__ import annotations

from dataclasses import dataclass, field, replace
from pathlib import Path

import torch

from img2prog.core.errors import InputError
from img2prog.models.generator import GeneratorConfig, teacher_canvases
from img2prog.training.config import TrainConfig
from img2prog.training.generator import _GeneratorTask

__all__ = ["CompletionTrainConfig", "PRESETS", "train_completion", "evaluate_completion"]


@dataclass
class CompletionTrainConfig(TrainConfig):
    """How to train a completion generator; saved next to every checkpoint."""

    model_cls = GeneratorConfig
    model: GeneratorConfig = field(default_factory=GeneratorConfig)
    train_sets: tuple = ()  # rendered sets whose image-stage pairs are trained on (never the seed-2 test set)
    val_set: str = ""  # a rendered set for the held-out check (another seed)
    init: str = "shipped"  # warm start: "shipped" (the shipped generator), a checkpoint path, or "" (from scratch)
    image_share: float = 0.5  # of each batch: image-stage pairs ...
    clean_share: float = 0.1  # ... clean template shapes; the rest synthetic fragments
    steps: int = 8000
    lr: float = 5e-4
    warmup: int = 100
    eval_every: int = 500
    eval_count: int = 360
    ckpt_every: int = 100

    def __post_init__(self):
        self.train_sets = tuple(str(s) for s in self.train_sets)
        if not 0 <= self.image_share <= 1 or not 0 <= self.clean_share <= 1 - self.image_share:
            raise InputError(f"image_share {self.image_share} and clean_share {self.clean_share}: expected shares "
                             f"in [0, 1] that sum to at most 1")


PRESETS = {
    "default": CompletionTrainConfig(),
    # a second stage on more rendered sets: mostly image-stage pairs, a lower rate
    "images": CompletionTrainConfig(image_share=0.7, clean_share=0.1, lr=3e-4, steps=5000),
    # for tests and smoke runs: a 16^3 grid, a tiny network, two steps
    "tiny": CompletionTrainConfig(model=GeneratorConfig(grid=16, channels=(8, 8, 16), feature=32, hidden=32, embed=8),
                                  init="", steps=2, batch=4, eval_every=2, eval_count=8, ckpt_every=1, warmup=1),
}


def _resize(prob: torch.Tensor, n: int) -> torch.Tensor:
    """``(B, 1, M, M, M)`` probabilities -> ``n``^3 (max-pooled down; for tiny test grids)."""
    from img2prog.training.image import _resize_voxels

    return _resize_voxels(prob[:, 0], n)[:, None]


class _CompletionTask(_GeneratorTask):
    """The generator's task (network, teacher-forced loss; a generator checkpoint, as
    ``photo --completion-weights`` and ``infer --weights`` load) on completion batches."""

    def __init__(self, cfg: CompletionTrainConfig, dev, *, progress: bool = False):
        from img2prog.completion.pairs import build_pairs
        from img2prog.reconstruct import ImageStage

        super().__init__(cfg, dev)
        if cfg.image_share > 0 and not cfg.train_sets:
            raise InputError("completion training with image_share > 0 needs --train-set (a rendered set)")
        stage = ImageStage.load(device=dev) if (cfg.train_sets or cfg.val_set) else None
        sets = [build_pairs(s, stage, progress=progress) for s in cfg.train_sets]
        if sets:
            off = torch.cumsum(torch.tensor([0] + [len(p["blocks"]) for p in sets[:-1]]), 0)
            self.prob = torch.cat([p["prob"] for p in sets])
            self.blocks = torch.cat([p["blocks"] for p in sets])
            self.program = torch.cat([p["program"] + o for p, o in zip(sets, off)])
        self.val = build_pairs(cfg.val_set, stage, progress=progress) if cfg.val_set else None

    def batch(self, step: int, rank: int):
        from img2prog.completion.fragments import make_fragments
        from img2prog.data.programs import sample_blocks
        from img2prog.executor.symbolic import execute

        cfg, N = self.cfg, self.cfg.model.grid
        g = torch.Generator().manual_seed(hash((cfg.seed, rank, step)) & (2 ** 62 - 1))
        n_img = round(cfg.batch * cfg.image_share) if cfg.train_sets else 0
        n_clean = round(cfg.batch * cfg.clean_share)
        n_syn = cfg.batch - n_img - n_clean
        blocks, targets = [], []
        if n_img:
            rows = torch.randint(0, len(self.program), (n_img,), generator=g)
            blocks.append(self.blocks[self.program[rows]])
            targets.append(_resize(self.prob[rows].unsqueeze(1).float().div_(255.0), N))
        if n_syn + n_clean:
            drawn, _ = sample_blocks(cfg.categories, n_syn + n_clean, [cfg.seed, rank, step], settle=False)
            drawn = torch.from_numpy(drawn)
            blocks.append(drawn)
            if n_syn:
                targets.append(make_fragments(drawn[:n_syn], size=N, generator=g))
            if n_clean:
                targets.append(execute(drawn[n_syn:], size=N).unsqueeze(1).float())
        blocks = torch.cat(blocks).to(self.dev)
        target = torch.cat(targets).to(self.dev)
        canv, live = teacher_canvases(blocks, size=N)
        return blocks, canv, live, target

    def evaluate(self):
        if self.val is None:
            return None
        m = evaluate_completion(self.model, self.val, count=self.cfg.eval_count, device=self.dev)
        return m, m["iou"]

    def line(self, m):
        return f"completed IoU {m['iou']:.4f} (raw {m['raw_iou']:.4f}) exact {m['exact']:.4f}"


@torch.no_grad()
def evaluate_completion(model, pairs: dict, *, count: int | None = None, batch: int = 64, device=None) -> dict:
    """Decode image-stage pairs with the network alone and score the executions
    against the true shapes: ``iou`` (completed), ``raw_iou`` (the voxel head's grid at
    0.5), ``exact`` (program equal to the settled true one), per category too
    (``by_category``)."""
    from img2prog.data.sampling import CATEGORIES
    from img2prog.search import settle_programs
    from img2prog.executor.symbolic import execute
    from img2prog.metrics.shape import iou_batch

    dev = torch.device(device or next(model.parameters()).device)
    was = model.training
    model.eval()
    M = len(pairs["program"]) if count is None else min(count, len(pairs["program"]))
    # spread over the set (it is ordered by program): every category is seen
    rows = torch.linspace(0, len(pairs["program"]) - 1, M).round().long().unique()
    N = model.cfg.grid
    ious, raws, exact, cats = [], [], [], []
    for s in range(0, len(rows), batch):
        r = rows[s:s + batch]
        prob = _resize(pairs["prob"][r].unsqueeze(1).float().div_(255.0), N).to(dev)
        truth_blocks = pairs["blocks"][pairs["program"][r]].to(dev)
        truth = execute(truth_blocks, size=N)
        pred = model.infer(prob)["blocks"]
        ious += iou_batch(truth, execute(pred, size=N)).cpu().tolist()
        raws += iou_batch(truth, prob[:, 0] >= 0.5).cpu().tolist()
        exact += (pred == settle_programs(truth_blocks)).flatten(1).all(1).cpu().tolist()
        cats += pairs["category"][r].tolist()
    model.train(was)

    def mean(v, sel=None):
        v = [x for i, x in enumerate(v) if sel is None or cats[i] == sel]
        return float(sum(v) / max(len(v), 1))

    by = {CATEGORIES[c]: {"iou": mean(ious, c), "raw_iou": mean(raws, c), "count": cats.count(c)}
          for c in sorted(set(cats))}
    return {"iou": mean(ious), "raw_iou": mean(raws), "exact": mean(exact), "count": len(ious), "by_category": by}


def train_completion(cfg: CompletionTrainConfig, out: str | Path, *, resume: bool = False, device=None,
                     progress: bool = True, log=print) -> dict:
    """Train (or resume) a completion generator into ``out`` (``last.pt``, ``best.pt`` by
    the held-out completed IoU, ``config.json``, ``log.jsonl``).  ``init="shipped"``
    starts from the shipped generator, with its architecture."""
    from img2prog.inference import shipped_weights
    from img2prog.training.checkpoint import load_checkpoint
    from img2prog.training.loop import run

    if cfg.init == "shipped":
        cfg = replace(cfg, init=str(shipped_weights("generator")))
    if cfg.init:
        ck = load_checkpoint(cfg.init, kind="generator")
        conf = ck["config"]
        cfg = replace(cfg, model=GeneratorConfig.from_dict(conf["model"] if "model" in conf else conf))
    from img2prog.data.rendered import refuse_test_set

    for s in (*cfg.train_sets, cfg.val_set):
        if s:
            refuse_test_set(s)
    return run(cfg, lambda dev, prog: _CompletionTask(cfg, dev, progress=prog), out, resume=resume, device=device,
               progress=progress, log=log)
