"""``img2prog demo``: the main job end to end on an embedded default.

1. One template program per category, executed, meshed and pictured (``demo.png``).
2. A template chair and a table rendered as photos (a render seed no network was
   trained or validated on), and one Pix3D photo (``../shared/data/pix3d``, chair 0044;
   Pix3D, Sun et al., CVPR 2018, CC BY 4.0), each through ``photo``
   (``photos/<name>/``: program, raw and completed voxels, ``summary.png``).
3. The compare report of those photos against their true shapes (``report.html``,
   ``report.md``, ``compare.json``).
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from img2prog.core import constants as C

PIX3D_DEMO_PHOTO = "img/chair/0044.png"  # the entry of pix3d.json the demo runs
PIX3D = "Pix3D (Sun et al., CVPR 2018), CC BY 4.0"


def default_pix3d() -> Path | None:
    """``../shared/data/pix3d`` next to the working folder or to this checkout, if there."""
    here = Path(__file__).resolve().parents[1]  # the checkout
    for base in (Path.cwd(), here):
        p = base.parent / "shared" / "data" / "pix3d"
        if (p / "pix3d.json").is_file():
            return p
    return None


def template_pictures(out: Path, *, seed: int = 0, progress: bool = True) -> Path:
    """``<category>.prog``, ``.npz`` (key ``voxels``), ``.obj`` for each category and
    ``demo.png`` (all shapes side by side) into ``out``."""
    from tqdm import tqdm

    from img2prog.data.sampling import CATEGORIES, sample_program
    from img2prog.dsl.text import format_program
    from img2prog.executor.mesh import export_mesh, primitives_to_mesh
    from img2prog.executor.symbolic import execute, unroll
    from img2prog.io.atomic import atomic_write_text
    from img2prog.io.voxels import save_voxels
    from img2prog.vis.voxels import render_grid, render_voxels, save_png

    pics, titles = [], []
    for cat in tqdm(CATEGORIES, desc="templates", disable=not progress):
        prog, meta = sample_program(cat, np.random.default_rng([seed, 0]))
        vox = execute(prog)[0].numpy()
        atomic_write_text(out / f"{cat}.prog", f"# {cat}, template {meta.get('template')}, seed {seed}\n"
                          + format_program(prog) + "\n")
        save_voxels(out / f"{cat}.npz", vox)
        export_mesh(primitives_to_mesh(unroll(prog)), out / f"{cat}.obj")
        pics.append(render_voxels(vox, size=320))
        titles.append(f"{cat} ({meta.get('template')})")
    return save_png(out / "demo.png", render_grid(pics, titles=titles, cols=3))


def run_demo(out: Path, *, seed: int = 0, pix3d: Path | None = None, progress: bool = True, log=print) -> dict:
    """Write the demo into ``out`` (module doc); returns the compare result, or None
    where offscreen rendering is missing and no Pix3D photo is there either."""
    from img2prog.completion.compare import compare_items, pix3d_item
    from img2prog.completion.photo import PhotoModels, run_photo, write_photo
    from img2prog.core.errors import Img2ProgError
    from img2prog.io.atomic import ensure_folder

    out = ensure_folder(out)
    template_pictures(out, seed=seed, progress=progress)
    items = []
    try:
        items += _rendered_items(out / "renders", seed=seed, progress=progress)
    except Img2ProgError as e:
        log(f"demo: no rendered photos ({e})")
    pix3d = pix3d or default_pix3d()
    if pix3d is not None:
        from img2prog.io.voxels import load_pix3d_entries

        entries = [e for e in load_pix3d_entries(Path(pix3d) / "pix3d.json") if str(e.img).endswith(PIX3D_DEMO_PHOTO)]
        items += [pix3d_item(e) for e in entries[:1]]
    else:
        log("demo: no Pix3D photo (../shared/data/pix3d not found; give --pix3d DIR)")
    if not items:
        return None
    models = PhotoModels.load()
    for it in items:
        photo, _ = it["load"](it)
        res = run_photo(models, photo["image"], mask=photo.get("mask"), bbox=photo.get("bbox"))
        extra = {"name": it["name"]}
        if it["protocol"]:
            extra["attribution"] = PIX3D
        write_photo(res, out / "photos" / it["name"].replace("/", "-"), extra=extra)
    return compare_items(models, items, out, kind="demo", source="img2prog demo", progress=progress,
                         attribution=PIX3D if pix3d is not None else None)


def _rendered_items(root: Path, *, seed: int, progress: bool) -> list[dict]:
    """A template chair and table rendered as photos (one 256 px view each)."""
    from img2prog.completion.compare import render_items
    from img2prog.render.dataset import RenderSetConfig, write_render_set

    cfg = RenderSetConfig(("chair", "table"), 1, views=1, size=256, seed=C.DEMO_RENDER_SEED + seed)
    write_render_set(root, cfg, progress=progress)
    return render_items(root)
