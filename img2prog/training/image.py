"""Training and held-out evaluation of the image stage: the 2.5D sketch estimator and
the voxel head (:mod:`img2prog.models.sketch`), on rendered sets.

Made for CPUs: the whole set sits in memory as compact tensors
(:func:`img2prog.data.image_batches.pack_rendered`), a batch is cropped and augmented
in a few batched tensor ops, the networks run channels_last in bf16 autocast.  The
voxel head learns from true sketches (with noise: jittered depth and normals, a mask
grown or shrunk by a pixel) and, given ``sketch=`` a trained estimator, from its
predictions for a share ``predicted_share`` of each batch, so that it meets at
training time the errors it will see on photos.  A head finer than the sets' 32^3
grids (the ``fine`` preset's 64^3) learns from the programs drawn at its grid
(:mod:`img2prog.data.fine_voxels`); ``thin_weight`` weights its BCE toward thin parts
(:func:`~img2prog.losses.image.thin_weights`) and ``reproject_weight`` adds MarrNet's
projection consistency with the true silhouette and depth through each render's camera
(:func:`~img2prog.losses.reprojection.reprojection_loss`).  Held-out IoU is always
measured at the program grid (a finer head max-pooled to 32^3), and also at the head's.

One loop trains either network (:func:`train_image`): a task object supplies the model,
the loss of a batch and the held-out evaluation.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F

from img2prog.core import constants as C
from img2prog.core.errors import CheckpointError, InputError
from img2prog.core.precision import autocast
from img2prog.data.image_batches import ImageAugment, image_batch, pack_rendered
from img2prog.models.sketch import (SketchConfig, SketchEstimator, VoxelHead, VoxelHeadConfig,
                                    sketch_to_voxel_input)
from img2prog.training.config import TrainConfig

__all__ = ["SketchTrainConfig", "VoxelTrainConfig", "PRESETS", "train_image", "evaluate_sketch",
           "evaluate_voxels", "load_sketch", "load_voxel_head", "program_grid", "voxel_targets"]


@dataclass
class ImageTrainConfig(TrainConfig):
    """Fields shared by both image networks' training; ``categories`` keeps only those
    categories of the sets (empty = all)."""

    train_set: str = ""
    val_set: str = ""
    augment: ImageAugment = field(default_factory=ImageAugment)
    categories: dict = field(default_factory=dict)
    steps: int = 6000
    batch: int = 16
    lr: float = 1e-3
    lr_final: float = 1e-5
    weight_decay: float = 1e-4
    eval_every: int = 500
    eval_count: int = 300
    ckpt_every: int = 100
    init: str = ""  # start from the weights of this checkpoint of the same kind (e.g. a 128 px sketch for a 256 px one)

    @classmethod
    def from_dict(cls, d: dict):
        d = dict(d)
        d["augment"] = ImageAugment.from_dict(d["augment"])
        return super().from_dict(d)


@dataclass
class SketchTrainConfig(ImageTrainConfig):
    """How to train a :class:`SketchEstimator`."""

    model_cls = SketchConfig
    model: SketchConfig = field(default_factory=SketchConfig)
    depth_weight: float = 1.0
    normal_weight: float = 1.0
    silhouette_weight: float = 1.0


@dataclass
class VoxelTrainConfig(ImageTrainConfig):
    """How to train a :class:`VoxelHead`."""

    model_cls = VoxelHeadConfig
    model: VoxelHeadConfig = field(default_factory=VoxelHeadConfig)
    pos_weight: float = 2.0
    sketch: str = ""  # a sketch checkpoint whose predictions feed part of each batch
    predicted_share: float = 0.5
    depth_noise: float = 0.01  # world units
    normal_noise: float = 0.05
    thin_weight: float = 0.0  # alpha of thin_weights (0 = off)
    reproject_weight: float = 0.0  # weight of the reprojection loss (0 = off)
    reproject_size: int = 0  # its picture side (0 = the head's grid)


def _tiny(cls, model, **more):
    return cls(model=model, steps=2, batch=2, eval_every=2, eval_count=4, ckpt_every=1, warmup=1, **more)


FINE_SIZE = 256  # the fine presets' sketches: the photo-style sets' picture side
_FINE_LOSSES = {"thin_weight": 4.0, "reproject_weight": 0.1}  # starting values, not tuned by a training run

PRESETS = {
    "sketch": {"default": SketchTrainConfig(),
               "tiny": _tiny(SketchTrainConfig, SketchConfig(size=32, width=4, decoder=(8, 8, 4, 4, 4))),
               "fine": SketchTrainConfig(model=SketchConfig(size=FINE_SIZE))},
    "voxel": {"default": VoxelTrainConfig(),
              "tiny": _tiny(VoxelTrainConfig, VoxelHeadConfig(size=32, grid=16, width=4, latent=8,
                                                              channels=(8, 8, 4, 4))),
              "fine": VoxelTrainConfig(model=VoxelHeadConfig(size=FINE_SIZE, grid=64, channels=(128, 64, 32, 16, 8)),
                                       **_FINE_LOSSES),
              "tiny-fine": _tiny(VoxelTrainConfig, VoxelHeadConfig(size=32, grid=64, width=4, latent=8,
                                                                   channels=(8, 8, 4, 4, 4)), **_FINE_LOSSES)},
}


def _select(pack: dict, categories) -> torch.Tensor:
    from img2prog.data.sampling import CATEGORIES

    rows = torch.arange(len(pack["program"]))
    if categories:
        ids = [CATEGORIES.index(c) for c in categories]
        rows = rows[torch.isin(pack["category"], torch.tensor(ids))]
    if len(rows) == 0:
        raise InputError(f"no sample of categories {sorted(categories)} in the set")
    return rows


def program_grid(n: int) -> int:
    """The grid the program stage reads from a head of grid ``n``: 32 (``C.GRID_SIZE``),
    or ``n`` itself for a coarser (test) head."""
    return min(n, C.GRID_SIZE)


def voxel_targets(batch: dict, n: int) -> torch.Tensor:
    """A batch's true voxels at ``n^3``: the stored grid max-pooled, or for a head finer
    than it the batch's ``voxels_fine`` (:mod:`img2prog.data.fine_voxels`)."""
    if n > batch["voxels"].shape[-1]:
        fine = batch.get("voxels_fine")
        if fine is None or fine.shape[-1] != n:
            got = "none" if fine is None else f"{fine.shape[-1]}^3"
            raise InputError(f"voxel targets: expected {n}^3 voxels_fine in the batch, got {got}")
        return fine
    return _resize_voxels(batch["voxels"], n)


