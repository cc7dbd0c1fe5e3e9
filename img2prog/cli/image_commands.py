"""The image-stage subcommands of ``img2prog``: ``reconstruct`` and ``evaluate-image``.

Wired with ``add_parsers(sub)``; user errors raise
:class:`~img2prog.core.errors.Img2ProgError` (one line, exit code 2, from the main CLI).
"""
from __future__ import annotations

import json
from pathlib import Path

from img2prog.core.errors import InputError

__all__ = ["add_parsers", "cmd_reconstruct", "cmd_evaluate_image", "evaluation_table"]

PIX3D = "Pix3D (Sun et al., CVPR 2018), CC BY 4.0"
from img2prog.core.constants import RENDER_TEST_SEED as TEST_SEED  # training sets use 0, validation sets 1


def _stage(a):
    import torch

    from img2prog.cli.main import _device
    from img2prog.reconstruct import ImageStage

    if getattr(a, "threads", None):
        torch.set_num_threads(a.threads)
    return ImageStage.load(a.sketch_weights, a.voxel_weights, device=_device(a.device))


def cmd_reconstruct(a) -> int:
    from img2prog.reconstruct import reconstruct_photo, reconstruct_pix3d, write_reconstruction

    if (a.image is None) == (a.pix3d is None):
        raise InputError("give either IMAGE or --pix3d pix3d.json")
    if a.pix3d is not None and a.mask is not None:
        raise InputError("--mask goes with IMAGE; a --pix3d entry brings its own mask")
    if a.resume and a.pix3d is None:
        raise InputError("--resume goes with --pix3d (one photo is one step: run it again)")
    stage = _stage(a)
    if a.pix3d is not None:
        res = reconstruct_pix3d(stage, a.pix3d, a.out, progress=not a.quiet, resume=a.resume,
                                log=None if a.quiet else print)
        for row in res["photos"]:
            score = f" IoU {_fmt(row.get('iou'))} CD {_fmt(row.get('cd'))}" if row.get("scored") else ""
            print(f"{row['name']}: mask {row['mask_source']}{score} -> {a.out}/{row['name']}/")
        if "all" in res:
            s = res["all"]
            print(f"{s['photos']} photo(s) scored against their voxel.mat: IoU {_fmt(s['iou'])} "
                  f"(threshold {_fmt(s['threshold'], 2)}) CD {_fmt(s['cd'])} EMD {_fmt(s['emd'])}; {PIX3D}")
        return 0
    res = reconstruct_photo(stage, a.image, mask=a.mask)
    info = write_reconstruction(res, a.out, extra={"name": Path(a.image).stem, "image": str(a.image)})
    note = {"given": "the given mask", "alpha": "the photo's alpha channel",
            "predicted": "the predicted silhouette (no mask given)"}[res["mask_source"]]
    files = "summary.png, voxels.npz, " + ("mesh.obj, " if info["mesh"] else "(no voxel on: no mesh), ")
    print(f"{a.image}: cropped by {note}; {info['voxels_on']} voxels on -> {a.out}/ "
          f"({files}depth/normals/silhouette.png)")
    return 0


def _fmt(v, nd=3) -> str:
    return "-" if v is None else f"{v:.{nd}f}"


def evaluation_table(res: dict) -> str:
    """The evaluation as markdown tables (pasted into the README)."""
    lines = []
    if "renders" in res:
        r = res["renders"]
        sk, vx = r["sketch"], r["voxels"]
        lines += ["Held-out renders (" + f"{sk['samples']} samples of {r['set']})", "",
                  "| depth abs err | depth rel err | normal err (deg) | silhouette IoU | "
                  "voxel IoU / CD (true sketch) | voxel IoU / CD (predicted sketch) |",
                  "|---|---|---|---|---|---|",
                  f"| {_fmt(sk['depth_abs'], 4)} | {_fmt(sk['depth_rel'])} | {_fmt(sk['normal_deg'], 1)} | "
                  f"{_fmt(sk['silhouette_iou'])} | {_fmt(vx['true_sketch']['iou'])} / {_fmt(vx['true_sketch']['cd'])} | "
                  f"{_fmt(vx['predicted_sketch']['iou'])} / {_fmt(vx['predicted_sketch']['cd'])} |", "",
                  "Voxel IoU by category (true sketch / predicted sketch): " + ", ".join(
                      f"{c} {_fmt(v)} / {_fmt(vx['predicted_sketch']['iou_by_category'].get(c))}"
                      for c, v in vx["true_sketch"].get("iou_by_category", {}).items()), ""]
    if "pix3d" in res:
        p = res["pix3d"]
        lines += [f"Pix3D photos ({p['source']}; {PIX3D}), Pix3D protocol", "",
                  "| category | photos | IoU | threshold | CD | EMD |", "|---|---|---|---|---|---|"]
        for c, s in sorted(p.get("by_category", {}).items()):
            lines.append(f"| {c} | {s['photos']} | {_fmt(s['iou'])} | {_fmt(s['threshold'], 2)} | "
                         f"{_fmt(s['cd'])} | {_fmt(s['emd'])} |")
        if "all" in p:
            s = p["all"]
            lines.append(f"| all | {s['photos']} | {_fmt(s['iou'])} | {_fmt(s['threshold'], 2)} | "
                         f"{_fmt(s['cd'])} | {_fmt(s['emd'])} |")
        lines += ["", "Anchor (all Pix3D chairs): MarrNet IoU 0.231, CD 0.144.", ""]
    return "\n".join(lines)


