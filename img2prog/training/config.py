"""What every trainer's config holds: schedule, data mix, evaluation and checkpoint cadence.

A trainer subclasses :class:`TrainConfig`, adds its ``model`` config (with
``to_dict``/``from_dict``) and its own fields, and overrides defaults by declaring a
field again.
"""
from __future__ import annotations

from dataclasses import asdict, dataclass, field
from typing import ClassVar

from img2prog.core import constants as C
from img2prog.data.blocks import DEFAULT_MIX  # template categories and their training shares


@dataclass
class TrainConfig:
    """Shared training fields; saved next to every checkpoint (``to_dict``)."""

    model_cls: ClassVar[type]  # the model config class, for from_dict

    steps: int = 10_000
    batch: int = 32
    lr: float = 1e-3
    lr_final: float = 3e-5
    warmup: int = 200
    weight_decay: float = 0.0
    categories: dict = field(default_factory=lambda: dict(DEFAULT_MIX))
    seed: int = 0
    eval_seed: int = C.EVAL_SEED
    eval_every: int = 1000
    eval_count: int = 500
    ckpt_every: int = 200
    bf16: bool = True  # bf16 autocast where the device runs it fast (core.precision), fp32 elsewhere
    clip: float = 1.0

    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict):
        d = dict(d)
        d["model"] = cls.model_cls.from_dict(d["model"])
        return cls(**d)