def _resize_voxels(v: torch.Tensor, n: int) -> torch.Tensor:
    """``(B, M, M, M)`` 0/1 -> ``(B, n, n, n)`` by max-pooling (a tiny test grid)."""
    m = v.shape[-1]
    if m == n:
        return v
    if m % n:
        raise InputError(f"the set's voxels are {m}^3; the model's grid {n} must divide it")
    return F.max_pool3d(v[:, None], m // n)[:, 0]


# ---------------------------------------------------------------- evaluation
@torch.no_grad()
def predict_sketch(model: SketchEstimator, rgb: torch.Tensor, *, bf16: bool = True) -> dict[str, torch.Tensor]:
    """Run the estimator on ``(B, 3, S, S)``; adds ``prob`` (silhouette probabilities)."""
    with autocast(rgb.device, enabled=bf16):
        out = model(rgb)
    out["prob"] = out["silhouette"].sigmoid()
    return out


def _angle_deg(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    cos = (F.normalize(a, dim=1, eps=1e-6) * F.normalize(b, dim=1, eps=1e-6)).sum(1).clamp(-1, 1)
    return torch.rad2deg(torch.acos(cos))


@torch.no_grad()
def evaluate_sketch(model: SketchEstimator, pack: dict, *, count: int = 300, batch: int = 32,
                    categories=None, device=None, progress: bool = False) -> dict:
    """Held-out sketch errors, on the test-time crops of the first ``count`` samples.

    Returns ``depth_abs`` (mean |error| of relative depth over the true foreground,
    world units; the grid's side is 1), ``depth_rel`` (that over the foreground's mean
    |relative depth|), ``normal_deg`` (mean angle between normals, degrees),
    ``silhouette_iou`` (threshold :data:`~img2prog.core.constants.SILHOUETTE_THRESHOLD`,
    per picture, averaged) and ``samples``.
    """
    from tqdm import tqdm

    dev = torch.device(device or next(model.parameters()).device)
    was = model.training
    model.eval()
    rows = _select(pack, categories)[:count]
    S = model.cfg.size
    sums = {"depth_abs": 0.0, "depth_mag": 0.0, "normal_deg": 0.0, "silhouette_iou": 0.0}
    for s in tqdm(range(0, len(rows), batch), desc="evaluate sketch", disable=not progress):
        b = image_batch(pack, rows[s:s + batch], size=S, device=dev)
        p = predict_sketch(model, b["rgb"])
        m = b["mask"] > 0.5
        fg = m.flatten(1).sum(1).clamp_min(1)
        # compare relative depths: the prediction is re-centred on the true foreground
        pd = p["depth"] - (p["depth"] * m).flatten(1).sum(1).div(fg)[:, None, None, None]
        sums["depth_abs"] += float((((pd - b["depth"]).abs() * m).flatten(1).sum(1) / fg).sum())
        sums["depth_mag"] += float(((b["depth"].abs() * m).flatten(1).sum(1) / fg).sum())
        sums["normal_deg"] += float(((_angle_deg(p["normal"], b["normal"])[:, None] * m).flatten(1).sum(1) / fg).sum())
        sil = p["prob"] >= C.SILHOUETTE_THRESHOLD
        inter = (sil & m).flatten(1).sum(1).float()
        union = (sil | m).flatten(1).sum(1).float().clamp_min(1)
        sums["silhouette_iou"] += float((inter / union).sum())
    model.train(was)
    n = len(rows)
    return {"depth_abs": sums["depth_abs"] / n, "depth_rel": sums["depth_abs"] / max(sums["depth_mag"], 1e-9),
            "normal_deg": sums["normal_deg"] / n, "silhouette_iou": sums["silhouette_iou"] / n, "samples": n}


@torch.no_grad()
def evaluate_voxels(head: VoxelHead, pack: dict, *, sketch: SketchEstimator | None = None, count: int = 300,
                    batch: int = 32, cd_count: int = 100, categories=None, device=None,
                    progress: bool = False) -> dict:
    """Held-out voxel IoU (threshold 0.5) and Chamfer distance against the renders'
    canonical voxels, from true sketches and, given ``sketch``, from predicted ones
    (the photo path: RGB -> predicted sketch, predicted silhouette -> voxels).

    Returns ``{"true_sketch": {"iou", "cd", "samples", "iou_by_category"}, "predicted_sketch": {...}}``
    (the second only with ``sketch``); ``cd`` (Pix3D protocol, the metrics module) over
    the first ``cd_count`` samples.  ``iou`` per shape, then averaged.  Both at the
    program grid (:func:`program_grid`: a finer head's probabilities max-pooled to
    32^3, so that figures compare with a 32^3 head's); a finer head also gets
    ``iou_fine`` at its own grid (``fine_grid``) where the pack holds ``voxels_fine``.
    """
    from tqdm import tqdm

    from img2prog.metrics.shape import chamfer_distance, iou_batch
    from img2prog.models.sketch import pool_to_grid

    dev = torch.device(device or next(head.parameters()).device)
    was = head.training
    head.eval()
    rows = _select(pack, categories)[:count]
    S, N = head.cfg.size, head.cfg.grid
    P = program_grid(N)  # noqa: N806
    fine = N > P and pack.get("voxels_fine") is not None and pack["voxels_fine"].shape[1] == N
    sources = ["true_sketch"] + (["predicted_sketch"] if sketch is not None else [])
    ious = {k: [] for k in sources}
    fines = {k: [] for k in sources}
    cds = {k: [] for k in sources}
    cats: list[int] = []
    for s in tqdm(range(0, len(rows), batch), desc="evaluate voxels", disable=not progress):
        b = image_batch(pack, rows[s:s + batch], size=S, device=dev)
        target = _resize_voxels(b["voxels"], P) > 0.5
        cats += b["category"].cpu().tolist()
        for src in sources:
            if src == "true_sketch":
                x = sketch_to_voxel_input(b["depth"], b["normal"], b["mask"])
            else:
                p = predict_sketch(sketch, b["rgb"])
                x = sketch_to_voxel_input(p["depth"], p["normal"], p["prob"] >= C.SILHOUETTE_THRESHOLD)
            with autocast(dev):
                prob = head(x).sigmoid()
            if fine:
                fines[src] += iou_batch(b["voxels_fine"] > 0.5, prob >= 0.5).cpu().tolist()
            prob = pool_to_grid(prob, grid=P)
            ious[src] += iou_batch(target, prob >= 0.5).cpu().tolist()
            for k in range(len(prob)):
                if len(cds[src]) < cd_count:
                    t, q = target[k].cpu().numpy(), prob[k].float().cpu().numpy()
                    cds[src].append(chamfer_distance(t, q, level=C.PIX3D_MC_LEVEL)
                                    if (q >= C.PIX3D_MC_LEVEL).any() else float("nan"))
    head.train(was)
    from img2prog.data.sampling import CATEGORIES

    out = {}
    cats_a = np.asarray(cats)
    for src in sources:
        cd = np.asarray(cds[src])
        iou = np.asarray(ious[src])
        out[src] = {"iou": float(iou.mean()), "cd": float(np.nanmean(cd)) if np.isfinite(cd).any() else None,
                    "empty_predictions": int(np.isnan(cd).sum()), "samples": len(iou),
                    "iou_by_category": {CATEGORIES[c]: float(iou[cats_a == c].mean()) for c in sorted(set(cats))}}
        if fine:
            out[src].update(iou_fine=float(np.mean(fines[src])), fine_grid=N)
    return out


# ---------------------------------------------------------------- tasks
class _ImageTask:
    """What both image tasks share: the packed sets and the batches drawn from them."""

    def _data(self, cfg: ImageTrainConfig, dev, progress: bool) -> None:
        self.train = pack_rendered(cfg.train_set, progress=progress)
        self.val = pack_rendered(cfg.val_set, progress=progress) if cfg.val_set else None
        self.rows = _select(self.train, cfg.categories)

    def draw(self, step: int, rank: int):
        """Batch ``step`` of rank ``rank``: its sample rows, the batch and its generator."""
        c = self.cfg
        g = torch.Generator()
        g.manual_seed(int(np.random.default_rng([c.seed, rank, step]).integers(0, 2 ** 62)))
        idx = self.rows[torch.randint(len(self.rows), (c.batch,), generator=g)]
        return idx, image_batch(self.train, idx, size=c.model.size, augment=c.augment, generator=g, device=self.dev), g

    def batch(self, step: int, rank: int):
        return self.draw(step, rank)[1:]

    def _noisy(self, b, g):
        """True sketches with the flaws of predicted ones: noise, a mask off by a pixel (the
        voxel and viewpoint heads' inputs; ``cfg.depth_noise``, ``cfg.normal_noise``)."""
        c = self.cfg
        mask = b["mask"]
        r = torch.rand(len(mask), generator=g).to(mask.device)
        grown = F.max_pool2d(mask, 3, 1, 1)
        shrunk = -F.max_pool2d(-mask, 3, 1, 1)
        mask = torch.where((r < 0.25)[:, None, None, None], grown, torch.where((r > 0.75)[:, None, None, None], shrunk, mask))
        depth = b["depth"] + c.depth_noise * torch.randn(b["depth"].shape, generator=g).to(mask.device)
        normal = F.normalize(b["normal"] + c.normal_noise * torch.randn(b["normal"].shape, generator=g).to(mask.device),
                             dim=1, eps=1e-6)
        return sketch_to_voxel_input(depth, normal, mask)

    def evaluate(self):
        return None if self.val is None else self._evaluate(self.val)


class _SketchTask(_ImageTask):
    kind = "sketch"

    def __init__(self, cfg: SketchTrainConfig, dev, progress: bool = False):
        self.cfg, self.dev = cfg, dev
        self.model = SketchEstimator(cfg.model).to(dev)
        self._data(cfg, dev, progress)

    def loss(self, model, batch):
        from img2prog.losses.image import sketch_loss

        b, _ = batch  # (the sketch task draws no noise of its own)
        with autocast(self.dev, enabled=self.cfg.bf16):
            pred = model(b["rgb"])
        return sketch_loss(pred, b, depth_weight=self.cfg.depth_weight, normal_weight=self.cfg.normal_weight,
                           silhouette_weight=self.cfg.silhouette_weight)

    def _evaluate(self, val):
        r = evaluate_sketch(self.model, val, count=self.cfg.eval_count, categories=self.cfg.categories, device=self.dev)
        return r, r["silhouette_iou"] - r["depth_rel"] - r["normal_deg"] / 90.0  # higher is better

    def line(self, r):
        return (f"depth {r['depth_abs']:.4f} ({r['depth_rel']:.3f} rel) normals {r['normal_deg']:.1f} deg "
                f"silhouette IoU {r['silhouette_iou']:.3f}")


class _VoxelTask(_ImageTask):
    kind = "voxel"

    def __init__(self, cfg: VoxelTrainConfig, dev, progress: bool = False):
        self.cfg, self.dev = cfg, dev
        self.model = VoxelHead(cfg.model).to(dev)
        self.sketch = sketch_feeding(cfg.sketch, cfg.model.size, device=dev)
        self._data(cfg, dev, progress)
        N = cfg.model.grid  # noqa: N806
        if N > self.train["voxels"].shape[-1]:  # a fine head: its targets drawn at its grid
            from img2prog.data.fine_voxels import add_fine_voxels

            add_fine_voxels(self.train, cfg.train_set, grid=N)
            if self.val is not None:
                add_fine_voxels(self.val, cfg.val_set, grid=N)
        if cfg.reproject_weight > 0 and "extrinsics" not in self.train:
            raise InputError(f"{cfg.train_set}: the pack holds no cameras, which reproject_weight needs")

    def loss(self, model, batch):
        from img2prog.losses.image import thin_weights, voxel_loss
        from img2prog.losses.reprojection import reprojection_loss

        b, g = batch
        x = self._noisy(b, g)
        if self.sketch is not None and self.cfg.predicted_share > 0:
            k = int(round(self.cfg.predicted_share * len(x)))
            if k:
                p = predict_sketch(self.sketch, b["rgb"][:k])
                xp = sketch_to_voxel_input(p["depth"], p["normal"], p["prob"] >= C.SILHOUETTE_THRESHOLD)
                x = torch.cat([xp, x[k:]])
        with autocast(self.dev, enabled=self.cfg.bf16):
            logits = model(x)
        c = self.cfg
        target = voxel_targets(b, c.model.grid)
        weights = thin_weights(target, alpha=c.thin_weight) if c.thin_weight > 0 else None
        loss = voxel_loss(logits, target, pos_weight=c.pos_weight, weights=weights)
        if c.reproject_weight <= 0:
            return loss, ({"voxel": float(loss.detach())} if weights is not None else {})
        parts = {"voxel": float(loss.detach())}
        rp, more = reprojection_loss(logits.sigmoid(), b, size=c.reproject_size or None)
        return loss + c.reproject_weight * rp, {**parts, **more}

    def _evaluate(self, val):
        r = evaluate_voxels(self.model, val, sketch=self.sketch, count=self.cfg.eval_count, cd_count=50,
                            categories=self.cfg.categories, device=self.dev)
        return r, r.get("predicted_sketch", r["true_sketch"])["iou"]

    def line(self, r):
        def fine(v):
            return f" ({v['fine_grid']}^3: {v['iou_fine']:.3f})" if "iou_fine" in v else ""

        return " ".join(f"{k} IoU {v['iou']:.3f}{fine(v)} CD {v['cd'] if v['cd'] is None else round(v['cd'], 4)}"
                        for k, v in r.items())


# ---------------------------------------------------------------- the entry point
def train_image(cfg: ImageTrainConfig, out: str | Path, *, resume: bool = False, device=None,
                progress: bool = True, log=print) -> dict:
    """Train (or resume) a sketch estimator (:class:`SketchTrainConfig`) or a voxel head
    (:class:`VoxelTrainConfig`); writes ``last.pt``, ``best.pt`` (kind ``"sketch"`` /
    ``"voxel"``; without a ``val_set``, the last weights), ``config.json`` and
    ``log.jsonl`` into ``out``.  DDP under torchrun: each rank draws its own batches."""
    from img2prog.training.loop import run

    if not cfg.train_set:
        raise InputError("no training set: give --train-set (a folder from img2prog render-dataset)")
    from img2prog.data.rendered import refuse_test_set

    for s in (cfg.train_set, cfg.val_set):
        if s and (Path(s) / "dataset.json").is_file():  # (a missing set fails with its own message later)
            refuse_test_set(s)
    task = _SketchTask if isinstance(cfg, SketchTrainConfig) else _VoxelTask
    return run(cfg, lambda dev, show: task(cfg, dev, show), out, resume=resume, device=device, progress=progress,
               log=log)


# ---------------------------------------------------------------- loading
def sketch_feeding(path, size: int, *, device=None) -> SketchEstimator | None:
    """The sketch estimator at ``path`` whose predictions feed a head taking ``size`` px
    sketches (None without a path); one of another size is a :class:`CheckpointError`."""
    if not path:
        return None
    sketch = load_sketch(path, device=device)
    if sketch.cfg.size != size:
        raise CheckpointError(f"{path}: makes {sketch.cfg.size}px sketches, the head takes {size}")
    return sketch


def load_sketch(path, *, device=None) -> SketchEstimator:
    """A trained sketch estimator from a checkpoint, in eval mode."""
    from img2prog.training.checkpoint import load_model

    return load_model(path, kind="sketch", train_config=SketchTrainConfig, model_config=SketchConfig,
                      network=SketchEstimator, device=device)


def load_voxel_head(path, *, device=None) -> VoxelHead:
    """A trained voxel head from a checkpoint, in eval mode."""
    from img2prog.training.checkpoint import load_model

    return load_model(path, kind="voxel", train_config=VoxelTrainConfig, model_config=VoxelHeadConfig,
                      network=VoxelHead, device=device)
