"""Adaptation to real shapes: ``img2prog adapt`` and ``img2prog evaluate real``.

Wired with ``add_parsers(sub)`` and ``add_real_options(evaluate_parser)``; user errors
raise :class:`~img2prog.core.errors.Img2ProgError` (one line, exit code 2, from the
main CLI).
"""
from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path

from img2prog.core.errors import InputError

__all__ = ["add_parsers", "add_real_options", "cmd_adapt", "cmd_evaluate_real"]


def cmd_adapt(a) -> int:
    import torch

    from img2prog.adaptation.training import METHODS, PRESETS, adapt
    from img2prog.cli.main import _device

    if a.threads:
        torch.set_num_threads(a.threads)
    if a.preset not in PRESETS:
        raise InputError(f"unknown preset {a.preset!r}: expected one of {', '.join(PRESETS)}")
    cfg = PRESETS[a.preset]
    if a.method is not None and a.method not in METHODS:  # (argparse checks it; the API may not)
        raise InputError(f"--method {a.method!r}: expected one of {', '.join(METHODS)}")
    over = {k: v for k, v in {"method": a.method, "steps": a.steps, "batch": a.batch, "lr": a.lr, "seed": a.seed,
                              "rounds": a.rounds, "eval_every": a.eval_every,
                              "template_share": a.template_share}.items() if v is not None}
    for k in ("steps", "batch", "rounds", "eval_every"):
        if k in over and over[k] < 1:
            raise InputError(f"--{k.replace('_', '-')}: expected a count >= 1, got {over[k]}")
    if a.init is not None:
        if not Path(a.init).is_file():
            raise InputError(f"--init {a.init}: no such checkpoint")
        over["init"] = str(a.init)
    if a.executor is not None:
        if not Path(a.executor).is_file():
            raise InputError(f"--executor {a.executor}: no such checkpoint")
        over["executor"] = str(a.executor)
    cfg = replace(cfg, shapes=tuple(str(s) for s in a.shapes), **over)
    import sys

    # (bad sources fail while the task is built, before the loop makes OUT)

    res = adapt(cfg, a.out, resume=a.resume, device=_device(a.device), progress=not a.quiet,
                log=lambda s: print(s, file=sys.stderr))  # stdout: the result's JSON alone
    print(json.dumps({"out": str(a.out), "method": cfg.method, "steps": res["steps"],
                      "cpu_hours": round(res["cpu_hours"], 4), "metrics": res["metrics"]}, indent=1))
    return 0


def cmd_evaluate_real(a) -> int:
    import torch

    from img2prog.adaptation.evaluation import evaluate_real
    from img2prog.cli.main import _device

    if a.threads:
        torch.set_num_threads(a.threads)
    if a.pix3d is None or a.out is None:
        raise InputError("evaluate real needs --pix3d DIR (a Pix3D folder with split.json) and --out DIR")
    for opt in ("renders", "json"):
        if getattr(a, opt) is not None:
            raise InputError(f"--{opt} is not an option of `evaluate real`")
    for opt in ("weights", "adapted"):
        p = getattr(a, opt)
        if p is not None and not Path(p).is_file():
            raise InputError(f"--{opt} {p}: no such checkpoint")
    if a.nn_count < 0:
        raise InputError(f"--nn-count: expected a count >= 0, got {a.nn_count}")
    res = evaluate_real(a.pix3d, a.out, split=a.split, adapted=a.adapted, weights=a.weights, nn_count=a.nn_count,
                        device=_device(a.device), progress=not a.quiet, resume=a.resume,
                        log=(lambda s: None) if a.quiet else print)
    print((Path(a.out) / "evaluation.md").read_text(), end="")
    return 0 if res else 1


def add_real_options(ev) -> None:
    """``evaluate real``'s options on the ``evaluate`` parser."""
    ev.add_argument("--pix3d", type=Path, help="real: a Pix3D folder with split.json and model/")
    ev.add_argument("--split", default="test", choices=["test", "train"], help="real: which half (default test)")
    ev.add_argument("--out", type=Path, help="real: folder for evaluation.md, evaluation.json and rows/")
    ev.add_argument("--adapted", type=Path, help="real: an adapted generator (img2prog adapt's best.pt)")
    ev.add_argument("--nn-count", type=int, default=50_000,
                    help="real: template shapes of the nearest-neighbour baseline (0: none)")


def add_parsers(sub) -> None:
    from img2prog.adaptation.training import METHODS

    p = sub.add_parser("adapt", help="adapt the program generator to unlabeled real shapes (guided adaptation, "
                                     "self-training); of a Pix3D tree only the split's train half is read")
    p.add_argument("shapes", nargs="+", type=Path, metavar="SHAPES",
                   help="files or folders of voxel shapes (.npz/.npy/.binvox/.mat)")
    p.add_argument("--out", type=Path, required=True, help="run folder (checkpoints, config.json, log.jsonl)")
    p.add_argument("--method", choices=METHODS,
                   help="ga (default): guided adaptation through the frozen neural executor; st / lest: self-training "
                        "on (the shape / the program's execution, the searched program); mix: both")
    p.add_argument("--preset", default="default", help="default (ga), self-training (mix) or tiny")
    p.add_argument("--resume", action="store_true", help="continue from OUT/last.pt")
    p.add_argument("--steps", type=int)
    p.add_argument("--batch", type=int)
    p.add_argument("--lr", type=float)
    p.add_argument("--rounds", type=int, help="st / lest / mix: times the programs are inferred again")
    p.add_argument("--template-share", type=float, help="of each batch, template programs (default 0.25)")
    p.add_argument("--eval-every", type=int)
    p.add_argument("--seed", type=int)
    p.add_argument("--init", type=Path, help="start from this generator checkpoint (default: the shipped one)")
    p.add_argument("--executor", type=Path, help="ga: the neural executor (default: the shipped one)")
    p.add_argument("--threads", type=int)
    p.add_argument("--device", help="cpu (default), cuda; under torchrun each rank takes its own")
    p.add_argument("--quiet", action="store_true")
    p.set_defaults(run=cmd_adapt)
