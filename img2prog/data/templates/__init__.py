"""Synthetic shape templates, per category.

:data:`TEMPLATES` maps a category to its templates, each a :class:`Template` whose
``build(rng)`` returns ``(program, variant)`` in the build frame (floor at a0 offset
0, centred near a1 = a2 = 0); :mod:`img2prog.data.sampling` picks a template by
weight, builds it and moves it into the sampling frame.  The templates, their
parameter ranges and their weights are documented in :mod:`.table`, :mod:`.chair`
and :mod:`.extra`.
"""
from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from img2prog.data.templates import chair, extra, table
from img2prog.dsl.program import Program


@dataclass(frozen=True)
class Template:
    """One template: ``build(rng) -> (program, variant dict)``; ``weight`` is its
    relative sampling weight within its category."""

    category: str
    index: int
    name: str
    build: Callable[[np.random.Generator], tuple[Program, dict]]
    weight: float = 1.0


def _register(category: str, entries) -> tuple[Template, ...]:
    return tuple(Template(category, i, name, fn, float(w)) for i, (name, fn, w) in enumerate(entries))


TEMPLATES: dict[str, tuple[Template, ...]] = {
    "table": _register("table", table.TEMPLATES),
    "chair": _register("chair", chair.TEMPLATES),
    "bed": _register("bed", extra.BED),
    "bench": _register("bench", extra.BENCH),
    "sofa": _register("sofa", extra.SOFA),
    "cabinet": _register("cabinet", extra.CABINET),
}
"""category -> its templates, in index order."""


def template_names(category: str) -> tuple[str, ...]:
    """Names of a category's templates, in index order."""
    return tuple(t.name for t in TEMPLATES[category])


__all__ = ["TEMPLATES", "Template", "template_names"]
