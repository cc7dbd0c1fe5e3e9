"""Training and evaluation of the neural program executor on single template blocks.

Made for CPUs, like the generator's trainer: blocks are drawn on the fly (never the
same batch twice), targets come from one batched symbolic-executor pass, inputs are
noised as the reference's (soft one-hot tokens, arguments +-0.3), the network runs in
bf16 autocast with channels_last_3d, and the loss is the reference's 2-class NLL with
weights [1 empty, 5 occupied] (:func:`img2prog.losses.program.weighted_voxel_bce`).
"""
from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch

from img2prog.core import constants as C
from img2prog.core.precision import autocast
from img2prog.data.blocks import DEFAULT_MIX
from img2prog.models.neural_executor import NeuralExecutor, NeuralExecutorConfig
from img2prog.training.config import TrainConfig


@dataclass
class ExecutorTrainConfig(TrainConfig):
    """How to train a neural executor; saved next to every checkpoint."""

    model_cls = NeuralExecutorConfig
    model: NeuralExecutorConfig = field(default_factory=NeuralExecutorConfig)
    steps: int = 8_000  # about 40 min at 1 thread (215 samples/s measured, the other core busy)
    batch: int = 64
    lr_final: float = 2e-5
    eval_count: int = 2000
    empty_share: float = 0.1
    per_program: int = 4  # blocks taken from each sampled program (sampling is the costly part)
    jitter: float = 0.2  # share of training blocks moved by up to +-2 voxels per axis
    pos_weight: float = 5.0
    init: str = ""  # warm start: the weights of this executor checkpoint whose names and shapes fit


PRESETS = {
    "default": ExecutorTrainConfig(),
    # for tests and smoke runs: a 16^3 grid, a tiny network, a few steps
    "tiny": ExecutorTrainConfig(model=NeuralExecutorConfig(grid=16, embed=8, hidden=16, code=16, channels=(8, 4),
                                                           factor_hidden=8, anchors=4, disc_anchors=2),
                                steps=2, batch=4, eval_every=2, eval_count=8, ckpt_every=1, warmup=1),
}


def training_batch(cfg: ExecutorTrainConfig, step: int, *, rank: int = 0, device=None):
    """Batch ``step`` of a run: ``(probs (M, 3, 22), args (M, 3, 7), target (M, N, N, N) bool)``;
    deterministic in ``(cfg.seed, rank, step)``."""
    from img2prog.data.blocks import noisy_inputs, sample_training_blocks
    from img2prog.executor.symbolic import execute

    key = [cfg.seed, rank, step]
    blocks = sample_training_blocks(cfg.batch, key, mix=cfg.categories, empty_share=cfg.empty_share,
                                    per_program=cfg.per_program, jitter=cfg.jitter)
    g = torch.Generator()
    g.manual_seed(int(np.random.default_rng(key + [2]).integers(0, 2 ** 62)))
    probs, args = noisy_inputs(blocks, g)
    bt = torch.from_numpy(blocks).to(device)
    target = execute(bt[:, None], size=cfg.model.grid)
    return probs.to(device), args.to(device), target


