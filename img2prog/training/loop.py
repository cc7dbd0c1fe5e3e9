"""The one training loop every network here uses.

A *task* knows its network and data: it builds the model, draws batch ``step`` of
rank ``rank`` (deterministic in the config's seed), computes the loss, runs the
held-out evaluation and formats its line.  The loop owns everything else: AdamW and
the warm-up + cosine schedule, warm starts (``cfg.init``), ``--resume``, DDP, the
progress bar with a running loss, the evaluation and checkpoint cadence, ``best.pt`` /
``last.pt`` written atomically, ``config.json``, ``log.jsonl`` and the CPU-hours spent.
"""
from __future__ import annotations

import json
import time
from pathlib import Path
from typing import Any, Protocol

import torch


class Task(Protocol):
    kind: str  # the checkpoint kind ("generator", "executor", "sketch", "voxel")
    model: torch.nn.Module

    def batch(self, step: int, rank: int) -> Any: ...

    def loss(self, model: torch.nn.Module, batch: Any) -> tuple[torch.Tensor, dict]: ...

    def evaluate(self) -> tuple[dict, float] | None:
        """Held-out metrics and a score (higher is better); None without held-out data."""

    def line(self, metrics: dict) -> str: ...


def run(cfg, make_task, out: str | Path, *, resume: bool = False, device=None, progress: bool = True,
        log=print) -> dict:
    """Set up the process group (DDP under torchrun), seed, build the task with
    ``make_task(device, progress)`` and :func:`fit` it; the process group is always shut down."""
    from img2prog.training.distributed import barrier, init_distributed, shutdown

    info = init_distributed(device)
    torch.manual_seed(cfg.seed)
    try:
        task = make_task(info.device, progress and info.main)
        result = fit(cfg, task, out, info=info, resume=resume, progress=progress, log=log)
        # the ranks tear the process group down together: a rank leaving while rank 0 still
        # evaluates and saves aborted now and then in gloo's teardown (SIGABRT, "terminate
        # called without an active exception")
        barrier(info)
        return result
    finally:
        shutdown(info)


def train_step(task: Task, model: torch.nn.Module, opt, batch, *, clip: float) -> tuple[torch.Tensor, dict]:
    """One optimiser step on ``batch`` (``model`` may be the DDP wrapper); -> loss, its parts."""
    loss, parts = task.loss(model, batch)
    opt.zero_grad(set_to_none=True)
    loss.backward()
    torch.nn.utils.clip_grad_norm_(model.parameters(), clip)
    opt.step()
    return loss, parts


def fit(cfg, task: Task, out: str | Path, *, info, resume: bool = False, progress: bool = True,
        log=print) -> dict:
    """Train ``task.model`` for ``cfg.steps`` steps (or resume), writing ``last.pt``,
    ``best.pt`` (the best held-out score; without held-out data, the last weights),
    ``config.json`` and ``log.jsonl`` into ``out``.

    ``cfg`` is a :class:`~img2prog.training.config.TrainConfig`; ``info`` comes from
    :func:`~img2prog.training.distributed.init_distributed`.
    """
    from tqdm import tqdm

    from img2prog.core.errors import CheckpointError
    from img2prog.io.atomic import atomic_write_text
    from img2prog.training.checkpoint import load_checkpoint, load_matching, load_state, save_checkpoint
    from img2prog.training.schedule import warmup_cosine_lr

    out = Path(out)
    model = task.model
    opt = torch.optim.AdamW(model.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay)
    start, best, spent = 0, -float("inf"), 0.0
    resuming = resume and (out / "last.pt").exists()
    if getattr(cfg, "init", "") and not resuming:
        fresh = load_matching(model, cfg.init, kind=task.kind)
        log(f"warm start from {cfg.init}; new: {', '.join(sorted({k.rsplit('.', 1)[0] for k in fresh})) or 'none'}")
    if resuming:
        ck = load_checkpoint(out / "last.pt", kind=task.kind)
        if type(cfg).from_dict(ck["config"]).model != cfg.model:
            raise CheckpointError(f"{out / 'last.pt'}: was trained with another architecture; use a new --out")
        load_state(model, ck["model"], path=out / "last.pt")
        opt.load_state_dict(ck["optim"])
        start, best = int(ck["step"]), float(ck.get("best", best))
        spent = float(ck.get("cpu_hours", 0.0))
        log(f"resumed from {out / 'last.pt'} at step {start}")
    ddp = torch.nn.parallel.DistributedDataParallel(model) if info.world > 1 else model
    if info.main:
        out.mkdir(parents=True, exist_ok=True)
        atomic_write_text(out / "config.json", json.dumps(cfg.to_dict(), indent=1) + "\n")
    bar = tqdm(total=cfg.steps, initial=start, desc=f"train {task.kind}", disable=not (progress and info.main),
               dynamic_ncols=True)
    t0, run, metrics, seen = time.time(), None, {}, 0
    threads = torch.get_num_threads() * info.world

    def cpu_hours() -> float:  # wall time x threads in use: what the run cost on these CPUs
        return spent + (time.time() - t0) * threads / 3600

    def save(path: Path, step: int, **extra) -> None:
        save_checkpoint(path, kind=task.kind, model=model.state_dict(), config=cfg.to_dict(), metrics=metrics,
                        extra={"step": step, **extra})

    model.train()
    for step in range(start, cfg.steps):
        lr = warmup_cosine_lr(cfg, step)
        for grp in opt.param_groups:
            grp["lr"] = lr
        loss, parts = train_step(task, ddp, opt, task.batch(step, info.rank), clip=cfg.clip)
        seen += cfg.batch * info.world
        lv = float(loss.detach())
        run = lv if run is None else 0.98 * run + 0.02 * lv
        bar.update(1)
        bar.set_postfix(loss=f"{run:.4f}", lr=f"{lr:.1e}", **{k: f"{v:.3f}" for k, v in parts.items()})
        done = step + 1 == cfg.steps
        if info.main and ((step + 1) % cfg.eval_every == 0 or done):
            result = task.evaluate()
            if result is not None:
                held, score = result
                metrics = {"step": step + 1, "loss": run, "cpu_hours": cpu_hours(), **parts, **held}
                with open(out / "log.jsonl", "a") as f:
                    f.write(json.dumps(metrics) + "\n")
                log(f"step {step + 1}: loss {run:.4f} {task.line(held)} ({metrics['cpu_hours']:.2f} CPU-h)")
                if score > best:
                    best = score
                    save(out / "best.pt", step + 1)
            elif done:  # no held-out data: the last weights are the best we know
                save(out / "best.pt", step + 1)
        if info.main and ((step + 1) % cfg.ckpt_every == 0 or done):
            save(out / "last.pt", step + 1, optim=opt.state_dict(), best=best, cpu_hours=cpu_hours())
    bar.close()
    return {"steps": cfg.steps, "loss": run, "cpu_hours": cpu_hours(),
            "samples_per_s": seen / max(time.time() - t0, 1e-9), "metrics": metrics}
