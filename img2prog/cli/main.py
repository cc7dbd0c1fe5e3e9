"""The ``img2prog`` command.  One thin argparse front; the work is in the library.

Every user error (an :class:`~img2prog.core.errors.Img2ProgError`, a bad option)
prints one line ``img2prog: error: ...`` on stderr and exits with code 2.
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from img2prog.core import constants as C
from img2prog.core.errors import Img2ProgError, InputError


class _Parser(argparse.ArgumentParser):
    def error(self, message: str):  # one line, exit 2, as for every other bad input
        self.exit(2, f"{self.prog}: error: {message} (see --help)\n")


def _device(name: str | None):
    import torch

    if name is None:
        return torch.device("cpu")
    try:
        dev = torch.device(name)
    except RuntimeError:
        raise InputError(f"unknown device {name!r}: expected cpu, cuda or cuda:N") from None
    if dev.type == "cuda" and not torch.cuda.is_available():
        raise InputError(f"device {name!r} asked for, but CUDA is not available here")
    return dev


# ---------------------------------------------------------------- commands
def cmd_execute(a) -> int:
    import numpy as np

    from img2prog.executor.symbolic import execute
    from img2prog.io.programs import load_programs
    from img2prog.io.voxels import save_voxels

    items = load_programs(a.program)
    progs = [p for p, _ in items]
    vox = execute(progs, size=a.size, device=_device(a.device)).cpu().numpy()
    save_voxels(a.out, vox[0] if len(progs) == 1 else vox)
    if a.png:
        from img2prog.vis.voxels import render_grid, render_voxels, save_png

        pics = [render_voxels(v) for v in vox[:16]]
        save_png(a.png, pics[0] if len(pics) == 1 else render_grid(pics))
    if a.mesh:
        from img2prog.executor.mesh import export_mesh, primitives_to_mesh
        from img2prog.executor.symbolic import unroll

        if len(progs) != 1:
            raise InputError(f"--mesh takes one program, {a.program} holds {len(progs)}")
        export_mesh(primitives_to_mesh(unroll(progs[0]), grid_size=a.size, union=a.union), a.mesh)
    print(f"executed {len(progs)} program(s) -> {a.out} ({int(np.count_nonzero(vox))} voxels on)")
    return 0


def cmd_convert(a) -> int:
    from img2prog.io.programs import load_programs, save_programs

    items = load_programs(a.input)
    save_programs(a.output, items, form=a.form)
    print(f"converted {len(items)} program(s): {a.input} -> {a.output}")
    return 0


def cmd_show(a) -> int:
    from img2prog.io.voxels import load_voxels
    from img2prog.vis.voxels import render_grid, render_voxels, save_png

    grids, titles = [], []
    for p in a.voxels:
        v = load_voxels(p, stack=True)
        if v.ndim == 4:  # a stack, as `execute` writes for several programs
            grids += list(v)
            titles += [f"{Path(p).stem}[{i}]" for i in range(len(v))]
        else:
            grids.append(v)
            titles.append(Path(p).stem)
        shape = v.shape[-3:]
        if len(set(shape)) != 1:
            raise InputError(f"{p}: expected a cubic grid (N, N, N), got shape {tuple(shape)}")
        if not v.any():  # a NaN grid reads as empty, as `metrics` reads it
            raise InputError(f"{p}: expected at least one voxel on (>= 0.5, NaN counts as off), got an empty grid "
                             f"of shape {tuple(v.shape)}")
    pics = [render_voxels(g, size=a.size) for g in grids]
    save_png(a.png, pics[0] if len(pics) == 1 and not a.titles else render_grid(pics, titles=titles, cols=a.cols))
    print(f"wrote {a.png} ({len(pics)} shape(s))")
    return 0


def cmd_metrics(a) -> int:
    from img2prog.io.voxels import load_shape
    from img2prog.metrics.shape import shape_metrics

    ref, pred = load_shape(a.reference), load_shape(a.prediction)
    print(json.dumps(shape_metrics(ref, pred), indent=None))
    return 0


def cmd_sample(a) -> int:
    from img2prog.data.shards import SampleSetConfig, write_sample_set

    cfg = SampleSetConfig(a.category, a.seed, a.count, a.shard_size, a.size)
    index = write_sample_set(a.out, cfg, progress=not a.quiet, device=_device(a.device))
    print(f"{a.out}: {cfg.count} {cfg.category} samples in {index['shards']} shard(s), seed {cfg.seed}")
    return 0


def cmd_demo(a) -> int:
    from img2prog.demo import run_demo

    if a.pix3d is not None and not (a.pix3d / "pix3d.json").is_file():
        raise InputError(f"--pix3d {a.pix3d}: no pix3d.json there")
    res = run_demo(a.out, seed=a.seed, pix3d=a.pix3d, progress=not a.quiet)
    if res is not None:
        for r in res["inputs"]:
            print(f"{r['name']}: IoU raw {r['raw']['iou']:.3f} -> completed {r['completed']['iou']:.3f} "
                  f"(photos/{r['name'].replace('/', '-')}/summary.png)")
    print(f"demo written to {a.out}/ (open {a.out / 'demo.png'}" + ("" if res is None else f" and {a.out / 'report.html'}")
          + ")")
    return 0


def cmd_bench(a) -> int:
    if a.what == "executor":
        from img2prog.bench import bench_executor

        print(json.dumps(bench_executor(count=a.count or 1024, batch_sizes=a.batch or [1, 256], size=a.size or 32,
                                        seconds=a.seconds, device=_device(a.device), seed=a.seed), indent=1))
    elif a.what == "infer":
        from img2prog.inference import bench_infer, pool_size

        count = a.count or 256
        for bs in a.batch or [64]:
            workers = pool_size(0 if a.workers is None else _workers(a.workers), -(-count // bs))
            print(json.dumps(bench_infer(batch=bs, count=count, weights=a.weights, second=_second(a),
                                         workers=workers, device=_device(a.device), seed=a.seed, **_search(a))))
    elif a.what == "photo":
        from img2prog.bench import bench_photo

        print(json.dumps(bench_photo(runs=a.count or 3, batch=(a.batch or [32])[0], seed=a.seed,
                                     device=None if a.device is None else _device(a.device)), indent=1))
    elif a.what == "serve":
        from img2prog.serve.bench import bench_edits

        print(json.dumps(bench_edits(a.count or 200), indent=1))
    elif a.what.startswith("train-"):
        from img2prog.bench import bench_train

        if a.threads:
            import torch
            torch.set_num_threads(a.threads)
        print(json.dumps(bench_train(what=a.what[len("train-"):], steps=a.count or 5, preset=a.preset,
                                     batch=(a.batch or [None])[0], device=_device(a.device), seed=a.seed)))
    else:
        from img2prog.cli.render_commands import bench_render

        print(json.dumps(bench_render(programs=a.count or 200, views=a.views, size=a.size or 128,
                                      workers=2 if a.workers is None else a.workers, seed=a.seed), indent=1))
    return 0


def cmd_evaluate(a) -> int:
    import torch

    if a.what == "real":
        from img2prog.cli.adapt_commands import cmd_evaluate_real

        return cmd_evaluate_real(a)
    for opt in ("pix3d", "out", "adapted"):
        if getattr(a, opt) is not None:
            raise InputError(f"--{opt} is an option of `evaluate real`")

    if a.threads:
        torch.set_num_threads(a.threads)
    dev = _device(a.device)
    if a.what != "completion" and a.renders is not None:
        raise InputError("--renders is an option of `evaluate completion`")
    if a.what == "completion":
        res = _evaluate_completion(a, dev)
    elif a.what == "generator":
        from img2prog.inference import load_generators, second_of
        from img2prog.training.generator import evaluate_generator

        if a.resume and a.json is None:
            raise InputError("--resume needs --json PATH: the running counts are kept beside it")
        model = load_generators(a.weights, second=_second(a), device=dev)
        search = _search(a)
        second = str(a.second) if a.second else "shipped" if second_of(model) else None
        kept = None if a.json is None else _progress_path(a.json)
        res = {**search, "second": second, **evaluate_generator(model, count=a.count or 5000, seed=a.seed, device=dev,
                                                                progress=not a.quiet,
                                                                workers=_workers(a.workers, auto=True),
                                                                progress_file=kept, resume=a.resume, **search)}
    else:
        if a.resume:
            raise InputError("--resume is an option of `evaluate generator`")
        for opt in ("refine", "polish", "retry"):
            if getattr(a, opt) is not None:
                raise InputError(f"--{opt} is an option of `evaluate generator`")
        for opt in ("no_settle", "workers", "second", "no_second"):
            if getattr(a, opt):
                raise InputError(f"--{opt.replace('_', '-')} is an option of `evaluate generator`")
        from img2prog.inference import load_neural_executor
        from img2prog.training.executor import evaluate_executor

        model = load_neural_executor(a.weights, device=dev)
        res = evaluate_executor(model, count=a.count or 30000, seed=a.seed, device=dev)
    res = {"weights": str(a.weights or "shipped"), "seed": a.seed, **res}
    wrong = res.pop("wrong", None)  # generator: the misses, programs and all, go to --json only
    print(json.dumps(res if wrong is None else {**res, "wrong": len(wrong)}, indent=1))
    if a.json:
        from img2prog.io.atomic import atomic_write_text

        atomic_write_text(a.json, json.dumps(res if wrong is None else {**res, "wrong": wrong}, indent=1) + "\n")
        if a.what == "generator":
            _progress_path(a.json).unlink(missing_ok=True)  # the result is written: nothing to resume
    return 0


def _evaluate_completion(a, dev) -> dict:
    """`evaluate completion --renders SET`: the completion generator alone on a rendered
    set's image-stage pairs (the figure its training checks)."""
    from img2prog.completion.pairs import build_pairs
    from img2prog.completion.training import evaluate_completion
    from img2prog.inference import load_generator, shipped_weights
    from img2prog.reconstruct import ImageStage

    if a.renders is None:
        raise InputError("evaluate completion needs --renders SET (a rendered set, img2prog render-dataset)")
    if not (Path(a.renders) / "dataset.json").is_file():
        raise InputError(f"--renders {a.renders}: not a rendered set (no dataset.json)")
    for opt in ("resume", "second", "no_second", "no_settle", "refine", "polish", "retry"):
        if getattr(a, opt):
            raise InputError(f"--{opt.replace('_', '-')} is an option of `evaluate generator`")
    model = load_generator(a.weights or shipped_weights("completion"), device=dev)
    pairs = build_pairs(a.renders, ImageStage.load(device=dev), progress=not a.quiet)
    return {"renders": str(a.renders), **evaluate_completion(model, pairs, count=a.count, device=dev)}