@torch.no_grad()
def evaluate_executor(model: NeuralExecutor, *, count: int = 2000, seed: int = C.EVAL_SEED, empty_share: float = 0.1,
                      categories: dict | None = None, batch: int = 256, device=None,
                      progress: bool = False) -> dict:
    """IoU (threshold 0.5 on the sigmoid) against the symbolic executor on ``count``
    held-out blocks with CLEAN inputs (one-hot tokens, exact arguments).

    Blocks come from :func:`img2prog.data.blocks.sample_training_blocks` (``seed``,
    one block per program).  ``iou`` is per block, then averaged (small parts weigh as
    much as large ones); an empty block scores 1 when the prediction is empty too, else
    0.  ``pooled_iou`` is total intersection over total union of the group (large parts
    weigh more).

    Returns:
        ``{"single": {"iou", "pooled_iou", "blocks"}, "compound": {...}, "empty": {..., "voxels"},
        "all": {...}}``; ``all`` covers the non-empty blocks and ``empty`` adds the mean
        number of voxels drawn for an empty block.
    """
    from tqdm import tqdm

    from img2prog.data.blocks import block_kind_names, clean_inputs, sample_training_blocks
    from img2prog.executor.symbolic import execute
    from img2prog.metrics.shape import iou_batch

    device = torch.device(device or next(model.parameters()).device)
    was = model.training
    model.eval()
    N = model.cfg.grid
    blocks = sample_training_blocks(count, seed, mix=categories or DEFAULT_MIX, empty_share=empty_share)
    names = block_kind_names(blocks)
    ious = torch.zeros(count)
    drawn = torch.zeros(count)
    inter = torch.zeros(count)
    union = torch.zeros(count)
    for s in tqdm(range(0, count, batch), desc="evaluate", disable=not progress):
        b = torch.from_numpy(blocks[s:s + batch]).to(device)
        tok, args = clean_inputs(b)
        pred = model(tok, args).float().sigmoid() >= 0.5
        target = execute(b[:, None], size=N)
        ious[s:s + len(b)] = iou_batch(target, pred).cpu()
        drawn[s:s + len(b)] = pred.flatten(1).sum(1).float().cpu()
        inter[s:s + len(b)] = (pred & target).flatten(1).sum(1).float().cpu()
        union[s:s + len(b)] = (pred | target).flatten(1).sum(1).float().cpu()
    model.train(was)
    out = {}
    for key, sel in (("single", names == "single"), ("compound", names == "compound"), ("empty", names == "empty"),
                     ("all", (names == "single") | (names == "compound"))):
        sel = torch.from_numpy(sel)
        n = int(sel.sum())
        u = float(union[sel].sum())
        out[key] = {"iou": float(ious[sel].mean()) if n else None,
                    "pooled_iou": float(inter[sel].sum()) / u if u > 0 else (1.0 if n else None), "blocks": n}
        if key == "empty":
            out[key]["voxels"] = float(drawn[sel].mean()) if n else None
    return out


def _fmt(v) -> str:
    return "-" if v is None else f"{v:.4f}"


class _ExecutorTask:
    kind = "executor"

    def __init__(self, cfg: ExecutorTrainConfig, dev):
        self.cfg, self.dev = cfg, dev
        self.model = NeuralExecutor(cfg.model).to(dev)  # its convolutions are channels_last_3d

    def batch(self, step: int, rank: int):
        return training_batch(self.cfg, step, rank=rank, device=self.dev)

    def loss(self, model, batch):
        from img2prog.losses.program import weighted_voxel_bce

        probs, args, target = batch
        with autocast(self.dev, enabled=self.cfg.bf16):
            logits = model(probs, args)
        return weighted_voxel_bce(logits.float(), target, pos_weight=self.cfg.pos_weight), {}

    def evaluate(self):
        c = self.cfg
        m = evaluate_executor(self.model, count=c.eval_count, seed=c.eval_seed, empty_share=c.empty_share,
                              categories=c.categories, device=self.dev)
        return m, m["all"]["iou"] if m["all"]["iou"] is not None else -1.0

    def line(self, m):
        return "IoU " + " ".join(f"{k} {_fmt(m[k]['iou'])}" for k in ("single", "compound", "all", "empty"))


def train_executor(cfg: ExecutorTrainConfig, out: str | Path, *, resume: bool = False, device=None,
                   progress: bool = True, log=print) -> dict:
    """Train (or resume) a neural executor; writes ``last.pt``, ``best.pt`` (kind
    ``"executor"``), ``config.json`` and ``log.jsonl`` into ``out``.  Runs under
    ``torchrun`` as DDP (one data stream per rank)."""
    from img2prog.training.loop import run

    return run(cfg, lambda dev, _: _ExecutorTask(cfg, dev), out, resume=resume, device=device, progress=progress,
               log=log)


def load_executor(path: str | Path, *, device=None) -> NeuralExecutor:
    """A trained executor from a checkpoint (``best.pt`` / ``last.pt``), in eval mode."""
    from img2prog.training.checkpoint import load_model

    return load_model(path, kind="executor", train_config=ExecutorTrainConfig, model_config=NeuralExecutorConfig,
                      network=NeuralExecutor, device=device)
