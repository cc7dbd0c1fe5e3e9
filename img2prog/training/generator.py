"""Training and evaluation of the program generator on template programs.

Made for CPUs: programs are drawn on the fly (no data set on disk, never the same
batch twice), teacher canvases come from one batched executor pass, only the live
blocks are encoded, the encoder runs in bf16 autocast with channels_last.
"""
from __future__ import annotations

import json
import time
from dataclasses import dataclass, field
from pathlib import Path

import torch

from img2prog.core import constants as C
from img2prog.models.generator import GeneratorConfig, ProgramGenerator, live_blocks, teacher_canvases
from img2prog.training.config import TrainConfig
from img2prog.training.schedule import warmup_cosine_lr

@dataclass
class GeneratorTrainConfig(TrainConfig):
    """How to train a generator; saved next to every checkpoint."""

    model_cls = GeneratorConfig
    model: GeneratorConfig = field(default_factory=GeneratorConfig)
    steps: int = 12_000


PRESETS = {
    "default": GeneratorTrainConfig(),
    # for tests and smoke runs: a 16^3 grid, a tiny network, a few steps
    "tiny": GeneratorTrainConfig(model=GeneratorConfig(grid=16, channels=(8, 8, 16), feature=32, hidden=32, embed=8),
                                 steps=2, batch=4, eval_every=2, eval_count=8, ckpt_every=1, warmup=1),
}


@torch.no_grad()
def evaluate_generator(model: ProgramGenerator, *, count: int = 5000, seed: int = 1_000_003,
                       categories=("table", "chair"), batch: int = 250, device=None,
                       progress: bool = False) -> dict:
    """Greedy decoding on ``count`` held-out template shapes (an even mix of
    ``categories``, sample i from ``default_rng([seed, i])``).

    Returns exact-program share, token accuracy over the live steps, and mean IoU of
    the symbolically executed prediction, overall and per category.
    """
    from tqdm import tqdm

    from img2prog.data.programs import sample_blocks
    from img2prog.executor.symbolic import execute
    from img2prog.metrics.shape import iou_batch

    device = torch.device(device or next(model.parameters()).device)
    was = model.training
    model.eval()
    N = model.cfg.grid
    blocks, cats = sample_blocks({c: 1.0 for c in categories}, count, seed)
    stats = {c: {"n": 0, "exact": 0, "tok_ok": 0, "tok_n": 0, "iou": 0.0} for c in ["all", *categories]}
    for s in tqdm(range(0, count, batch), desc="evaluate", disable=not progress):
        gt = torch.from_numpy(blocks[s:s + batch]).to(device)
        target = execute(gt, size=N)
        pred = model.infer(target.unsqueeze(1).float())["blocks"]
        live = live_blocks(gt)
        tok_ok = ((pred[..., 0] == gt[..., 0]) & live[..., None]).sum((1, 2))
        tok_n = live.sum(1) * C.NUM_STEPS
        exact = (pred == gt).flatten(1).all(1)
        ious = iou_batch(target, execute(pred, size=N))
        for i, cat in enumerate(cats[s:s + batch]):
            for key in ("all", cat):
                st = stats[key]
                st["n"] += 1
                st["exact"] += int(exact[i])
                st["tok_ok"] += int(tok_ok[i])
                st["tok_n"] += int(tok_n[i])
                st["iou"] += float(ious[i])
    model.train(was)
    out = {}
    for key, st in stats.items():
        n = max(st["n"], 1)
        out[key] = {"shapes": st["n"], "exact": st["exact"] / n, "token_accuracy": st["tok_ok"] / max(st["tok_n"], 1),
                    "iou": st["iou"] / n}
    return out


