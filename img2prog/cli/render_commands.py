"""The rendering subcommands of ``img2prog``: ``render-dataset``, ``render``, ``contact-sheet``,
and :func:`bench_render` for ``img2prog bench render``.

Wire them with ``add_parsers(sub)`` on the main parser's subparsers; every command
returns 0 and raises :class:`~img2prog.core.errors.Img2ProgError` subclasses for
user errors (the main CLI prints them as one line, exit code 2).
"""
from __future__ import annotations

import platform
import tempfile
import time
from pathlib import Path

from img2prog.core import constants as C
from img2prog.core.errors import Img2ProgError, InputError
from img2prog.core.memory import usable_cores

__all__ = ["add_parsers", "cmd_render_dataset", "cmd_render", "cmd_contact_sheet", "bench_render",
           "parse_categories"]


def parse_categories(text: str) -> tuple[str, ...]:
    """``"chair,table"`` (or ``"all"``) -> ``("chair", "table")``; unknown names are an error."""
    from img2prog.data.sampling import CATEGORIES

    if str(text).strip() == "all":
        return CATEGORIES
    cats = tuple(c.strip() for c in str(text).split(",") if c.strip())
    if not cats:
        raise Img2ProgError(f"--categories: expected a comma list of {', '.join(CATEGORIES)} (or all)")
    for c in cats:
        if c not in CATEGORIES:
            raise Img2ProgError(f"unknown category {c!r}: expected one of {', '.join(CATEGORIES)} (or all)")
    return cats


def _pix3d_options(a) -> tuple[tuple[str, ...], int, tuple[str, ...] | None]:
    """(categories, count, models) of ``render-dataset`` from --categories, --count,
    --pix3d and --pix3d-models (the categories follow the named models when not given)."""
    models = None
    if a.pix3d_models is not None:
        if a.pix3d is None:
            raise Img2ProgError("--pix3d-models: expected --pix3d DIR too (the Pix3D folder), got none")
        models = tuple(m.strip() for m in a.pix3d_models.split(",") if m.strip())
        if not models:
            raise Img2ProgError("--pix3d-models: expected a comma list of category/NAME, got none")
    if a.categories is None and models is not None:
        from img2prog.render.pix3d import PIX3D_CATEGORIES, check_models

        check_models(a.pix3d, models, half=a.pix3d_half)
        cats = tuple(dict.fromkeys(PIX3D_CATEGORIES[m.split("/", 1)[0]] for m in models))
    else:
        cats = parse_categories(a.categories or "chair,table")
    count = a.count
    if count is None:
        if models is None:
            raise Img2ProgError("--count: expected programs (or Pix3D models) per category, got none")
        count = len(models)
    return cats, count, models


def cmd_render_dataset(a) -> int:
    from img2prog.render.dataset import RenderSetConfig, parse_shard, write_render_set

    cats, count, models = _pix3d_options(a)
    cfg = RenderSetConfig(cats, count, a.views, a.size, a.seed, a.jitter, style=a.style,
                          pix3d=a.pix3d, pix3d_models=models, pix3d_half=a.pix3d_half)
    shard = parse_shard(a.shard)
    res = write_render_set(a.out, cfg, shard=shard, workers=a.workers, progress=not a.quiet)
    part = f" (shard {shard[0]}/{shard[1]})" if shard[1] > 1 else ""
    what = f"Pix3D {cfg.pix3d_half}-half models" if cfg.pix3d is not None else "programs"
    print(f"{a.out}: {res['samples']} samples{part} = {res['programs']} {what} x {cfg.views} views of "
          f"{','.join(cfg.categories)} at {cfg.size}x{cfg.size}, style {cfg.style}, seed {cfg.seed}; "
          f"{res['rendered']} rendered, {res['skipped']} already there; index {res['index']}")
    return 0