def _progress_path(json_path: Path) -> Path:
    """Where `evaluate generator --json PATH` keeps its running counts: PATH.progress."""
    return json_path.with_name(json_path.name + ".progress")


def _search(a) -> dict:
    """--refine, --polish and --retry, checked, with their defaults."""
    out = {}
    for opt, default in (("refine", C.REFINE_SLOTS), ("polish", C.POLISH_ROUNDS), ("retry", C.RETRY_BLOCKS)):
        v = getattr(a, opt)
        if v is not None and v < 0:
            raise InputError(f"--{opt}: expected a count >= 0, got {v}")
        out[opt] = default if v is None else v
    out["settle"] = not a.no_settle
    return out


def _second(a):
    """--second PATH / --no-second -> the ``second`` of :func:`img2prog.inference.load_generators`."""
    if a.second and a.no_second:
        raise InputError("--second and --no-second: expected one of them, got both")
    if a.second:
        if not Path(a.second).is_file():
            raise InputError(f"--second {a.second}: no such checkpoint")
        return a.second
    return False if a.no_second else None


def _workers(n: int, *, auto: bool = False) -> int:
    """--workers, checked (0 means one per usable core where ``auto``)."""
    if n < (0 if auto else 1):
        raise InputError(f"--workers: expected a count >= {0 if auto else 1}, got {n}")
    return n