def train_generator(cfg: GeneratorTrainConfig, out: str | Path, *, resume: bool = False, device=None,
                    progress: bool = True, log=print) -> dict:
    """Train (or resume) a generator; writes ``last.pt``, ``best.pt``, ``config.json`` and
    ``log.jsonl`` into ``out``.  Runs under ``torchrun`` as DDP (one data stream per rank)."""
    from tqdm import tqdm

    from img2prog.data.programs import sample_blocks
    from img2prog.executor.symbolic import execute
    from img2prog.io.atomic import atomic_write_text
    from img2prog.losses.program import generator_loss
    from img2prog.training.checkpoint import load_checkpoint, load_state, save_checkpoint
    from img2prog.training.distributed import init_distributed, shutdown

    info = init_distributed(device)
    dev = info.device
    out = Path(out)
    torch.manual_seed(cfg.seed)
    model = ProgramGenerator(cfg.model).to(dev).to(memory_format=torch.channels_last_3d)
    opt = torch.optim.AdamW(model.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay)
    start, best, history = 0, -1.0, []
    if resume and (out / "last.pt").exists():
        ck = load_checkpoint(out / "last.pt", kind="generator")
        saved = GeneratorTrainConfig.from_dict(ck["config"])
        if saved.model != cfg.model:
            from img2prog.core.errors import CheckpointError
            raise CheckpointError(f"{out / 'last.pt'}: was trained with another architecture; use a new --out")
        load_state(model, ck["model"], path=out / "last.pt")
        opt.load_state_dict(ck["optim"])
        start, best = int(ck["step"]), float(ck.get("best", -1.0))
        log(f"resumed from {out / 'last.pt'} at step {start}")
    ddp = model
    if info.world > 1:
        ddp = torch.nn.parallel.DistributedDataParallel(model)
    if info.main:
        out.mkdir(parents=True, exist_ok=True)
        atomic_write_text(out / "config.json", json.dumps(cfg.to_dict(), indent=1) + "\n")
    N = cfg.model.grid
    bar = tqdm(total=cfg.steps, initial=start, desc="train generator", disable=not (progress and info.main),
               dynamic_ncols=True)
    t0, seen, metrics = time.time(), 0, {}
    model.train()
    for step in range(start, cfg.steps):
        for g in opt.param_groups:
            g["lr"] = warmup_cosine_lr(cfg, step)
        blocks_np, _ = sample_blocks(cfg.categories, cfg.batch, [cfg.seed, info.rank, step])
        blocks = torch.from_numpy(blocks_np).to(dev)
        canv, live = teacher_canvases(blocks, size=N)
        target = execute(blocks, size=N).unsqueeze(1).float()
        with torch.autocast(dev.type, dtype=torch.bfloat16, enabled=cfg.bf16):
            logits, pred = ddp(target, canv.unsqueeze(2), blocks, live)
        loss, parts = generator_loss(logits.float(), pred.float(), blocks, live)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        torch.nn.utils.clip_grad_norm_(model.parameters(), cfg.clip)
        opt.step()
        seen += cfg.batch * info.world
        bar.update(1)
        bar.set_postfix(loss=f"{float(loss.detach()):.3f}", nll=f"{parts['nll']:.3f}", mse=f"{parts['mse']:.3f}")
        last = step + 1 == cfg.steps
        if info.main and ((step + 1) % cfg.eval_every == 0 or last):
            metrics = evaluate_generator(model, count=cfg.eval_count, seed=cfg.eval_seed, device=dev)
            metrics["step"] = step + 1
            metrics["hours"] = (time.time() - t0) / 3600
            history.append(metrics)
            with open(out / "log.jsonl", "a") as f:
                f.write(json.dumps(metrics) + "\n")
            log(f"step {step + 1}: exact {metrics['all']['exact']:.4f} token acc "
                f"{metrics['all']['token_accuracy']:.4f} IoU {metrics['all']['iou']:.4f}")
            if metrics["all"]["iou"] > best:
                best = metrics["all"]["iou"]
                save_checkpoint(out / "best.pt", kind="generator", model=model.state_dict(),
                                config=cfg.to_dict(), metrics=metrics, extra={"step": step + 1})
        if info.main and ((step + 1) % cfg.ckpt_every == 0 or last):
            save_checkpoint(out / "last.pt", kind="generator", model=model.state_dict(), config=cfg.to_dict(),
                            metrics=metrics, extra={"step": step + 1, "optim": opt.state_dict(), "best": best})
    bar.close()
    shutdown(info)
    return {"steps": cfg.steps, "shapes_per_s": seen / max(time.time() - t0, 1e-9), "metrics": metrics}
