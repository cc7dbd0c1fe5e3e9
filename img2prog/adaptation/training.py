"""Adapting the program generator to unlabeled real shapes (``img2prog adapt``).

Four methods, all starting from the shipped generator and run by the one training loop
(:mod:`img2prog.training.loop`: progress bar, checkpoints, ``--resume``, DDP):

* ``ga`` -- guided adaptation (Tian et al., ICLR 2019): the generator decodes each real
  shape greedily, its canvases drawn by the symbolic executor (the decoding stays
  discrete); the token probabilities and expected (unrounded) arguments of that decoding
  go, block by block, through the frozen neural program executor, merged by a voxel-wise
  max, and a voxel BCE against the real shape trains the generator.
* ``st``, ``lest`` -- self-training after PLAD (Jones, Walke, Ritchie, CVPR 2022): every
  ``steps / rounds`` steps the search infers programs for the real shapes with the
  current weights; each shape keeps the best program (by IoU with it) any round found;
  the generator is trained, teacher-forced, on (the real shape, its program) (``st``) or
  (the program's execution, the program) (``lest``: no label mismatch).
* ``mix`` -- half of each batch ``st``, half ``lest``.

Every batch also holds template programs (``template_share``) so the generator keeps
what it knows of the templates.  A share of the shapes (``val_share``, chosen by a hash
of their names) is held out for the periodic check (the network alone on them) that
picks ``best.pt``; the split's test half is never read (:mod:`.shapes`).
"""
from __future__ import annotations

from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np
import torch

from img2prog.core import constants as C
from img2prog.core.errors import InputError
from img2prog.core.precision import autocast
from img2prog.models.generator import GeneratorConfig, teacher_canvases
from img2prog.training.config import TrainConfig
from img2prog.training.generator import _GeneratorTask

__all__ = ["AdaptConfig", "PRESETS", "METHODS", "adapt"]

METHODS = ("ga", "lest", "st", "mix")


@dataclass
class AdaptConfig(TrainConfig):
    """How to adapt a generator to real shapes; saved next to every checkpoint."""

    model_cls = GeneratorConfig
    model: GeneratorConfig = field(default_factory=GeneratorConfig)
    method: str = "ga"
    shapes: tuple = ()  # files and folders of real shapes (a Pix3D tree: its train half only)
    init: str = "shipped"  # warm start: "shipped", a generator checkpoint, or "" (from scratch)
    executor: str = "shipped"  # ga: the frozen neural program executor
    steps: int = 300
    batch: int = 32
    lr: float = 2e-5  # the paper's (guided adaptation)
    lr_final: float = 2e-6
    warmup: int = 50
    rounds: int = 3  # st / lest / mix: programs inferred again this many times over the run
    template_share: float = 0.25  # of each batch: template programs, teacher-forced
    val_share: float = 0.1  # of the shapes: held out for the periodic check (best.pt)
    mirror: bool = True  # ga: a shape mirrored left-right (a2) half the time
    # the encoder's batch norms keep the templates' statistics (measured: left to follow
    # batches of real shapes, they cut the network-alone exact share on templates from
    # 0.845 to 0.135-0.43 within 100-300 steps, even at lr 2e-5)
    frozen_norms: bool = True
    refine: int = C.REFINE_SLOTS  # the search that makes self-training's programs
    polish: int = C.POLISH_ROUNDS
    retry: int = C.RETRY_BLOCKS
    eval_every: int = 100
    eval_count: int = 200  # template shapes of the periodic check (exact share)
    ckpt_every: int = 50

    def __post_init__(self):
        self.shapes = tuple(str(s) for s in self.shapes)
        if self.method not in METHODS:
            raise InputError(f"method: expected one of {', '.join(METHODS)}, got {self.method!r}")
        if not 0 <= self.template_share < 1:
            raise InputError(f"template_share: expected a share in [0, 1), got {self.template_share}")
        if self.rounds < 1:
            raise InputError(f"rounds: expected at least 1, got {self.rounds}")


_TINY = GeneratorConfig(grid=16, channels=(8, 8, 16), feature=32, hidden=32, embed=8)

PRESETS = {
    # the measured recipe (README): guided adaptation, 300 steps at the paper's rate
    "default": AdaptConfig(),
    # self-training: the search's programs round after round (measured: these runs lost the
    # templates, network-alone exact 0.845 -> 0.27-0.32 within 150-600 steps at lr 3e-5..1e-4)
    "self-training": AdaptConfig(method="mix", lr=3e-5, lr_final=1e-5, steps=900, eval_every=150),
    # for tests and smoke runs: a 16^3 grid, a tiny network, two steps, no search
    "tiny": AdaptConfig(model=_TINY, init="", steps=2, batch=4, eval_every=2, eval_count=4, ckpt_every=1, warmup=1,
                        rounds=2, refine=0, polish=0, retry=0, val_share=0.25),
}


def _pool(x: torch.Tensor, n: int) -> torch.Tensor:
    """(B, 1, M, M, M) -> n^3 by max-pooling (a small-grid model in tests)."""
    return x if x.shape[-1] == n else torch.nn.functional.adaptive_max_pool3d(x.float(), n)


