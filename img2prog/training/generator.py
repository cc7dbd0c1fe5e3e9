"""Training and evaluation of the program generator on template programs.

Made for CPUs: programs are drawn on the fly (no data set on disk, never the same
batch twice), teacher canvases come from one batched executor pass, only the live
blocks are encoded, the encoder runs channels_last, in bf16 autocast where the CPU has it natively
(:mod:`img2prog.core.precision`).
"""
from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass, field
from pathlib import Path

import torch

from img2prog.core import constants as C
from img2prog.core.precision import autocast
from img2prog.data.blocks import DEFAULT_MIX
from img2prog.models.generator import GeneratorConfig, ProgramGenerator, live_blocks, teacher_canvases
from img2prog.training.config import TrainConfig

@dataclass
class GeneratorTrainConfig(TrainConfig):
    """How to train a generator; saved next to every checkpoint."""

    model_cls = GeneratorConfig
    model: GeneratorConfig = field(default_factory=GeneratorConfig)
    steps: int = 12_000
    init: str = ""  # warm start: the weights of this generator checkpoint whose names and shapes fit
    # "raw": the templates' own programs (measured: trains to a better search result than
    # "canonical", the settled labels evaluation compares with; inference settles either way)
    labels: str = "raw"

    def __post_init__(self):
        if self.labels not in ("raw", "canonical"):
            from img2prog.core.errors import Img2ProgError

            raise Img2ProgError(f"labels: expected 'raw' or 'canonical', got {self.labels!r}")


_NARROW = GeneratorConfig(channels=(8, 16, 32))  # half the default encoder's channels

PRESETS = {
    "default": GeneratorTrainConfig(),
    "canonical": GeneratorTrainConfig(labels="canonical"),
    # half the encoder's channels: a training step costs about 0.6x the default's
    # (`img2prog bench train-generator --preset narrow`), for CPU-hour-bound runs
    "narrow": GeneratorTrainConfig(model=_NARROW),
    # the 2 CPU-hour recipe (two of these, seeds 0 and 1, make a pair): the narrow network on
    # the two categories the evaluation scores only, in the default mix's chair:table ratio,
    # so its 4,800 steps show about as many chairs and tables as 7,000 steps of the full mix
    "budget": GeneratorTrainConfig(model=_NARROW, steps=4800, lr=3e-3,
                                   categories={"chair": DEFAULT_MIX["chair"], "table": DEFAULT_MIX["table"]}),
    # its variant with chairs a little more often (most wrong programs are chairs') and 5,200
    # steps: tried as a pair, it did as well, not better, at 1.81 CPU-hours (README)
    "budget-chairs": GeneratorTrainConfig(model=_NARROW, steps=5200, lr=3e-3, categories={"chair": 0.6, "table": 0.4}),
    # for tests and smoke runs: a 16^3 grid, a tiny network, a few steps
    "tiny": GeneratorTrainConfig(model=GeneratorConfig(grid=16, channels=(8, 8, 16), feature=32, hidden=32, embed=8),
                                 steps=2, batch=4, eval_every=2, eval_count=8, ckpt_every=1, warmup=1),
}