def cmd_infer(a) -> int:
    from img2prog.inference import infer_folder

    rows = infer_folder(a.shapes, a.out, weights=a.weights, second=_second(a), device=_device(a.device),
                        batch_size=a.batch_size,
                        workers=_workers(a.workers, auto=True), progress=not a.quiet, pictures=not a.no_png,
                        resume=a.resume, log=lambda m: print(m, file=sys.stderr), **_search(a))
    ious = [r["iou"] for r in rows]
    print(f"{len(rows)} shape(s) -> {a.out}/ (mean IoU {sum(ious) / max(len(ious), 1):.3f}; see metrics.json)")
    folders = sorted({r["folder"] for r in rows})
    if len(folders) > 1:
        for f in folders:
            v = [r["iou"] for r in rows if r["folder"] == f]
            print(f"  {f or '.'}: {len(v)} shape(s), mean IoU {sum(v) / len(v):.3f}")
    return 0


def cmd_train(a) -> int:
    import dataclasses

    if a.what == "generator":
        from img2prog.training.generator import PRESETS, train_generator as train
    elif a.what == "executor":
        from img2prog.training.executor import PRESETS, train_executor as train
    elif a.what == "completion":
        from img2prog.completion.training import PRESETS, train_completion as train
    elif a.what == "viewpoint":
        from img2prog.completion.viewpoint import PRESETS, train_viewpoint as train
    else:
        from img2prog.training.image import PRESETS as ALL, train_image as train
        PRESETS = ALL[a.what]
    if a.preset not in PRESETS:
        raise InputError(f"unknown preset {a.preset!r}: expected one of {', '.join(PRESETS)}")
    cfg = PRESETS[a.preset]
    over = {k: v for k, v in {"steps": a.steps, "batch": a.batch, "lr": a.lr, "seed": a.seed,
                              "eval_every": a.eval_every, "eval_count": a.eval_count}.items() if v is not None}
    image = {"train_set": a.train_set, "val_set": a.val_set, "sketch": a.sketch}
    if a.what != "completion" and a.train_set is not None:
        if len(a.train_set) > 1:
            raise InputError(f"--train-set: `train {a.what}` takes one set, got {len(a.train_set)}")
        image["train_set"] = a.train_set[0]
    if a.init is not None:
        if not Path(a.init).is_file():
            raise InputError(f"--init {a.init}: no such checkpoint")
        over["init"] = str(a.init)
    if a.what == "completion":
        if a.sketch:
            raise InputError("--sketch is an option of `train voxel|viewpoint`")
        for k in ("train_set", "val_set"):
            for v in ([] if image[k] is None else image[k] if k == "train_set" else [image[k]]):
                if not Path(v).is_dir():
                    raise InputError(f"--{k.replace('_', '-')} {v}: no such folder (make one with img2prog render-dataset)")
        if a.train_set is not None:
            over["train_sets"] = tuple(str(v) for v in a.train_set)
        if a.val_set is not None:
            over["val_set"] = str(a.val_set)
    elif a.what in ("sketch", "voxel", "viewpoint"):
        if a.what == "sketch" and a.sketch:
            raise InputError("--sketch is an option of `train voxel`")
        for k in ("train_set", "val_set"):
            if image[k] is not None and not Path(image[k]).is_dir():
                raise InputError(f"--{k.replace('_', '-')} {image[k]}: no such folder (make one with img2prog render-dataset)")
        over.update({k: str(v) for k, v in image.items() if v is not None and hasattr(cfg, k)})
    elif any(v is not None for v in image.values()):
        raise InputError("--train-set, --val-set and --sketch are options of `train sketch|voxel|completion|viewpoint`")
    cfg = dataclasses.replace(cfg, **over)
    if a.threads:
        import torch
        torch.set_num_threads(a.threads)
    result = train(cfg, a.out, resume=a.resume, device=a.device, progress=not a.quiet)
    print(json.dumps({k: v for k, v in result.items() if k != "metrics"}))
    return 0