class _AdaptTask(_GeneratorTask):
    """The generator's task on real shapes; its checkpoints are generator checkpoints
    (``infer --weights``, ``evaluate real --adapted`` load them)."""

    def __init__(self, cfg: AdaptConfig, dev, out: Path, *, rank_zero: bool = True, log=print):
        from img2prog.adaptation.shapes import adaptation_shapes, split_rows

        super().__init__(cfg, dev)
        shapes = adaptation_shapes(cfg.shapes, log=log if rank_zero else None)
        names = [n for n, _ in shapes]
        train, val = split_rows(names, cfg.val_share)
        x = _pool(torch.from_numpy(np.stack([v for _, v in shapes])).float().unsqueeze(1), cfg.model.grid) > 0.5
        self.x, self.val_x = x[train].to(dev), x[val].to(dev)
        self.names = [names[i] for i in train]
        self.out, self.rank_zero, self.log = Path(out), rank_zero, log
        self.round, self.pairs = -1, None
        self.executor = None
        if cfg.method == "ga":
            from img2prog.inference import load_neural_executor

            self.executor = load_neural_executor(None if cfg.executor == "shipped" else cfg.executor, device=dev)
            if self.executor.cfg.grid != cfg.model.grid:
                raise InputError(f"executor {cfg.executor}: draws {self.executor.cfg.grid}^3, the generator reads "
                                 f"{cfg.model.grid}^3")
            self.executor.requires_grad_(False)
        if rank_zero:
            log(f"adapting on {len(self.names)} shape(s), {len(val)} held out for the periodic check")

    # -- self-training's programs, one set a round
    def _round_pairs(self, r: int) -> dict:
        """Round ``r``'s programs (kept in ``OUT/pairs-RR.pt``: a resumed run reads them
        back rather than inferring them from later weights)."""
        path = self.out / f"pairs-{r:02d}.pt"
        if path.is_file():
            return torch.load(path, map_location=self.dev, weights_only=True)
        from img2prog.executor.symbolic import execute
        from img2prog.metrics.shape import iou_batch

        if self.pairs is None and r > 0:  # resumed in a later round: the buffer the last round left
            self.pairs = self._round_pairs(r - 1)
        cfg, model = self.cfg, self.model
        was = model.training
        model.eval()
        blocks = []
        for s in range(0, len(self.x), 64):
            # not settled: the canonical form is not how the network writes programs (measured on
            # template shapes: teacher-forced loss 0.015 on its own searched programs, 5.8 on
            # the same programs settled), and training on it un-teaches the templates
            blocks.append(model.infer(self.x[s:s + 64].float(), refine=cfg.refine, polish=cfg.polish,
                                      retry=cfg.retry, settle=False)["blocks"])
        model.train(was)
        blocks = torch.cat(blocks)
        iou = iou_batch(self.x[:, 0], execute(blocks, size=cfg.model.grid))
        if self.pairs is not None:  # PLAD's buffer: the best program any round found
            keep = self.pairs["iou"] >= iou
            blocks = torch.where(keep[:, None, None, None], self.pairs["blocks"], blocks)
            iou = torch.maximum(iou, self.pairs["iou"])
        pairs = {"blocks": blocks, "iou": iou}
        if self.rank_zero:
            from img2prog.io.atomic import atomic_path

            with atomic_path(path) as tmp:
                torch.save({k: v.cpu() for k, v in pairs.items()}, tmp)
            self.log(f"round {r}: programs for {len(blocks)} shape(s), mean IoU {float(iou.mean()):.4f}")
        return pairs

    def _templates(self, n: int, step: int, rank: int):
        from img2prog.data.programs import sample_blocks
        from img2prog.executor.symbolic import execute

        blocks, _ = sample_blocks(self.cfg.categories, n, [self.cfg.seed, rank, step], settle=False)
        blocks = torch.from_numpy(blocks).to(self.dev)
        return blocks, execute(blocks, size=self.cfg.model.grid).unsqueeze(1).float()

    def batch(self, step: int, rank: int):
        cfg = self.cfg
        g = torch.Generator().manual_seed(hash((cfg.seed, rank, step, 7)) & (2 ** 62 - 1))
        n_tpl = round(cfg.batch * cfg.template_share)
        n_real = cfg.batch - n_tpl
        rows = torch.randint(0, len(self.x), (n_real,), generator=g).to(self.dev)
        tpl = self._templates(n_tpl, step, rank) if n_tpl else None
        if cfg.method == "ga":
            x = self.x[rows].float()
            if cfg.mirror:
                flip = (torch.rand(n_real, generator=g) < 0.5).to(self.dev)
                x = torch.where(flip[:, None, None, None, None], x.flip(-1), x)
            return "ga", x, tpl
        r = min(step * cfg.rounds // cfg.steps, cfg.rounds - 1)
        if r != self.round:
            self.pairs, self.round = self._round_pairs(r), r
        blocks = self.pairs["blocks"][rows]
        target = self.x[rows].float()
        lest = {"lest": n_real, "st": 0, "mix": n_real // 2}[cfg.method]
        if lest:
            from img2prog.executor.symbolic import execute

            target[:lest] = execute(blocks[:lest], size=cfg.model.grid).unsqueeze(1).float()
        if tpl is not None:
            blocks, target = torch.cat([blocks, tpl[0]]), torch.cat([target, tpl[1]])
        canv, live = teacher_canvases(blocks, size=cfg.model.grid)
        return "teacher", blocks, canv, live, target

    def _freeze_norms(self, model) -> None:
        if self.cfg.frozen_norms:
            for m in model.modules():
                if isinstance(m, torch.nn.modules.batchnorm._BatchNorm):
                    m.eval()

    def loss(self, model, batch):
        self._freeze_norms(model)
        if batch[0] == "teacher":
            return super().loss(model, batch[1:])
        _, x, tpl = batch
        loss_ga, parts = self._guided(model, x)
        if tpl is None:
            return loss_ga, parts
        canv, live = teacher_canvases(tpl[0], size=self.cfg.model.grid)
        loss_tpl, _ = super().loss(model, (tpl[0], canv, live, tpl[1]))
        return loss_ga + loss_tpl, {**parts, "templates": float(loss_tpl.detach())}

    def _guided(self, model, x: torch.Tensor):
        """Guided adaptation's loss on real shapes ``x`` (B, 1, N^3)."""
        from img2prog.dsl.encoding import arg_mask
        from img2prog.models.generator import expected_args

        net = getattr(model, "module", model)
        was = net.training
        net.eval()
        blocks = net.infer(x)["blocks"]  # greedy: the decoding stays discrete
        net.train(was)
        self._freeze_norms(net)
        canv, live = teacher_canvases(blocks, size=self.cfg.model.grid)
        with autocast(self.dev, enabled=self.cfg.bf16):
            logits, arg_logits = model(x, canv.unsqueeze(2), blocks, live)
        tok = blocks[..., 0]
        probs = logits.float().softmax(-1)
        fixed = torch.nn.functional.one_hot(tok, C.VOCAB_SIZE).float()  # after the stop: vacant, as decoded
        probs = torch.where(live[..., None, None], probs, fixed)
        args = expected_args(arg_logits.float()) * arg_mask(tok).float()
        occ = self.executor.execute_program(probs, args).clamp(1e-5, 1 - 1e-5)
        loss = torch.nn.functional.binary_cross_entropy(occ, x[:, 0])
        return loss, {"ga": float(loss.detach())}

    def evaluate(self):
        from img2prog.executor.symbolic import execute
        from img2prog.metrics.shape import iou_batch
        from img2prog.training.generator import evaluate_generator

        m = evaluate_generator(self.model, count=self.cfg.eval_count, seed=self.cfg.eval_seed, device=self.dev)
        m.pop("wrong")
        out = {"templates": m["all"]}
        score = m["all"]["iou"]
        if len(self.val_x):
            was = self.model.training
            self.model.eval()
            pred = torch.cat([self.model.infer(self.val_x[s:s + 64].float(), settle=False)["blocks"]
                              for s in range(0, len(self.val_x), 64)])
            self.model.train(was)
            score = float(iou_batch(self.val_x[:, 0], execute(pred, size=self.cfg.model.grid)).mean())
            out["held_out_iou"] = score
        return out, score

    def line(self, m):
        held = f"held-out shapes IoU {m['held_out_iou']:.4f} (network alone); " if "held_out_iou" in m else ""
        return f"{held}templates exact {m['templates']['exact']:.4f} IoU {m['templates']['iou']:.4f}"


def adapt(cfg: AdaptConfig, out: str | Path, *, resume: bool = False, device=None, progress: bool = True,
          log=print) -> dict:
    """Adapt (or resume adapting) a generator to ``cfg.shapes``; writes ``last.pt``,
    ``best.pt`` (by the held-out shapes' IoU, network alone), ``config.json``,
    ``log.jsonl`` and, for self-training, each round's programs into ``out``."""
    from img2prog.inference import shipped_weights
    from img2prog.training.checkpoint import load_checkpoint
    from img2prog.training.loop import run

    if not cfg.shapes:
        raise InputError("no shapes: give SHAPES (files or folders of voxel shapes; of a Pix3D tree, the train half)")
    if cfg.init == "shipped":
        cfg = replace(cfg, init=str(shipped_weights("generator")))
    if cfg.init:
        conf = load_checkpoint(cfg.init, kind="generator")["config"]
        cfg = replace(cfg, model=GeneratorConfig.from_dict(conf["model"] if "model" in conf else conf))
    out = Path(out)

    def make(dev, show):
        import torch.distributed as dist

        first = not (dist.is_available() and dist.is_initialized()) or dist.get_rank() == 0
        return _AdaptTask(cfg, dev, out, rank_zero=first, log=log)

    return run(cfg, make, out, resume=resume, device=device, progress=progress, log=log)
