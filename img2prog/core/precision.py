"""bf16 autocast where the hardware runs it fast, fp32 elsewhere.

On CPUs oneDNN has fast bf16 kernels from AVX-512 on (native with AVX512-BF16 or AMX);
on an AVX2 CPU bf16 convolutions fall back to slow reference code.  Measured on an
AVX2 AMD EPYC (torch 2.13, one thread, ``img2prog bench train-generator|train-executor``):
a training step takes 14.0 s (generator) and 15.1 s (executor) in bf16 autocast, 0.84 s
and 0.94 s in fp32.  So every network of the project asks :func:`autocast` instead of
opening a bf16 autocast itself.  ``IMG2PROG_BF16=1`` / ``=0`` forces the choice (for comparisons).
"""
from __future__ import annotations

import functools
import os

__all__ = ["autocast", "bf16_fast"]

ENV = "IMG2PROG_BF16"


@functools.lru_cache(maxsize=None)
def _device_bf16(kind: str) -> bool:
    import torch

    if kind == "cuda":
        return bool(torch.cuda.is_bf16_supported())
    if kind == "cpu":
        try:  # oneDNN's own test: AVX-512 (BW, VL, DQ) or better
            return bool(torch.ops.mkldnn._is_mkldnn_bf16_supported())
        except (AttributeError, RuntimeError):
            return False
    return False


def bf16_fast(device) -> bool:
    """Whether bf16 autocast runs fast on ``device`` (a ``torch.device`` or its name)."""
    import torch

    forced = os.environ.get(ENV, "").strip()
    if forced in ("0", "1"):
        return forced == "1"
    if forced:
        from img2prog.core.errors import Img2ProgError

        raise Img2ProgError(f"{ENV}={forced!r}: expected 0 or 1")
    d = torch.device(device)
    return _device_bf16(d.type)


def autocast(device, *, enabled: bool = True):
    """``torch.autocast`` in bf16 on ``device`` when ``enabled`` and :func:`bf16_fast`,
    otherwise a disabled one (fp32)."""
    import torch

    d = torch.device(device)
    return torch.autocast(d.type, dtype=torch.bfloat16, enabled=enabled and bf16_fast(d))
