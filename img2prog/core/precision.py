"""bf16 autocast where the hardware runs it fast, fp32 elsewhere.

On CPUs bf16 is fast only where the hardware computes in it (AVX512-BF16 or AMX).
oneDNN runs bf16 on any AVX-512 CPU (``torch.ops.mkldnn._is_mkldnn_bf16_supported``),
but there by converting to fp32 and back, and on AVX2 in slow reference code.  Measured
(torch 2.13, one thread, ``img2prog bench train-generator|train-executor``), a training
step in bf16 autocast against fp32: on an AVX2 AMD EPYC 14.0 s against 0.84 s
(generator) and 15.1 s against 0.94 s (executor); on an AVX-512 Intel Xeon without
AVX512-BF16 (Skylake, 2.0 GHz) 1.83 s against 1.07 s and 2.95 s against 1.36 s.  So
every network of the project asks :func:`autocast` instead of opening a bf16 autocast
itself.  ``IMG2PROG_BF16=1`` / ``=0`` forces the choice (for comparisons).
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
        # Native bf16 arithmetic only: oneDNN's own test also passes plain AVX-512.
        cpu = torch.cpu
        tests = [getattr(cpu, n, None) for n in ("_is_avx512_bf16_supported", "_is_amx_tile_supported")]
        try:
            return any(bool(t()) for t in tests if t is not None)
        except RuntimeError:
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
