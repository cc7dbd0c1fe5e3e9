"""A small viewpoint head: the voxel head's input (a 2.5D sketch) -> the camera's azimuth
and elevation, trained on rendered sets, whose cameras are known.

Azimuth is classified over ``azimuth_bins`` bins (bin ``k`` centred on ``k * 360 / bins``
degrees) against a soft label (a Gaussian over the neighbouring bins): furniture is
often symmetric, so a photo can show several azimuths equally well and the predicted
distribution is allowed to be multi-modal; its top bins seed
:func:`img2prog.completion.evidence.fit_camera`.  Elevation is regressed (degrees).
Angles are those of :class:`img2prog.render.camera.Camera`.

One training loop (:func:`img2prog.training.loop.run`), kind ``"viewpoint"``: the head
learns from the true sketches of the renders (with noise, as the voxel head does) and,
given ``sketch=`` a trained estimator, from its predictions for a share of each batch.
"""
from __future__ import annotations

import os
from dataclasses import asdict, dataclass, field
from pathlib import Path

import torch
from torch import nn

from img2prog.core import constants as C
from img2prog.core.check import check_shape
from img2prog.core.errors import InputError
from img2prog.core.precision import autocast
from img2prog.training.image import ImageTrainConfig, _ImageTask

__all__ = ["ViewpointConfig", "ViewpointHead", "ViewpointTrainConfig", "PRESETS", "set_cameras",
           "bin_centres", "angle_error", "azimuth_soft_label", "evaluate_viewpoint", "train_viewpoint",
           "load_viewpoint"]


@dataclass
class ViewpointConfig:
    """Architecture of :class:`ViewpointHead`."""

    size: int = C.IMAGE_SIZE
    width: int = 16  # ResNet-18 has 64; the head needs far less than the voxel head
    azimuth_bins: int = 24  # 15 degrees a bin
    hidden: int = 64

    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict) -> "ViewpointConfig":
        return cls(**d)


