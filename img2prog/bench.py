"""Benchmarks: the speed figures of the README come from here (``img2prog bench ...``)."""
from __future__ import annotations

import os
import platform
import time

import numpy as np


def _rate(fn, n_items: int, seconds: float) -> float:
    fn()  # warm-up
    done, t0 = 0, time.perf_counter()
    while True:
        fn()
        done += n_items
        dt = time.perf_counter() - t0
        if dt >= seconds:
            return done / dt


def bench_executor(*, count: int = 1024, batch_sizes=(1, 256), size: int = 32, seconds: float = 5.0,
                   device=None, seed: int = 0) -> dict:
    """Shapes/s of the symbolic executor on ``count`` template programs (all categories).

    Measures, for each batch size, (a) block tensors -> voxels (what training and
    inference use), (b) the same with the segment drawings kept between calls
    forgotten before each call (``_cold``: programs never seen before, as in training)
    and (c) program objects -> voxels (unrolling in Python included).
    """
    import torch

    from img2prog.data.sampling import CATEGORIES, sample_program
    from img2prog.dsl.encoding import to_blocks
    from img2prog.executor.symbolic import execute, forget_kept_drawings

    device = torch.device(device or "cpu")
    progs = [sample_program(CATEGORIES[i % len(CATEGORIES)], np.random.default_rng([seed, i]))[0]
             for i in range(count)]
    blocks = torch.from_numpy(np.stack([to_blocks(p) for p in progs])).to(device)

    def sync():
        if device.type == "cuda":
            torch.cuda.synchronize()

    out = {"programs": count, "grid": size, "device": str(device), "threads": torch.get_num_threads(),
           "cpu": platform.processor() or platform.machine(), "torch": torch.__version__,
           "load_average_before": round(os.getloadavg()[0], 2), "shapes_per_s": {}}
    for bs in batch_sizes:
        def run_blocks():
            for s in range(0, count, bs):
                execute(blocks[s:s + bs], size=size)
            sync()

        def run_cold():
            for s in range(0, count, bs):
                forget_kept_drawings()
                execute(blocks[s:s + bs], size=size)
            sync()

        def run_objects():
            for s in range(0, count, bs):
                execute(progs[s:s + bs], size=size, device=device)
            sync()

        out["shapes_per_s"][f"blocks_batch_{bs}"] = round(_rate(run_blocks, count, seconds))
        out["shapes_per_s"][f"blocks_batch_{bs}_cold"] = round(_rate(run_cold, count, seconds))
        out["shapes_per_s"][f"programs_batch_{bs}"] = round(_rate(run_objects, count, seconds))
    out["load_average_after"] = round(os.getloadavg()[0], 2)  # other work on the cores skews the figures
    return out


def bench_train(*, what: str = "generator", steps: int = 5, batch: int | None = None, device=None,
                seed: int = 0, preset: str = "default") -> dict:
    """Seconds per training step of ``what`` (``generator`` or ``executor``) with the
    config ``preset`` (of ``img2prog train``): a batch drawn, forward, backward and
    optimiser step, as ``train`` runs them.

    The precision is the one training picks (:func:`img2prog.core.precision.bf16_fast`;
    ``IMG2PROG_BF16=0/1`` forces it); ``cpu_hours_per_1000_steps`` counts wall time x
    threads, as the trainer's ``cpu_hours`` does.  One untimed step first (warm-up)."""
    import dataclasses

    import torch

    from img2prog.core.errors import Img2ProgError
    from img2prog.core.precision import bf16_fast
    from img2prog.training.loop import train_step

    if what == "generator":
        from img2prog.training.generator import PRESETS, _GeneratorTask as Task
    elif what == "executor":
        from img2prog.training.executor import PRESETS, _ExecutorTask as Task
    else:
        raise Img2ProgError(f"bench train: expected generator or executor, got {what!r}")
    if steps < 1:
        raise Img2ProgError(f"bench train: expected at least 1 step, got {steps}")
    if preset not in PRESETS:
        raise Img2ProgError(f"bench train: unknown preset {preset!r}: expected one of {', '.join(PRESETS)}")
    device = torch.device(device or "cpu")
    cfg = PRESETS[preset]
    cfg = dataclasses.replace(cfg, seed=seed, **({"batch": batch} if batch else {}))
    torch.manual_seed(seed)
    task = Task(cfg, device)
    model = task.model.train()
    opt = torch.optim.AdamW(model.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay)

    def sync():
        if device.type == "cuda":
            torch.cuda.synchronize()

    times = []
    for step in range(steps + 1):
        t0 = time.perf_counter()
        train_step(task, model, opt, task.batch(step, 0), clip=cfg.clip)
        sync()
        times.append(time.perf_counter() - t0)
    per = float(np.median(times[1:]))
    threads = torch.get_num_threads()
    return {"what": what, "preset": preset, "batch": cfg.batch, "steps": steps, "device": str(device), "threads": threads,
            "bf16": bool(cfg.bf16 and bf16_fast(device)), "cpu": platform.processor() or platform.machine(),
            "s_per_step": round(per, 3), "s_per_step_each": [round(t, 3) for t in times[1:]],
            "cpu_hours_per_1000_steps": round(per * threads * 1000 / 3600, 3) if device.type == "cpu" else None,
            "load_average": round(os.getloadavg()[0], 2)}