# ---------------------------------------------------------------- parser
REFINE_HELP = (f"second choices tried for K argument slots per block, kept when they raise the IoU with "
               f"the input (0: the network alone; default {C.REFINE_SLOTS})")
POLISH_HELP = (f"then up to R whole-program edits per shape (an argument +-1, a face moved), each kept when it "
               "raises the IoU with the input; with it, shapes still not drawn exactly are also decoded on by one "
               "more block, their tilted backs and segments refitted and their programs polished again from edits that keep "
               f"the IoU (0: none of these; default {C.POLISH_ROUNDS})")
RETRY_HELP = (f"then decode shapes not drawn exactly (IoU >= {C.RETRY_MIN_IOU}) again, once for each of their B least "
              "certain blocks with its first token set to the second choice, and once without refinement where "
              "it changed their first decoding; with polishing, shapes drawn worse than that are decoded again "
              f"with every statement ID as the first token of each of their first {C.RESCUE_BLOCKS} blocks; the best "
              f"drawing is kept when it raises the IoU (0: none; default {C.RETRY_BLOCKS})")
SETTLE_HELP = ("keep the program as the network and the search wrote it (default: its canonical form, as template "
               "labels are written: blocks sorted, hidden blocks dropped, hidden faces moved to where parts meet, "
               "a face two parts of one footprint share lowered, parts that draw as one merged, rotations started "
               "at their least angle; the drawing unchanged)")