class ViewpointHead(nn.Module):
    """2.5D sketch -> viewpoint.

    Input ``(B, 4, S, S)`` from :func:`img2prog.models.sketch.sketch_to_voxel_input`
    (relative depth, normals, background zeroed).  ``forward`` returns azimuth logits
    ``(B, bins)`` and elevation ``(B,)`` degrees, float32.
    """

    def __init__(self, cfg: ViewpointConfig | None = None):
        super().__init__()
        from img2prog.models.sketch import ResNetEncoder

        self.cfg = cfg = cfg or ViewpointConfig()
        if cfg.size % 32 or cfg.azimuth_bins < 2:
            raise ValueError(f"ViewpointConfig: expected size % 32 == 0 and azimuth_bins >= 2, got "
                             f"{cfg.size}, {cfg.azimuth_bins}")
        self.encoder = ResNetEncoder(4, cfg.width)
        self.out = nn.Sequential(nn.Linear(self.encoder.channels[-1], cfg.hidden), nn.ReLU(inplace=True),
                                 nn.Linear(cfg.hidden, cfg.azimuth_bins + 1))
        lo, hi = C.RENDER_ELEVATION_DEG
        # the regression output is scaled to the renders' range, so that it starts near it
        self.el_mid, self.el_half = (lo + hi) / 2.0, max((hi - lo) / 2.0, 1.0)
        self._fmt = torch.channels_last if cfg.width >= C.CHANNELS_LAST_MIN_WIDTH else torch.contiguous_format
        self.encoder.to(memory_format=self._fmt)
        self.register_buffer("azimuths_deg", bin_centres(cfg.azimuth_bins), persistent=False)

    def forward(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        s = self.cfg.size
        check_shape(x, ["B", "4", str(s), str(s)], name="sketch")
        h = self.encoder(x.contiguous(memory_format=self._fmt))[-1].mean((2, 3))
        out = self.out(h).float()
        return out[:, :-1], self.el_mid + self.el_half * out[:, -1]

    @torch.no_grad()
    def predict(self, x: torch.Tensor) -> dict[str, torch.Tensor]:
        """``(B, 4, S, S)`` -> ``azimuth_prob (B, bins)``, ``azimuths_deg (bins,)`` (the
        bin centres), ``elevation (B,)`` degrees (the module's train/eval mode is the caller's)."""
        logits, el = self(x)
        return {"azimuth_prob": logits.softmax(1), "azimuths_deg": self.azimuths_deg.clone(), "elevation": el}


# ---------------------------------------------------------------- labels, errors
def bin_centres(bins: int, *, device=None) -> torch.Tensor:
    """``(bins,)`` degrees: the azimuth bin centres of a head with ``bins`` bins."""
    return torch.arange(bins, dtype=torch.float32, device=device) * (360.0 / bins)


def set_cameras(root: str | os.PathLike) -> torch.Tensor:
    """``(M, 2)`` float32: azimuth and elevation (degrees) of every sample of a rendered
    set, in the order of :func:`img2prog.data.image_batches.pack_rendered`'s rows."""
    import json

    from img2prog.data.rendered import RenderedDataset

    ds = RenderedDataset(root)  # the entries pack_rendered enumerates, in its order
    metas: dict[str, dict] = {}
    out = torch.empty(len(ds.entries), 2, dtype=torch.float32)
    for k, e in enumerate(ds.entries):
        key = e["meta"]
        if key not in metas:
            path = Path(root) / key
            try:
                metas[key] = json.loads(path.read_text())
            except (OSError, ValueError) as err:
                raise InputError(f"{path}: missing or unreadable ({err.__class__.__name__})") from None
        cam = metas[key]["views"][e["view"]]["camera"]
        out[k, 0] = float(cam["azimuth_deg"]) % 360.0
        out[k, 1] = float(cam["elevation_deg"])
    return out


def angle_error(a: torch.Tensor, b: torch.Tensor, *, period: float = 360.0) -> torch.Tensor:
    """Absolute angular difference of ``a`` and ``b`` (degrees) modulo ``period``, in
    ``[0, period / 2]`` (``period=180``: a half-turn counts as no error)."""
    r = torch.remainder(a - b, period)
    return torch.minimum(r, period - r)


def azimuth_soft_label(azimuth: torch.Tensor, bins: int, *, sigma: float = C.VIEWPOINT_LABEL_SIGMA_DEG) -> torch.Tensor:
    """``(B,)`` degrees -> ``(B, bins)`` probabilities: a Gaussian (``sigma`` degrees) of
    the circular distance to each bin centre, normalised."""
    d = angle_error(azimuth.float()[:, None], bin_centres(bins, device=azimuth.device)[None])
    w = torch.exp(-0.5 * (d / sigma) ** 2)
    return w / w.sum(1, keepdim=True)


# ---------------------------------------------------------------- training config
@dataclass
class ViewpointTrainConfig(ImageTrainConfig):
    """How to train a :class:`ViewpointHead` (``train_set`` / ``val_set``: rendered sets)."""

    model_cls = ViewpointConfig
    model: ViewpointConfig = field(default_factory=ViewpointConfig)
    steps: int = 2000
    batch: int = 32
    lr: float = 2e-3
    eval_every: int = 250
    eval_count: int = 360
    sketch: str = ""  # a sketch checkpoint whose predictions feed part of each batch
    predicted_share: float = 0.25
    depth_noise: float = 0.01  # world units
    normal_noise: float = 0.05
    label_sigma: float = C.VIEWPOINT_LABEL_SIGMA_DEG
    elevation_weight: float = 1.0  # x the L1 error in units of the renders' half elevation range
    init: str = ""  # start from the weights of this viewpoint checkpoint


PRESETS = {
    "default": ViewpointTrainConfig(),
    "tiny": ViewpointTrainConfig(model=ViewpointConfig(size=32, width=8, azimuth_bins=12, hidden=8), steps=2,
                                 batch=2, eval_every=2, eval_count=4, ckpt_every=1, warmup=1),
}


# ---------------------------------------------------------------- evaluation
def _scores(prob: torch.Tensor, el: torch.Tensor, truth: torch.Tensor, bins: int) -> dict[str, torch.Tensor]:
    """Per-sample errors of the top azimuth bin and the elevation (degrees)."""
    top = prob.argmax(1).float() * (360.0 / bins)
    out = {f"az{p}": angle_error(top, truth[:, 0], period=float(p)) for p in (360, 180, 90)}
    return out | {"el": (el - truth[:, 1]).abs()}


@torch.no_grad()
def evaluate_viewpoint(head: ViewpointHead, pack: dict, cameras: torch.Tensor, *, sketch=None, count: int = 360,
                       batch: int = 32, categories=None, device=None, progress: bool = False) -> dict:
    """Held-out viewpoint errors on the test-time crops of the first ``count`` samples,
    from true sketches and, given ``sketch``, from predicted ones.

    Returns ``{"true_sketch": {...}, "predicted_sketch": {...}}`` (the second only with
    ``sketch``), each with ``azimuth_acc15`` (share of samples whose top azimuth bin
    centre is within :data:`~img2prog.core.constants.VIEWPOINT_ACCURACY_DEG` of the
    truth), ``azimuth_acc15_mod180`` and ``azimuth_acc15_mod90`` (the same modulo a half
    and a quarter turn: what the symmetries of furniture leave), ``azimuth_mae`` (degrees),
    ``elevation_mae`` (degrees) and ``samples``.
    """
    from tqdm import tqdm

    from img2prog.data.image_batches import image_batch
    from img2prog.models.sketch import sketch_to_voxel_input
    from img2prog.training.image import _select, predict_sketch

    check_shape(cameras, ["M", "2"], name="cameras")
    if len(cameras) != len(pack["program"]):
        raise InputError(f"cameras: expected one per sample ({len(pack['program'])}), got {len(cameras)}")
    dev = torch.device(device or next(head.parameters()).device)
    was = head.training
    head.eval()
    rows = _select(pack, categories)[:count]
    sources = ["true_sketch"] + (["predicted_sketch"] if sketch is not None else [])
    errs: dict[str, dict[str, list]] = {s: {} for s in sources}
    for s in tqdm(range(0, len(rows), batch), desc="evaluate viewpoint", disable=not progress):
        idx = rows[s:s + batch]
        b = image_batch(pack, idx, size=head.cfg.size, device=dev)
        truth = cameras[idx].to(dev)
        for src in sources:
            if src == "true_sketch":
                x = sketch_to_voxel_input(b["depth"], b["normal"], b["mask"])
            else:
                p = predict_sketch(sketch, b["rgb"])
                x = sketch_to_voxel_input(p["depth"], p["normal"], p["prob"] >= C.SILHOUETTE_THRESHOLD)
            with autocast(dev):
                logits, el = head(x)
            for k, v in _scores(logits.float().softmax(1), el.float(), truth, head.cfg.azimuth_bins).items():
                errs[src].setdefault(k, []).append(v.cpu())
    head.train(was)
    tol = C.VIEWPOINT_ACCURACY_DEG
    out = {}
    for src in sources:
        e = {k: torch.cat(v) for k, v in errs[src].items()}
        out[src] = {"azimuth_acc15": float((e["az360"] <= tol).float().mean()),
                    "azimuth_acc15_mod180": float((e["az180"] <= tol).float().mean()),
                    "azimuth_acc15_mod90": float((e["az90"] <= tol).float().mean()),
                    "azimuth_mae": float(e["az360"].mean()), "elevation_mae": float(e["el"].mean()),
                    "samples": len(e["el"])}
    return out


# ---------------------------------------------------------------- the task
class _ViewpointTask(_ImageTask):
    kind = "viewpoint"

    def __init__(self, cfg: ViewpointTrainConfig, dev, progress: bool = False):
        from img2prog.training.image import sketch_feeding

        self.cfg, self.dev = cfg, dev
        self.model = ViewpointHead(cfg.model).to(dev)
        self.sketch = sketch_feeding(cfg.sketch, cfg.model.size, device=dev)
        self._data(cfg, dev, progress)
        self.cams = set_cameras(cfg.train_set)
        self.val_cams = set_cameras(cfg.val_set) if cfg.val_set else None
        for name, pack, cams in (("train_set", self.train, self.cams), ("val_set", self.val, self.val_cams)):
            if pack is not None and len(cams) != len(pack["program"]):  # a stale pack cache
                raise InputError(f"{name}: {len(cams)} cameras for {len(pack['program'])} packed samples")

    def batch(self, step: int, rank: int):
        idx, b, g = self.draw(step, rank)
        return b, self.cams[idx].to(self.dev), g

    def _input(self, b, g) -> torch.Tensor:
        """True sketches with the flaws of predicted ones (noise, a mask off by a pixel) and,
        with ``sketch``, the estimator's own for the first ``predicted_share`` of the batch."""
        from img2prog.models.sketch import sketch_to_voxel_input
        from img2prog.training.image import predict_sketch

        c = self.cfg
        x = self._noisy(b, g)
        k = int(round(c.predicted_share * len(x))) if self.sketch is not None else 0
        if k:
            p = predict_sketch(self.sketch, b["rgb"][:k])
            x = torch.cat([sketch_to_voxel_input(p["depth"], p["normal"], p["prob"] >= C.SILHOUETTE_THRESHOLD), x[k:]])
        return x

    def loss(self, model, batch):
        b, truth, g = batch
        x = self._input(b, g)
        with autocast(self.dev, enabled=self.cfg.bf16):
            logits, el = model(x)
        bins = self.cfg.model.azimuth_bins
        target = azimuth_soft_label(truth[:, 0], bins, sigma=self.cfg.label_sigma)
        ce = -(target * logits.float().log_softmax(1)).sum(1).mean()
        lo, hi = C.RENDER_ELEVATION_DEG
        l1 = (el.float() - truth[:, 1]).abs().mean() / max((hi - lo) / 2.0, 1.0)
        return ce + self.cfg.elevation_weight * l1, {"azimuth": float(ce.detach()), "elevation": float(l1.detach())}

    def evaluate(self):
        if self.val is None:
            return None
        r = evaluate_viewpoint(self.model, self.val, self.val_cams, sketch=self.sketch, count=self.cfg.eval_count,
                               categories=self.cfg.categories, device=self.dev)
        main = r.get("predicted_sketch", r["true_sketch"])
        # azimuth first; the symmetric figures and elevation break near-ties
        return r, main["azimuth_acc15"] + 0.25 * main["azimuth_acc15_mod180"] - main["elevation_mae"] / 180.0

    def line(self, r):
        return " ".join(f"{k}: azimuth {v['azimuth_acc15']:.3f} (mod 180 {v['azimuth_acc15_mod180']:.3f}, mod 90 "
                        f"{v['azimuth_acc15_mod90']:.3f}) elevation MAE {v['elevation_mae']:.1f} deg"
                        for k, v in r.items())


# ---------------------------------------------------------------- entry points
def train_viewpoint(cfg: ViewpointTrainConfig, out: str | Path, *, resume: bool = False, device=None,
                    progress: bool = True, log=print) -> dict:
    """Train (or resume) a viewpoint head; writes ``last.pt``, ``best.pt`` (kind
    ``"viewpoint"``; the best held-out score, or without a ``val_set`` the last weights),
    ``config.json`` and ``log.jsonl`` into ``out``."""
    from img2prog.training.loop import run

    from img2prog.data.rendered import refuse_test_set

    if not cfg.train_set:
        raise InputError("no training set: give train_set (a folder from img2prog render-dataset)")
    for s in (cfg.train_set, cfg.val_set):
        if s:
            refuse_test_set(s)
    return run(cfg, lambda dev, show: _ViewpointTask(cfg, dev, show), out, resume=resume, device=device,
               progress=progress, log=log)


def load_viewpoint(path, *, device=None) -> ViewpointHead:
    """A trained viewpoint head from a checkpoint, in eval mode."""
    from img2prog.training.checkpoint import load_model

    return load_model(path, kind="viewpoint", train_config=ViewpointTrainConfig, model_config=ViewpointConfig,
                      network=ViewpointHead, device=device)

