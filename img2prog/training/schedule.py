"""Learning-rate schedule shared by the trainers."""
from __future__ import annotations

import math


def warmup_cosine_lr(cfg, step: int) -> float:
    """Linear warm-up over ``cfg.warmup`` steps, then a cosine from ``cfg.lr`` down to
    ``cfg.lr_final`` at ``cfg.steps``.  ``cfg`` is any train config with those fields.

    Example:
        >>> from types import SimpleNamespace as S
        >>> c = S(lr=1e-3, lr_final=0.0, warmup=10, steps=110)
        >>> warmup_cosine_lr(c, 0), warmup_cosine_lr(c, 60), warmup_cosine_lr(c, 110)
        (0.0001, 0.0005, 0.0)
    """
    if step < cfg.warmup:
        return cfg.lr * (step + 1) / cfg.warmup
    t = min(1.0, (step - cfg.warmup) / max(1, cfg.steps - cfg.warmup))
    return cfg.lr_final + 0.5 * (cfg.lr - cfg.lr_final) * (1 + math.cos(math.pi * t))
