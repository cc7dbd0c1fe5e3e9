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
    inference use) and (b) program objects -> voxels (unrolling in Python included).
    """
    import torch

    from img2prog.data.sampling import CATEGORIES, sample_program
    from img2prog.dsl.encoding import to_blocks
    from img2prog.executor.symbolic import execute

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

        def run_objects():
            for s in range(0, count, bs):
                execute(progs[s:s + bs], size=size, device=device)
            sync()

        out["shapes_per_s"][f"blocks_batch_{bs}"] = round(_rate(run_blocks, count, seconds))
        out["shapes_per_s"][f"programs_batch_{bs}"] = round(_rate(run_objects, count, seconds))
    out["load_average_after"] = round(os.getloadavg()[0], 2)  # other work on the cores skews the figures
    return out
