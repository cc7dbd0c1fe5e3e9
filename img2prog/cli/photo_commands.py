"""The photo -> program subcommands of ``img2prog``: ``photo`` and ``compare``.

Wired with ``add_parsers(sub)``; user errors raise
:class:`~img2prog.core.errors.Img2ProgError` (one line, exit code 2, from the main CLI).
"""
from __future__ import annotations

from pathlib import Path

from img2prog.core.errors import InputError

__all__ = ["add_parsers", "cmd_photo", "cmd_compare", "load_models"]


def load_models(a):
    import torch

    from img2prog.cli.main import _device
    from img2prog.completion.photo import PhotoModels

    if getattr(a, "threads", None):
        torch.set_num_threads(a.threads)
    for opt in ("sketch_weights", "voxel_weights", "completion_weights", "viewpoint_weights"):
        p = getattr(a, opt, None)
        if p is not None and not Path(p).is_file():
            raise InputError(f"--{opt.replace('_', '-')} {p}: no such checkpoint")
    return PhotoModels.load(sketch_weights=a.sketch_weights, voxel_weights=a.voxel_weights,
                            completion_weights=a.completion_weights, viewpoint_weights=a.viewpoint_weights,
                            device=_device(a.device))


def cmd_photo(a) -> int:
    import time

    from img2prog.completion.photo import run_photo, write_photo

    t0 = time.perf_counter()
    models = load_models(a)
    t1 = time.perf_counter()
    res = run_photo(models, a.image, mask=a.mask)
    res["seconds"] = {"load": t1 - t0, **res["seconds"]}
    info = write_photo(res, a.out, extra={"name": Path(a.image).stem, "image": str(a.image)})
    ev = info["evidence"]
    sil = "-" if ev["silhouette_iou"] is None else f"{ev['silhouette_iou']:.3f}"
    raw = "-" if ev["raw_silhouette_iou"] is None else f"{ev['raw_silhouette_iou']:.3f}"
    print(f"{a.image}: mask {info['mask_source']}; program of {info['voxels_on']['completed']} voxels "
          f"(raw {info['voxels_on']['raw']}), silhouette IoU against the mask {sil} (raw voxels {raw}) -> {a.out}/ "
          f"(program.prog, summary.png, raw.npz, completed.npz, info.json)")
    return 0


def cmd_compare(a) -> int:
    from img2prog.completion.compare import compare_pix3d, compare_renders

    if (a.renders is None) == (a.pix3d is None):
        raise InputError("give either --renders SET or --pix3d pix3d.json")
    if a.batch < 1:
        raise InputError(f"--batch: expected a count >= 1, got {a.batch}")
    if a.workers < 0:
        raise InputError(f"--workers: expected a count >= 0, got {a.workers}")
    models = load_models(a)
    log = None if a.quiet else print
    if a.renders is not None:
        res = compare_renders(models, a.renders, a.out, count=a.count, batch=a.batch, workers=a.workers,
                              resume=a.resume, progress=not a.quiet, log=log)
    else:
        if a.count is not None:
            raise InputError("--count goes with --renders")
        res = compare_pix3d(models, a.pix3d, a.out, batch=a.batch, workers=a.workers, resume=a.resume,
                            progress=not a.quiet, log=log)
    from img2prog.completion.report import report_markdown

    print(report_markdown(res).split("\n## Largest")[0].rstrip())
    print(f"wrote {Path(a.out) / 'compare.json'}, report.md and report.html")
    return 0


def _model_options(p) -> None:
    p.add_argument("--sketch-weights", type=Path, help="sketch estimator checkpoint (default: shipped)")
    p.add_argument("--voxel-weights", type=Path, help="voxel head checkpoint (default: shipped)")
    p.add_argument("--completion-weights", type=Path, help="completion generator checkpoint (default: shipped)")
    p.add_argument("--viewpoint-weights", type=Path, help="viewpoint head checkpoint (default: shipped)")
    p.add_argument("--device", help="cpu (default), cuda, cuda:N")
    p.add_argument("--threads", type=int, help="torch CPU threads")


def add_parsers(sub) -> None:
    p = sub.add_parser("photo", help="photo -> raw voxels -> a shape program that completes them",
                       description="PNG or JPEG of any size (RGB, RGBA or grey). Writes program.prog, raw.npz, "
                                   "completed.npz, raw.obj, completed.obj, summary.png and info.json.")
    p.add_argument("image", type=Path, help="a photo (PNG or JPEG)")
    p.add_argument("--mask", type=Path, help="the object's mask (same size as the photo); default: the alpha "
                   "channel, else the predicted silhouette")
    p.add_argument("--out", required=True, type=Path, help="output folder")
    _model_options(p)
    p.set_defaults(run=cmd_photo)

    c = sub.add_parser("compare", help="raw vs program-completed voxels over many photos, scored against the truth",
                       description="Every view of a rendered set (its mask given) or every entry of a pix3d.json "
                                   "through `photo`; writes compare.json, report.md and report.html.")
    c.add_argument("--renders", type=Path, help="a rendered set (img2prog render-dataset)")
    c.add_argument("--pix3d", type=Path, help="a pix3d.json (Pix3D, CC BY 4.0): scored against each voxel.mat")
    c.add_argument("--out", required=True, type=Path, help="output folder")
    c.add_argument("--count", type=int, help="--renders: the first N views only")
    c.add_argument("--batch", type=int, default=32, help="photos per network pass (default 32)")
    c.add_argument("--workers", type=int, default=0, help="processes computing the scores (CD, EMD, stability; "
                   "default 0: one per core; 1: in this process)")
    c.add_argument("--resume", action="store_true", help="keep the inputs a killed run scored into OUT")
    c.add_argument("--quiet", action="store_true")
    _model_options(c)
    c.set_defaults(run=cmd_compare)
