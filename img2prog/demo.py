"""``img2prog demo``: one template program per category, executed, meshed and pictured;
then the image stage on a rendered photo of the chair (photo -> sketch -> voxels)."""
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
    photo_demo(out, sample_program("chair", np.random.default_rng([seed, 0]))[0], seed=seed)
    return out


def photo_demo(out: Path, program, *, seed: int = 0) -> Path | None:
    """Render one view of ``program`` (``out/photo/``) and reconstruct it with the shipped
    image-stage weights (``out/reconstruction/``, ``summary.png`` there).  Without
    offscreen rendering it says so and returns None: the rest of the demo stands."""
    from img2prog.core.errors import Img2ProgError
    from img2prog.reconstruct import ImageStage, reconstruct_photo, write_reconstruction
    from img2prog.render.dataset import render_program_views

    try:
        render_program_views(program, out / "photo", views=1, size=256, seed=seed)
    except Img2ProgError as e:
        print(f"demo: skipped the photo step ({e})")
        return None
    res = reconstruct_photo(ImageStage.load(), out / "photo" / "v00_rgb.png", mask=out / "photo" / "v00_mask.png")
    write_reconstruction(res, out / "reconstruction", extra={"name": "rendered chair"})
    return out / "reconstruction"
