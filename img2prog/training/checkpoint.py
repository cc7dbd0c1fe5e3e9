"""Checkpoints: ``state_dict`` + config + metrics, written atomically, read with
``weights_only=True`` so that loading never runs pickled code."""
from __future__ import annotations

import io
import os
from pathlib import Path
from typing import Any

import torch

from img2prog.core.errors import CheckpointError

FORMAT = "img2prog-checkpoint-1"


def save_checkpoint(path: str | os.PathLike, *, kind: str, model: dict, config: dict,
                    metrics: dict | None = None, extra: dict | None = None, half: bool = False,
                    int8: bool = False) -> None:
    """Write a checkpoint atomically.  ``half`` stores floating tensors as fp16 (shipping);
    ``int8`` stores the large ones (matrices and kernels) as int8 with an fp16 scale per
    output row (:func:`quantize_state`; half the size of fp16), the rest as fp16."""
    from img2prog.io.atomic import atomic_write_bytes

    scales = None
    if int8:
        model, scales = quantize_state(model)
    elif half:
        model = {k: (v.half() if v.is_floating_point() else v) for k, v in model.items()}
    blob = {"format": FORMAT, "kind": kind, "model": model, "config": config,
            "metrics": metrics or {}, **(extra or {})}
    if scales is not None:
        blob["int8_scales"] = scales
    buf = io.BytesIO()
    torch.save(blob, buf)
    atomic_write_bytes(path, buf.getvalue())


def load_checkpoint(path: str | os.PathLike, *, kind: str | None = None, map_location="cpu") -> dict[str, Any]:
    """Read a checkpoint; a missing, corrupt, truncated or foreign file raises
    :class:`CheckpointError` in one line."""
    path = Path(path)
    if not path.is_file():
        raise CheckpointError(f"{path}: no such checkpoint")
    try:
        blob = torch.load(path, map_location=map_location, weights_only=True)
    except Exception as e:  # torch raises many types for bad files; all mean 'not a checkpoint'
        msg = str(e).strip().splitlines()[0] if str(e).strip() else e.__class__.__name__
        raise CheckpointError(f"{path}: not a readable checkpoint (corrupt or truncated?): {msg[:120]}") from None
    if not isinstance(blob, dict) or blob.get("format") != FORMAT:
        raise CheckpointError(f"{path}: not an img2prog checkpoint (expected format {FORMAT!r})")
    if kind is not None and blob.get("kind") != kind:
        raise CheckpointError(f"{path}: holds a {blob.get('kind')!r} checkpoint, expected {kind!r}")
    if "int8_scales" in blob:
        blob["model"] = dequantize_state(blob["model"], blob.pop("int8_scales"))
    return blob


_INT8_MIN_SIZE = 1024  # tensors smaller than this (biases, norms) stay fp16


def quantize_state(state: dict) -> tuple[dict, dict]:
    """A state_dict -> (state with its large floating tensors as int8, their fp16 scales):
    symmetric, one scale per output row (dim 0), ``w = q * scale``."""
    out, scales = {}, {}
    for k, v in state.items():
        if v.is_floating_point() and v.dim() >= 2 and v.numel() >= _INT8_MIN_SIZE:
            rows = v.detach().float().reshape(v.shape[0], -1)
            scale = (rows.abs().amax(1) / 127.0).clamp_min(1e-12)
            out[k] = torch.round(rows / scale[:, None]).to(torch.int8).reshape(v.shape)
            scales[k] = scale.half()
        else:
            out[k] = v.half() if v.is_floating_point() else v
    return out, scales


def dequantize_state(state: dict, scales: dict) -> dict:
    """The inverse of :func:`quantize_state` (float32 for the quantised tensors)."""
    out = dict(state)
    for k, scale in scales.items():
        q = state[k]
        out[k] = (q.float().reshape(q.shape[0], -1) * scale.float()[:, None]).reshape(q.shape)
    return out


def load_state(module: torch.nn.Module, state: dict, *, path: str | os.PathLike = "checkpoint") -> None:
    """Load a state_dict (fp16 weights are cast to the module's dtype); mismatches raise
    :class:`CheckpointError`."""
    own = module.state_dict()
    missing = sorted(set(own) - set(state))
    unexpected = sorted(set(state) - set(own))
    if missing or unexpected:
        raise CheckpointError(f"{path}: weights do not fit this model (missing {missing[:3]}, unexpected {unexpected[:3]})")
    for k, v in state.items():
        if v.shape != own[k].shape:
            raise CheckpointError(f"{path}: weight {k} has shape {tuple(v.shape)}, the model expects {tuple(own[k].shape)}")
    module.load_state_dict({k: v.to(own[k].dtype) for k, v in state.items()})


def load_matching(module: torch.nn.Module, path: str | os.PathLike, *, kind: str) -> list[str]:
    """Warm start: copy every tensor of the checkpoint at ``path`` whose name and shape
    match ``module``'s; returns the names of the module's tensors left as they were."""
    state = load_checkpoint(path, kind=kind)["model"]
    own = module.state_dict()
    fit = {k: v.to(own[k].dtype) for k, v in state.items() if k in own and v.shape == own[k].shape}
    if not fit:
        raise CheckpointError(f"{path}: no weight fits this model")
    module.load_state_dict(fit, strict=False)
    return sorted(set(own) - set(fit))


def load_model(path: str | os.PathLike, *, kind: str, train_config, model_config, network, device=None):
    """A trained network from a checkpoint of ``kind``, in eval mode on ``device``.

    The checkpoint's config is either a training config (``train_config.from_dict``,
    whose ``model`` field builds the network) or a bare ``model_config``; a config that
    builds no ``network`` raises :class:`CheckpointError` in one line.
    """
    ck = load_checkpoint(path, kind=kind)
    conf = ck.get("config") or {}
    try:
        mcfg = train_config.from_dict(conf).model if "model" in conf else model_config.from_dict(conf)
        model = network(mcfg)
    except (TypeError, KeyError, ValueError) as e:
        raise CheckpointError(f"{path}: its config does not describe {'an' if kind[0] in 'aeiou' else 'a'} {kind} network ({e})") from None
    load_state(model, ck["model"], path=path)
    return model.to(device or "cpu").eval()
