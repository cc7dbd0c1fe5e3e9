"""``img2prog demo``: one template program per category, executed, meshed and pictured."""
from __future__ import annotations

from pathlib import Path

import numpy as np


def run_demo(out: Path, *, seed: int = 0, progress: bool = True) -> Path:
    """Write ``<category>.prog``, ``.npz`` (key ``voxels``), ``.obj`` for each category and
    ``demo.png`` (all shapes side by side) into ``out``; returns ``out``."""
    from tqdm import tqdm

    from img2prog.data.sampling import CATEGORIES, sample_program
    from img2prog.dsl.text import format_program
    from img2prog.executor.mesh import export_mesh, primitives_to_mesh
    from img2prog.executor.symbolic import execute, unroll
    from img2prog.io.atomic import atomic_write_text
    from img2prog.io.voxels import save_voxels
    from img2prog.vis.voxels import render_grid, render_voxels, save_png

    out = Path(out)
    pics, titles = [], []
    for cat in tqdm(CATEGORIES, desc="demo", disable=not progress):
        prog, meta = sample_program(cat, np.random.default_rng([seed, 0]))
        vox = execute(prog)[0].numpy()
        atomic_write_text(out / f"{cat}.prog", f"# {cat}, template {meta.get('template')}, seed {seed}\n"
                          + format_program(prog) + "\n")
        save_voxels(out / f"{cat}.npz", vox)
        export_mesh(primitives_to_mesh(unroll(prog)), out / f"{cat}.obj")
        pics.append(render_voxels(vox, size=320))
        titles.append(f"{cat} ({meta.get('template')})")
    save_png(out / "demo.png", render_grid(pics, titles=titles, cols=3))
    return out