def cmd_evaluate_image(a) -> int:
    from img2prog.data.image_batches import pack_rendered
    from img2prog.io.atomic import atomic_write_text
    from img2prog.training.image import evaluate_sketch, evaluate_voxels

    if a.renders is None and a.pix3d is None and a.render_count == 0:
        raise InputError("nothing to evaluate: give --renders DIR, --pix3d pix3d.json or --render-count N")
    stage = _stage(a)
    out = Path(a.out)
    res = {"sketch_weights": str(a.sketch_weights or "shipped"), "voxel_weights": str(a.voxel_weights or "shipped")}
    renders = a.renders
    if renders is None and a.render_count > 0:  # a fresh test set: seed 2 (training sets use 0, validation 1)
        from img2prog.cli.render_commands import parse_categories
        from img2prog.render.dataset import RenderSetConfig, write_render_set

        renders = out / "renders"
        cfg = RenderSetConfig(parse_categories("all"), a.render_count, 4, stage.size, TEST_SEED, False)
        write_render_set(renders, cfg, workers=a.workers, progress=not a.quiet)
    if renders is not None:
        if not Path(renders).is_dir():
            raise InputError(f"--renders {renders}: no such folder (make one with img2prog render-dataset)")
        pack = pack_rendered(renders, progress=not a.quiet)
        if stage.head.cfg.grid > pack["voxels"].shape[-1]:  # a fine head is also scored at its own grid
            from img2prog.data.fine_voxels import add_fine_voxels

            add_fine_voxels(pack, renders, grid=stage.head.cfg.grid)
        n = min(a.count, len(pack["program"]))
        res["renders"] = {
            "set": str(renders),
            "sketch": evaluate_sketch(stage.sketch, pack, count=n, device=stage.device, progress=not a.quiet),
            "voxels": evaluate_voxels(stage.head, pack, sketch=stage.sketch, count=n, cd_count=min(n, a.cd_count),
                                      device=stage.device, progress=not a.quiet)}
    if a.pix3d is not None:
        from img2prog.reconstruct import reconstruct_pix3d

        p = reconstruct_pix3d(stage, a.pix3d, out / "pix3d", progress=not a.quiet)
        res["pix3d"] = {"source": str(a.pix3d), **{k: p[k] for k in ("all", "by_category") if k in p},
                        "photos": p["photos"]}
    table = evaluation_table(res)
    print(table)
    out.mkdir(parents=True, exist_ok=True)
    atomic_write_text(out / "evaluation.json", json.dumps(res, indent=1) + "\n")
    atomic_write_text(out / "evaluation.md", table + "\n")
    print(f"wrote {out / 'evaluation.json'} and {out / 'evaluation.md'}")
    return 0


def _weights_options(p) -> None:
    p.add_argument("--sketch-weights", type=Path, help="sketch estimator checkpoint (default: shipped)")
    p.add_argument("--voxel-weights", type=Path, help="voxel head checkpoint (default: shipped)")
    p.add_argument("--device", help="cpu (default), cuda, cuda:N")
    p.add_argument("--threads", type=int, help="torch CPU threads")
    p.add_argument("--quiet", action="store_true")


def add_parsers(sub) -> None:
    r = sub.add_parser("reconstruct", help="photo -> depth, normals, silhouette and 32^3 voxels (program frame)",
                       description="PNG or JPEG of any size (RGB, RGBA or grey). With --mask the mask's box is "
                                   "cropped with padding; without one the predicted silhouette is used (and said).")
    r.add_argument("image", nargs="?", type=Path, help="a photo (PNG or JPEG)")
    r.add_argument("--mask", type=Path, help="the object's mask (same size as the photo)")
    r.add_argument("--pix3d", type=Path, help="a pix3d.json: run (and score) every entry")
    r.add_argument("--out", required=True, type=Path, help="output folder")
    r.add_argument("--resume", action="store_true",
                   help="with --pix3d: keep the entries a killed run wrote into OUT (same pix3d.json and weights)")
    _weights_options(r)
    r.set_defaults(run=cmd_reconstruct)

    e = sub.add_parser("evaluate-image", help="held-out evaluation of the image stage (renders, Pix3D photos)")
    e.add_argument("--renders", type=Path, help="a held-out rendered set (img2prog render-dataset, not the training one)")
    e.add_argument("--render-count", type=int, default=0,
                   help="without --renders: render this many test programs per category (seed 2) into OUT/renders")
    e.add_argument("--pix3d", type=Path, help="a pix3d.json whose photos are scored against their voxel.mat")
    e.add_argument("--count", type=int, default=600, help="render samples to evaluate")
    e.add_argument("--cd-count", type=int, default=200, help="of which scored by Chamfer distance")
    e.add_argument("--workers", type=int, default=2, help="processes for --render-count")
    e.add_argument("--out", required=True, type=Path, help="writes evaluation.json, evaluation.md (and pix3d/)")
    _weights_options(e)
    e.set_defaults(run=cmd_evaluate_image)