SECOND_HELP = ("with --retry and --polish, shapes the search leaves not drawn exactly (or drawn only as no template "
               "would) are inferred again by this second generator, whose program is kept where it draws better "
               "(default: the shipped second generator with the shipped weights, none with --weights)")


def _second_options(p, prefix: str = "") -> None:
    p.add_argument("--second", type=Path, metavar="CKPT", help=prefix + SECOND_HELP)
    p.add_argument("--no-second", action="store_true", help=prefix + "no second generator")


def build_parser() -> argparse.ArgumentParser:
    p = _Parser(prog="img2prog", description="Photos and voxel shapes of furniture to 3D shape programs.")
    sub = p.add_subparsers(dest="command", required=True, parser_class=_Parser)

    e = sub.add_parser("execute", help="execute a program file to voxels (and a picture, a mesh)")
    e.add_argument("program", help=".prog, .jsonl or reference label .npy")
    e.add_argument("--out", required=True, help="voxels .npz (key `voxels`), .npy or .binvox")
    e.add_argument("--png", help="picture of the shape(s)")
    e.add_argument("--mesh", help="mesh of the parts: .obj, .glb, .ply or .stl")
    e.add_argument("--union", action="store_true", help="boolean-union the part meshes (manifold3d)")
    e.add_argument("--size", type=int, default=32, help="grid side N (default 32)")
    e.add_argument("--device", help="cpu (default), cuda, cuda:N")
    e.set_defaults(run=cmd_execute)

    c = sub.add_parser("convert", help="convert programs between .prog, .jsonl and reference label .npy")
    c.add_argument("input")
    c.add_argument("output")
    c.add_argument("--form", choices=["labels", "blocks"], default="labels",
                   help=".npy output: flat labels (N, 20, 8) or blocks (N, 10, 3, 8)")
    c.set_defaults(run=cmd_convert)

    s = sub.add_parser("show", help="picture of one or several voxel grids, side by side")
    s.add_argument("voxels", nargs="+", help=".npz/.npy/.binvox/.mat files")
    s.add_argument("--png", required=True)
    s.add_argument("--size", type=int, default=384, help="pixels per shape")
    s.add_argument("--cols", type=int, help="shapes per row")
    s.add_argument("--titles", action="store_true", help="title a single shape too")
    s.set_defaults(run=cmd_show)

    m = sub.add_parser("metrics", help="IoU, CD, EMD, stability, connectivity of B against A, as JSON")
    m.add_argument("reference")
    m.add_argument("prediction")
    m.set_defaults(run=cmd_metrics)

    sa = sub.add_parser("sample", help="sample template programs and their voxels into shards (resumable)")
    sa.add_argument("--category", required=True)
    sa.add_argument("--count", type=int, required=True)
    sa.add_argument("--seed", type=int, default=0)
    sa.add_argument("--out", required=True, type=Path)
    sa.add_argument("--shard-size", type=int, default=1000)
    sa.add_argument("--size", type=int, default=32)
    sa.add_argument("--device")
    sa.add_argument("--quiet", action="store_true", help="no progress bar")
    sa.set_defaults(run=cmd_sample)

    d = sub.add_parser("demo", help="the main job end to end: a rendered chair and table and a Pix3D photo "
                                    "-> programs -> the compare report; one template program per category")
    d.add_argument("--out", default="img2prog-demo", type=Path)
    d.add_argument("--pix3d", type=Path, help="a Pix3D folder holding pix3d.json (default: ../shared/data/pix3d)")
    d.add_argument("--seed", type=int, default=0)
    d.add_argument("--quiet", action="store_true")
    d.set_defaults(run=cmd_demo)

    i = sub.add_parser("infer", help="infer programs for voxel shapes (a file or a folder)")
    i.add_argument("shapes", help=".npz/.npy/.binvox/.mat file or a folder of them")
    i.add_argument("--out", required=True, type=Path)
    i.add_argument("--weights", help="generator checkpoint (default: the shipped weights)")
    _second_options(i)
    i.add_argument("--batch-size", type=int, default=64)
    i.add_argument("--workers", type=int, default=0,
                   help="CPU processes, each inferring whole batches (default 0: one per usable core "
                        "from 4 batches on)")
    i.add_argument("--device")
    i.add_argument("--no-png", action="store_true", help="skip the per-shape pictures")
    i.add_argument("--resume", action="store_true",
                   help="continue a killed run into OUT: batches it finished (OUT/infer-progress.jsonl) are kept "
                        "when inputs, weights, batch size and search are the same")
    i.add_argument("--refine", type=int, metavar="K", help=REFINE_HELP)
    i.add_argument("--polish", type=int, metavar="R", help=POLISH_HELP)
    i.add_argument("--retry", type=int, metavar="B", help=RETRY_HELP)
    i.add_argument("--no-settle", action="store_true", help=SETTLE_HELP)
    i.add_argument("--quiet", action="store_true")
    i.set_defaults(run=cmd_infer)

    ev = sub.add_parser("evaluate", help="held-out evaluation of the generator, the neural executor, the "
                                         "completion generator, or generators on real shapes (real)")
    ev.add_argument("what", choices=["generator", "executor", "completion", "real"])
    ev.add_argument("--renders", type=Path, help="completion: a rendered set whose image-stage pairs are scored")
    ev.add_argument("--weights", help="checkpoint (default: the shipped weights)")
    _second_options(ev, "generator: ")
    ev.add_argument("--count", type=int, help="held-out shapes (generator: 5000) or blocks (executor: 30000)")
    ev.add_argument("--seed", type=int, default=C.EVAL_SEED, help="held-out stream (training never uses it)")
    ev.add_argument("--json", type=Path, help="also write the result here (generator: with each shape not exactly "
                    "right, its stream index, category, IoU and both programs, under \"wrong\"; the running counts "
                    "go to PATH.progress until it is written)")
    ev.add_argument("--resume", action="store_true",
                    help="generator: continue a killed evaluation from PATH.progress of its --json PATH "
                         "(the same weights, stream and search)")
    ev.add_argument("--refine", type=int, metavar="K", help="generator: " + REFINE_HELP)
    ev.add_argument("--polish", type=int, metavar="R", help="generator: " + POLISH_HELP)
    ev.add_argument("--retry", type=int, metavar="B", help="generator: " + RETRY_HELP)
    ev.add_argument("--no-settle", action="store_true", help="generator: " + SETTLE_HELP)
    ev.add_argument("--threads", type=int)
    ev.add_argument("--workers", type=int, default=0,
                    help="generator: CPU processes, each inferring whole batches (default 0: one per "
                         "usable core from 4 batches on)")
    ev.add_argument("--device")
    ev.add_argument("--quiet", action="store_true")
    from img2prog.cli.adapt_commands import add_real_options

    add_real_options(ev)
    ev.set_defaults(run=cmd_evaluate)

    t = sub.add_parser("train", help="train the program generator, the neural program executor, "
                                     "the 2.5D sketch estimator, the voxel head, the completion generator "
                                     "or the viewpoint head")
    t.add_argument("what", choices=["generator", "executor", "sketch", "voxel", "completion", "viewpoint"])
    t.add_argument("--out", required=True, type=Path, help="run folder (checkpoints, config.json, log.jsonl)")
    t.add_argument("--preset", default="default", help="a named config (default, tiny; generator also canonical, narrow, budget, "
                   "budget-chairs; sketch also fine (256 px); voxel also fine (64^3 head, 256 px sketches, thin-part "
                   "weights, reprojection) and tiny-fine)")
    t.add_argument("--resume", action="store_true", help="continue from OUT/last.pt")
    t.add_argument("--steps", type=int)
    t.add_argument("--batch", type=int)
    t.add_argument("--lr", type=float)
    t.add_argument("--seed", type=int)
    t.add_argument("--eval-every", type=int)
    t.add_argument("--eval-count", type=int)
    t.add_argument("--train-set", type=Path, action="append", help="sketch/voxel/completion/viewpoint: a rendered "
                   "set (img2prog render-dataset; never the seed-2 test set); completion: repeat it for several")
    t.add_argument("--val-set", type=Path, help="sketch/voxel/completion/viewpoint: a held-out rendered set "
                   "(another seed) for the periodic check and best.pt")
    t.add_argument("--sketch", type=Path, help="voxel: a sketch checkpoint whose predictions feed part of each batch")
    t.add_argument("--init", type=Path, help="start from the weights of this checkpoint of the same network "
                   "(generator, executor: those whose names and shapes fit)")
    t.add_argument("--threads", type=int, help="torch CPU threads")
    t.add_argument("--device", help="cpu (default), cuda; under torchrun each rank takes its own")
    t.add_argument("--quiet", action="store_true")
    t.set_defaults(run=cmd_train)

    b = sub.add_parser("bench", help="benchmarks (speed figures for the README)")
    b.add_argument("what", choices=["executor", "infer", "render", "photo", "serve", "train-generator", "train-executor"])
    b.add_argument("--weights", help="generator checkpoint for `bench infer` (default: shipped)")
    _second_options(b, "infer: ")
    b.add_argument("--refine", type=int, metavar="K", help="infer: " + REFINE_HELP)
    b.add_argument("--polish", type=int, metavar="R", help="infer: " + POLISH_HELP)
    b.add_argument("--retry", type=int, metavar="B", help="infer: " + RETRY_HELP)
    b.add_argument("--no-settle", action="store_true", help="infer: " + SETTLE_HELP)
    b.add_argument("--count", type=int,
                   help="template programs (executor 1024, infer 256, render 200 split over chair and table); "
                        "train-*: timed steps (5); photo: runs of the single command (3)")
    b.add_argument("--batch", type=int, nargs="+", help="batch sizes (executor 1 256, infer 64; "
                   "train-*: one, the config's by default; photo: photos in the batched run, 32)")
    b.add_argument("--size", type=int, help="grid side (executor 32) or image side (render 128)")
    b.add_argument("--views", type=int, default=5, help="render: views per program")
    b.add_argument("--workers", type=int, help="processes (render: 2; infer: one per usable core from 4 batches on)")
    b.add_argument("--seconds", type=float, default=5.0, help="time per measurement")
    b.add_argument("--threads", type=int, help="train-*: torch CPU threads")
    b.add_argument("--preset", default="default", help="train-*: the config of `img2prog train` to time")
    b.add_argument("--seed", type=int, default=0)
    b.add_argument("--device")
    b.set_defaults(run=cmd_bench)

    from img2prog.cli.render_commands import add_parsers  # render-dataset, render, contact-sheet

    add_parsers(sub)
    from img2prog.cli.image_commands import add_parsers as add_image_parsers  # reconstruct, evaluate-image

    add_image_parsers(sub)
    from img2prog.cli.adapt_commands import add_parsers as add_adapt_parsers  # adapt

    add_adapt_parsers(sub)
    from img2prog.cli.photo_commands import add_parsers as add_photo_parsers  # photo, compare

    add_photo_parsers(sub)
    from img2prog.cli.serve_commands import add_parsers as add_serve_parsers  # serve

    add_serve_parsers(sub)
    from img2prog.cli.export_commands import add_parsers as add_export_parsers  # export

    add_export_parsers(sub)
    return p


def main(argv: list[str] | None = None) -> int:
    from img2prog.core.memory import keep_freed_memory

    keep_freed_memory()  # big per-batch tensors: reuse freed pages instead of faulting them in again
    args = build_parser().parse_args(argv)
    try:
        return args.run(args)
    except Img2ProgError as e:
        print(f"img2prog {args.command}: error: {e}", file=sys.stderr)
        return 2
    except BrokenPipeError:  # e.g. `img2prog evaluate ... | head`
        sys.stderr.close()
        return 0
    except KeyboardInterrupt:
        print(f"img2prog {args.command}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