@torch.no_grad()
def evaluate_generator(model: ProgramGenerator, *, count: int = 5000, seed: int = C.EVAL_SEED,
                       categories=("table", "chair"), batch: int = 250, device=None,
                       progress: bool = False, refine: int = 0,
                       polish: int = 0, retry: int = 0, settle: bool = True, workers: int = 1,
                       progress_file: str | Path | None = None, resume: bool = False) -> dict:
    """Greedy decoding on ``count`` held-out template shapes (an even mix of
    ``categories``, sample i from ``default_rng([seed, i])``).

    Returns the share of exactly right programs (equal to the label: the template's
    program in canonical form, :func:`img2prog.data.programs.sample_blocks`, whose
    blocks are sorted), the same with the blocks in the order decoded and the
    template's order (``exact_in_order``), the
    share whose execution equals the target voxel for voxel (some shapes are drawn by
    programs that the canonical form does not map to one: a seat and the support under
    it written as one part, crossing bars whose ends hide in each other), token accuracy over the
    live steps, mean IoU of the symbolically executed prediction, and the share of labels that
    settling rewrote (``labels_settled``), overall and per category; ``refine``,
    ``polish``, ``retry`` and ``settle`` as in :meth:`ProgramGenerator.infer`; ``workers``
    as in :func:`img2prog.inference.infer_batches` (the same figures; 0:
    :func:`~img2prog.inference.pool_size`).

    With ``progress_file``, the running counts are written there after each batch; with
    ``resume`` too, a run killed before its end goes on from the counts recorded there
    (for the same model, stream and options: a hash of them; another is an
    :class:`~img2prog.core.errors.InputError`) and gives the figures of an
    uninterrupted run.
    """
    from tqdm import tqdm

    from img2prog.data.programs import sample_blocks
    from img2prog.dsl.encoding import from_blocks
    from img2prog.dsl.text import format_program
    from img2prog.search import settle_programs
    from img2prog.executor.symbolic import execute
    from img2prog.inference import infer_batches, pool_size
    from img2prog.io.progress import write_progress
    from img2prog.metrics.shape import iou_batch

    device = torch.device(device or next(model.parameters()).device)
    was = model.training
    model.eval()
    N = model.cfg.grid
    raw, cats = sample_blocks({c: 1.0 for c in categories}, count, seed, settle=False)
    keys = ("n", "exact", "exact_in_order", "voxel_exact", "tok_ok", "tok_n", "iou", "relabelled")
    stats = {c: dict.fromkeys(keys, 0) for c in ["all", *categories]}
    wrong: list[dict] = []  # the shapes not exactly right, in stream order
    run_key, done = None, 0  # batches counted
    if progress_file is not None:
        from img2prog.inference import model_digest

        options = {"count": count, "seed": seed, "categories": list(categories), "batch": batch, "refine": refine,
                   "polish": polish, "retry": retry, "settle": settle, "grid": N}
        run_key = model_digest(model, hashlib.sha256(json.dumps(options, sort_keys=True).encode()))
        if resume:
            stats, wrong, done = _resumed_counts(Path(progress_file), run_key, stats) or (stats, wrong, 0)
    starts = range(done * batch, count, batch)
    labelled = []  # (template, label, target) per batch, made ahead of the inference that needs them

    def targets():
        for s in starts:
            template = torch.from_numpy(raw[s:s + batch]).to(device)
            gt = settle_programs(template)  # the labels, as sample_blocks writes them
            labelled.append((template, gt, execute(gt, size=N)))
            yield labelled[-1][2].unsqueeze(1)

    # settled in the order decoded, then sorted: what `infer` returns, but for rare shapes
    # where the search after settling goes another way in that order (held-out chair 966
    # of stream 36000003: right as `infer` returns it, wrong as scored here)
    preds = infer_batches(model, targets(), workers=pool_size(workers, len(starts)), refine=refine, polish=polish, retry=retry,
                          settle=settle, order=False)
    for i, (s, pred) in enumerate(tqdm(zip(starts, preds), total=len(starts), desc="evaluate",
                                       disable=not progress)):
        (template, gt, target), labelled[i] = labelled[i], None
        pred = pred.to(device)
        relabelled = (gt != template).flatten(1).any(1)
        # the canonical form sorts the blocks; the order as decoded is scored too
        in_order = pred
        pred = settle_programs(pred, size=N) if settle else pred
        ordered = (in_order == settle_programs(template, order=False)).flatten(1).all(1)
        live = live_blocks(gt)
        tok_ok = ((pred[..., 0] == gt[..., 0]) & live[..., None]).sum((1, 2))
        tok_n = live.sum(1) * C.NUM_STEPS
        exact = (pred == gt).flatten(1).all(1)
        drawn = execute(pred, size=N)
        same = (drawn == target).flatten(1).all(1)
        ious = iou_batch(target, drawn)
        for i, cat in enumerate(cats[s:s + batch]):
            for key in ("all", cat):
                st = stats[key]
                st["n"] += 1
                st["exact"] += int(exact[i])
                st["exact_in_order"] += int(ordered[i])
                st["voxel_exact"] += int(same[i])
                st["tok_ok"] += int(tok_ok[i])
                st["tok_n"] += int(tok_n[i])
                st["iou"] += float(ious[i])
                st["relabelled"] += int(relabelled[i])
            if not exact[i]:
                wrong.append({"index": s + i, "category": cat, "voxel_exact": bool(same[i]), "iou": float(ious[i]),
                              "program": format_program(from_blocks(pred[i].cpu().numpy())),
                              "label": format_program(from_blocks(gt[i].cpu().numpy()))})
        done += 1
        if progress_file is not None:
            write_progress(progress_file, run_key, batches=done, stats=stats, wrong=wrong)
    model.train(was)
    out = {}
    for key, st in stats.items():
        n = max(st["n"], 1)
        out[key] = {"shapes": st["n"], "exact": st["exact"] / n, "exact_in_order": st["exact_in_order"] / n,
                    "voxel_exact": st["voxel_exact"] / n,
                    "token_accuracy": st["tok_ok"] / max(st["tok_n"], 1), "iou": st["iou"] / n,
                    "labels_settled": st["relabelled"] / n}
    out["wrong"] = wrong
    return out