def cmd_render(a) -> int:
    from img2prog.io.programs import load_programs
    from img2prog.render.dataset import render_program_views

    items = load_programs(a.program)
    if not 0 <= a.index < len(items):
        raise InputError(f"{a.program}: --index {a.index} out of range (the file holds {len(items)} program(s))")
    res = render_program_views(items[a.index][0], a.out, views=a.views, size=a.size, seed=a.seed,
                               jitter=a.jitter, style=a.style)
    print(f"rendered {res['views']} view(s) of {a.program} -> {res['out']}/ (look at {res['sheet']})")
    return 0


def cmd_contact_sheet(a) -> int:
    from img2prog.render.dataset import contact_sheet
    from img2prog.vis.voxels import save_png

    png = Path(a.png) if a.png else Path(a.dataset) / "contact_sheet.png"
    save_png(png, contact_sheet(a.dataset, samples=a.samples, seed=a.seed, tile=a.tile))
    print(f"wrote {png} ({a.samples} samples: RGB | depth | normals | mask)")
    return 0


def bench_render(*, programs: int = 200, views: int = 5, size: int = C.RENDER_SIZE, workers: int = 2,
                 seed: int = 0, categories=("chair", "table"), out: str | None = None, style: str = "flat") -> dict:
    """Samples/s of ``render-dataset`` with all four maps (RGB, depth, normals, mask) and
    the voxels, files written included (into a temporary folder unless ``out``).

    ``programs`` are split evenly over ``categories``; ``samples_per_s`` is the steady
    wall-clock rate after the first program is done (worker start-up excluded),
    ``overall_per_s`` counts everything from the call on; ``samples_per_cpu_s`` is
    samples per CPU-second of all processes, start-up included, and
    ``steady_samples_per_cpu_s`` the same after start-up, from the workers' own CPU
    time (what one free core does: other load on a shared machine changes it little).
    ``style`` names the render style (``photo``: reported as ``"style"``).
    """
    from img2prog.render.dataset import RenderSetConfig, write_render_set

    cats = parse_categories(",".join(categories)) if not isinstance(categories, str) else parse_categories(categories)
    per_cat = max(1, -(-int(programs) // len(cats)))
    cfg = RenderSetConfig(cats, per_cat, views, size, seed, style=style)
    stamps: list[tuple[float, int, float]] = []

    def on_sample(n: int, cpu: float) -> None:
        stamps.append((time.perf_counter(), n, cpu))

    cpu0 = _cpu_seconds()
    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory(prefix="img2prog-bench-render-") as tmp:
        res = write_render_set(out or tmp, cfg, workers=workers, progress=False, on_sample=on_sample)
        total = time.perf_counter() - t0  # before the temporary folder is removed
        cpu = _cpu_seconds() - cpu0
    if res["rendered"] == 0:
        raise InputError(f"{out}: already holds this set, nothing was rendered; use an empty --out")
    first_t = stamps[0][0]
    later = sum(n for _, n, _ in stamps[1:])
    steady_cpu = sum(c for _, _, c in stamps[1:])
    steady = later / (stamps[-1][0] - first_t) if len(stamps) > 1 and stamps[-1][0] > first_t else float("nan")
    extra = {} if cfg.style == "flat" else {"style": cfg.style}
    return {
        **extra,
        "what": "render-dataset: RGB + depth + normals + mask PNGs, voxels, meta",
        "size": size, "views": views, "programs": cfg.programs, "samples": res["samples"],
        "workers": workers, "samples_per_s": round(steady, 1),
        "overall_per_s": round(res["samples"] / total, 1), "seconds": round(total, 2),
        "samples_per_cpu_s": round(res["samples"] / cpu, 1) if cpu > 0 else None,
        "steady_samples_per_cpu_s": round(later / steady_cpu, 1) if steady_cpu > 0 else None,
        "cpu": platform.processor() or platform.machine(), "cores": usable_cores(),
    }


def _cpu_seconds() -> float:
    """CPU seconds (user + system) of this process and its finished children (the workers)."""
    import resource

    own, kids = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(resource.RUSAGE_CHILDREN)
    return own.ru_utime + own.ru_stime + kids.ru_utime + kids.ru_stime


def add_parsers(sub) -> None:
    """Add ``render-dataset``, ``render`` and ``contact-sheet`` to the ``img2prog`` subparsers."""
    from img2prog.render.styles import STYLES

    r = sub.add_parser("render-dataset",
                       help="render template programs into a training set (RGB, depth, normals, mask, voxels)",
                       description="Sharded, resumable, deterministic. A sample is one view of one "
                                   "program: the set holds count x categories x views samples. "
                                   "--style photo: photo-like views (35 mm-equivalent 25-70 mm lenses, "
                                   "elevation -5 to 45, roll +-10 degrees, 1 view in 10 cut by the frame; "
                                   "textured wood/fabric/metal/plastic; background-coloured ambient + "
                                   "point lights; blurred photograph backgrounds; 256 px). --pix3d DIR: "
                                   "Pix3D train-half models (split.json) instead of programs, supervised "
                                   "with their voxels; test-half models are refused. Pix3D: Sun et al., "
                                   "CVPR 2018, CC BY 4.0.")
    r.add_argument("--categories", default=None,
                   help="comma list, or all (default chair,table; with --pix3d-models, theirs)")
    r.add_argument("--count", type=int, default=None,
                   help="programs per category (with --pix3d: at most this many models per category)")
    r.add_argument("--views", type=int, default=5, help="views per program (default 5)")
    r.add_argument("--size", type=int, default=None,
                   help=f"picture side (default {C.RENDER_SIZE}; the photo style {STYLES['photo'].size})")
    r.add_argument("--style", choices=tuple(STYLES), default="flat",
                   help="how views look: flat (default, the original look) or photo (see above)")
    r.add_argument("--pix3d", default=None, metavar="DIR",
                   help="render this Pix3D folder's train-half models (model/*/*/voxel.mat, split.json); "
                        "desk -> table, bookcase and wardrobe -> cabinet")
    r.add_argument("--pix3d-models", default=None, metavar="LIST",
                   help="with --pix3d: only these models (comma list of category/NAME)")
    r.add_argument("--pix3d-half", choices=("train", "test"), default="train",
                   help="with --pix3d: the split's half (test: a set to evaluate on, which every trainer refuses)")
    r.add_argument("--seed", type=int, default=0)
    r.add_argument("--out", required=True, type=Path, help="set folder (made if missing; rerun to resume)")
    r.add_argument("--workers", type=int, default=1, help="processes, one renderer each (default 1)")
    r.add_argument("--shard", default="0/1", help="I/K: render only programs g with g %% K == I (default 0/1)")
    r.add_argument("--jitter", action="store_true", help="bake mild blur/noise/colour jitter into the RGB")
    r.add_argument("--quiet", action="store_true", help="no progress bar")
    r.set_defaults(run=cmd_render_dataset)

    o = sub.add_parser("render", help="render views of one program for a person to look at (+ sheet.png)")
    o.add_argument("program", help=".prog, .jsonl or label .npy")
    o.add_argument("--out", required=True, type=Path)
    o.add_argument("--index", type=int, default=0, help="which program of a multi-program file (default 0)")
    o.add_argument("--views", type=int, default=8)
    o.add_argument("--size", type=int, default=256)
    o.add_argument("--seed", type=int, default=0)
    o.add_argument("--jitter", action="store_true")
    o.add_argument("--style", choices=tuple(STYLES), default="flat", help="flat (default) or photo")
    o.set_defaults(run=cmd_render)

    s = sub.add_parser("contact-sheet", help="picture of a rendered set: RGB | depth | normals | mask rows")
    s.add_argument("dataset", type=Path, help="a render-dataset folder")
    s.add_argument("--png", type=Path, help="output picture (default DATASET/contact_sheet.png)")
    s.add_argument("--samples", type=int, default=8)
    s.add_argument("--seed", type=int, default=0, help="which samples (drawn at random)")
    s.add_argument("--tile", type=int, help="resize each map to this side")
    s.set_defaults(run=cmd_contact_sheet)
