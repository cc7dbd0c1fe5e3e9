"""Sampling synthetic shape programs from the templates.

Every sample is a ``(program, meta)`` pair: a valid program that fits the block form
(at most 10 top-level blocks) and the 20-row label form, and draws inside the 32^3
grid; ``meta`` holds ``category``, ``template`` (the template's name),
``template_index``, ``frame``, ``shift`` (what moved the build frame into the
sampling frame) and ``variant`` (the template's own choices).

Frames (see :func:`img2prog.data.templates._parts.place`):

* ``"centred"`` (default): the shape's exact voxel bounding box is centred on the
  grid on all three axes, as the reference's templates are (their legs start at
  ``-height / 2``) and as the reference voxelises real ShapeNet shapes (bounding box
  centred, longest side 24, 4 voxels of margin), so that synthetic and real inputs
  share one frame;
* ``"floor"``: the lowest voxel on layer a0 = 0 (standing on the grid's floor),
  centred in a1 and a2.

Determinism: sample ``i`` of ``sample_programs(category, count, seed=s)`` is drawn
from its own stream ``np.random.default_rng([s, i])``, so it does not depend on
``count``, on ``start`` or on what else was sampled, and a sharded writer can
regenerate sample ``i`` alone (:func:`sample_at`, or
``sample_program(category, np.random.default_rng([s, i]))`` as
``img2prog.data.shards`` does).  Different categories under one seed share the
streams; their programs are unrelated anyway.

Template weights: uniform within each category (documented per template module).

Example:
    >>> progs = sample_programs("table", 3, seed=0)
    >>> [m["category"] for _, m in progs]
    ['table', 'table', 'table']
    >>> sample_at("table", 2, seed=0) == progs[2]
    True
"""
from __future__ import annotations

import numpy as np

from img2prog.core.errors import Img2ProgError
from img2prog.data.templates import TEMPLATES
from img2prog.data.templates._parts import FRAMES, place
from img2prog.dsl.program import Program, validate

CATEGORIES: tuple[str, ...] = ("table", "chair", "bed", "bench", "sofa", "cabinet")
"""The categories with templates."""

_WEIGHTS = {c: np.array([t.weight for t in TEMPLATES[c]]) / sum(t.weight for t in TEMPLATES[c])
            for c in CATEGORIES}


def _check_category(category) -> None:
    if category not in CATEGORIES:
        raise Img2ProgError(f"unknown category {category!r}: expected one of {', '.join(CATEGORIES)}")


def _check_frame(frame) -> None:
    if frame not in FRAMES:
        raise Img2ProgError(f"unknown frame {frame!r}: expected one of {', '.join(FRAMES)}")


def sample_program(category: str, rng: np.random.Generator, *, frame: str = "centred",
                   template: str | int | None = None) -> tuple[Program, dict]:
    """Draw one program of ``category`` from ``rng``.

    Args:
        category: one of :data:`CATEGORIES`.
        rng: a ``numpy.random.Generator``.
        frame: ``"centred"`` or ``"floor"`` (see the module doc).
        template: force one template (its name or index) instead of drawing one by
            weight.

    Returns:
        ``(program, meta)``; meta holds category, template (name), template_index,
        frame, shift and variant.
    """
    _check_category(category)
    _check_frame(frame)
    if not isinstance(rng, np.random.Generator):
        raise Img2ProgError(f"rng: expected a numpy.random.Generator, got {type(rng).__name__}")
    temps = TEMPLATES[category]
    if template is None:
        tpl = temps[int(rng.choice(len(temps), p=_WEIGHTS[category]))]
    else:
        found = [t for t in temps if template in (t.name, t.index)]
        if not found or isinstance(template, bool):
            names = ", ".join(t.name for t in temps)
            raise Img2ProgError(f"unknown {category} template {template!r}: expected one of {names}")
        tpl = found[0]
    program, variant = tpl.build(rng)
    program, d = place(validate(program), frame)
    meta = {"category": category, "template": tpl.name, "template_index": tpl.index,
            "frame": frame, "shift": d, "variant": variant}
    return program, meta


def sample_rng(category: str, index: int, *, seed: int) -> np.random.Generator:
    """The stream of sample ``index`` of ``category`` under ``seed``."""
    _check_category(category)
    for name, v in (("seed", seed), ("index", index)):
        if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < 0:
            raise Img2ProgError(f"{name}: expected a non-negative int, got {v!r}")
    return np.random.default_rng([int(seed), int(index)])


def sample_at(category: str, index: int, *, seed: int, frame: str = "centred") -> tuple[Program, dict]:
    """Sample ``index`` of ``sample_programs(category, ..., seed=seed)`` alone."""
    program, meta = sample_program(category, sample_rng(category, index, seed=seed), frame=frame)
    meta["index"] = int(index)
    meta["seed"] = int(seed)
    return program, meta


def sample_programs(category: str, count: int, *, seed: int, start: int = 0,
                    frame: str = "centred") -> list[tuple[Program, dict]]:
    """Samples ``start .. start + count - 1`` of ``category`` under ``seed``
    (deterministic; sample ``i`` uses the stream ``default_rng([seed, i])``)."""
    _check_category(category)
    _check_frame(frame)
    for name, v in (("count", count), ("start", start)):
        if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < 0:
            raise Img2ProgError(f"{name}: expected a non-negative int, got {v!r}")
    return [sample_at(category, i, seed=seed, frame=frame) for i in range(start, start + count)]


__all__ = ["CATEGORIES", "FRAMES", "sample_program", "sample_programs", "sample_at", "sample_rng"]