def _resumed_counts(path: Path, key: str, empty: dict):
    """(counts, shapes not right, batches done) that a killed ``evaluate_generator`` left
    in ``path`` under the hash ``key``; None when there is no such file."""
    from img2prog.io.progress import read_progress

    def valid(state):
        stats = state["stats"]
        return isinstance(state["batches"], int) and isinstance(state.get("wrong"), list) and (
            stats.keys() == empty.keys() and all(v.keys() == empty[c].keys() for c, v in stats.items()))

    state = read_progress(path, key, command="img2prog evaluate generator", valid=valid,
                          differs="an evaluation of other weights, stream or search options")
    return None if state is None else (state["stats"], state["wrong"], state["batches"])


class _GeneratorTask:
    kind = "generator"

    def __init__(self, cfg: GeneratorTrainConfig, dev):
        self.cfg, self.dev = cfg, dev
        self.model = ProgramGenerator(cfg.model).to(dev).to(memory_format=torch.channels_last_3d)

    def batch(self, step: int, rank: int):
        from img2prog.data.programs import sample_blocks
        from img2prog.executor.symbolic import execute

        blocks_np, _ = sample_blocks(self.cfg.categories, self.cfg.batch, [self.cfg.seed, rank, step],
                                     settle=self.cfg.labels == "canonical")
        blocks = torch.from_numpy(blocks_np).to(self.dev)
        canv, live = teacher_canvases(blocks, size=self.cfg.model.grid)
        return blocks, canv, live, execute(blocks, size=self.cfg.model.grid).unsqueeze(1).float()

    def loss(self, model, batch):
        from img2prog.losses.program import generator_loss

        blocks, canv, live, target = batch
        with autocast(self.dev, enabled=self.cfg.bf16):
            logits, arg_logits = model(target, canv.unsqueeze(2), blocks, live)
        return generator_loss(logits.float(), arg_logits.float(), blocks, live)

    def evaluate(self):
        # the network alone: no search against the input; its program is put in the
        # canonical form the labels have (settling never looks at the input)
        m = evaluate_generator(self.model, count=self.cfg.eval_count, seed=self.cfg.eval_seed, device=self.dev)
        m.pop("wrong")  # the log keeps the figures; the misses of a network in training are most shapes
        return m, m["all"]["exact"] + m["all"]["iou"]

    def line(self, m):
        a = m["all"]
        return f"exact {a['exact']:.4f} token acc {a['token_accuracy']:.4f} IoU {a['iou']:.4f}"


def train_generator(cfg: GeneratorTrainConfig, out: str | Path, *, resume: bool = False, device=None,
                    progress: bool = True, log=print) -> dict:
    """Train (or resume) a generator; writes ``last.pt``, ``best.pt`` (best exact share +
    IoU on the periodic held-out check), ``config.json`` and ``log.jsonl`` into ``out``.
    Runs under ``torchrun`` as DDP (one data stream per rank)."""
    from img2prog.training.loop import run

    return run(cfg, lambda dev, _: _GeneratorTask(cfg, dev), out, resume=resume, device=device, progress=progress,
               log=log)