def bench_photo(*, runs: int = 3, batch: int = 32, seed: int = 0, device=None) -> dict:
    """Seconds per photo of ``img2prog photo`` and of the batched path ``compare`` runs.

    Photos: template chairs and tables rendered at 256 px (seed ``seed`` + the demo's
    render seed), masks given.  ``single_s``: wall seconds of ``img2prog photo`` in a
    fresh process (its start-up, imports and weight loading included), the median of
    ``runs``; ``batch_s_per_photo``: seconds per photo of ``batch`` photos through the
    batched path in one process (networks loaded once, load excluded), scoring excluded.
    """
    import statistics
    import subprocess
    import sys
    import tempfile
    from pathlib import Path

    import torch

    from img2prog.completion.photo import PhotoModels, complete_reconstructions
    from img2prog.core import constants as C
    from img2prog.reconstruct import prepare_photo, reconstruct_prepared
    from img2prog.render.dataset import RenderSetConfig, read_index, write_render_set

    with tempfile.TemporaryDirectory(prefix="img2prog-bench-photo-") as tmp:
        root = Path(tmp) / "set"
        count = max(1, -(-batch // 2))
        write_render_set(root, RenderSetConfig(("chair", "table"), count, views=1, size=256,
                                               seed=C.DEMO_RENDER_SEED + seed), progress=False)
        entries = read_index(root)[:batch]
        single = []
        for k in range(runs):
            e = entries[k % len(entries)]
            cmd = [sys.executable, "-m", "img2prog.cli.main", "photo", str(root / e["rgb"]), "--mask",
                   str(root / e["mask"]), "--out", str(Path(tmp) / f"out{k}")]
            if device is not None:
                cmd += ["--device", str(device)]
            t0 = time.perf_counter()
            done = subprocess.run(cmd, capture_output=True, text=True)
            single.append(time.perf_counter() - t0)
            if done.returncode != 0:
                raise RuntimeError(f"img2prog photo failed: {done.stderr.strip()[-300:]}")
        models = PhotoModels.load(device=device)
        import cv2

        photos = [(cv2.imread(str(root / e["rgb"]))[..., ::-1].copy(), cv2.imread(str(root / e["mask"]), 0) > 0)
                  for e in entries]

        def batch_once():
            recs = reconstruct_prepared(models.stage, [prepare_photo(models.stage, im, mask=m) for im, m in photos])
            complete_reconstructions(models, recs)

        batch_once()  # warm-up
        t0 = time.perf_counter()
        batch_once()
        per_photo = (time.perf_counter() - t0) / len(photos)
    return {"single_s": statistics.median(single), "single_runs_s": single, "batch": len(photos),
            "batch_s_per_photo": per_photo, "threads": torch.get_num_threads(), "cpu": platform.processor() or
            platform.machine(), "cores": os.cpu_count()}
