"""Shape checks on entry, in the spirit of kornia's KORNIA_CHECK_SHAPE."""
from __future__ import annotations

from collections.abc import Sequence
from typing import Any

from img2prog.core.errors import ShapeError


def check_shape(x: Any, dims: Sequence[str], *, name: str = "input") -> None:
    """Raise :class:`ShapeError` unless ``x.shape`` matches ``dims``.

    ``dims`` holds letters (any size, e.g. ``"B"``) or integer strings (that exact size).
    A letter that repeats must have the same size each time.

    Example:
        >>> import numpy as np
        >>> check_shape(np.zeros((2, 8, 8, 8)), ["B", "D", "D", "D"])
        >>> check_shape(np.zeros((2, 8)), ["B", "3"])
        Traceback (most recent call last):
        ...
        img2prog.core.errors.ShapeError: input: expected shape (B, 3), got (2, 8)
    """
    shape = tuple(getattr(x, "shape", ()))
    want = "(" + ", ".join(dims) + ")"
    bad = ShapeError(f"{name}: expected shape {want}, got {shape}")
    if len(shape) != len(dims):
        raise bad
    seen: dict[str, int] = {}
    for size, d in zip(shape, dims):
        if d.isdigit():
            if size != int(d):
                raise bad
        elif seen.setdefault(d, size) != size:
            raise bad
