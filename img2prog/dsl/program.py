"""The typed program representation: ``Draw`` statements and ``For`` loops.

A program is a tuple of statements.  A :class:`Draw` names a semantic part and a
shape and carries its arguments in the reference's order, split into a position
``P`` (the first three) and a geometry ``G`` (the rest):

======================  ================  =========================================
part, shape             P                 G
======================  ================  =========================================
Leg Cuboid, bars, ...   (h, s1, s2)       (t, r1, r2)         corner-anchored box
Top/Layer Rectangle     (h, c1, c2)       (t, r1, r2)         centred box
Top/Support/Base Square (h, c1, c2)       (t, r)              centred square slab
Top/Base Circle,        (h, c1, c2)       (t, r)              disc
Support Cylinder
Base Line (cross arm)   (h, c1, c2)       (t, r, k)           arm of length r, direction k
Sideboard Cuboid        (h, s1, s2)       (t, r1, r2)         centred in a1, corner in a2
Back Cuboid             (h, s1, s2)       (t, r1, r2, tilt)   tilted box (tilt 0 = upright)
Leg Line                (x1, y1, z1)      (x2, y2, z2, r)     segment between voxel centres
======================  ================  =========================================

All values are integer offsets from the grid centre (voxel index = 16 + value on
the reference 32^3 grid), a0 up.  Loops:

* ``For(times, Translation, u=(dh, d1, d2))``: copy k adds ``k * u`` to the first
  three arguments of every statement of its body (for a Leg Line that moves only
  its first end point, as the reference does).
* ``For(times, Rotation, k=dk, axis=a0)``: copy k turns its body about the vertical
  axis: a Base Line's direction index grows by ``k * dk`` (90 degrees a step); a Leg
  Line turns about the vertical through its first end point by
  ``k * 360 / clamp(times, 3, 6)`` degrees.  Only these two may be rotated.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Union

from img2prog.core import constants as C
from img2prog.core.errors import ProgramError, ProgramSyntaxError

Number = Union[int, float]


@dataclass(frozen=True)
class Draw:
    """Draw one part.  ``semantics`` in :data:`~img2prog.core.constants.SEMANTICS`,
    ``shape`` in :data:`~img2prog.core.constants.SHAPES`.

    Example:
        >>> Draw("Top", "Square", (7, 0, 0), (2, 11)).statement_id
        3
    """

    semantics: str
    shape: str
    P: tuple[int, int, int]
    G: tuple[int, ...]

    def __post_init__(self) -> None:
        object.__setattr__(self, "P", tuple(self.P))
        object.__setattr__(self, "G", tuple(self.G))

    @property
    def statement_id(self) -> int:
        try:
            return C.DRAW_IDS[(self.semantics, self.shape)]
        except KeyError:
            raise ProgramError(_unknown_draw(self.semantics, self.shape)) from None

    @property
    def args(self) -> tuple[int, ...]:
        return self.P + self.G


@dataclass(frozen=True)
class For:
    """A loop over ``body``.  ``kind`` is ``"Translation"`` (offset ``u``) or
    ``"Rotation"`` (direction step ``k`` about ``axis`` ``"a0"``, the only axis the
    encoding has)."""

    times: int
    kind: str
    body: tuple["Statement", ...]
    u: tuple[int, int, int] = (0, 0, 0)
    k: int = 0
    axis: str = "a0"

    def __post_init__(self) -> None:
        object.__setattr__(self, "body", tuple(self.body))
        object.__setattr__(self, "u", tuple(self.u))

    @property
    def statement_id(self) -> int:
        return C.ID_TRANSLATE if self.kind == "Translation" else C.ID_ROTATE

    def step_degrees(self) -> float:
        """Angle between copies of a Rotation: per the body's shape (see module doc)."""
        first = next(iter(_draws(self.body)), None)
        if first is not None and first.statement_id == C.ID_LINE:
            return 360.0 / min(max(self.times, 3), 6)
        return 90.0 * self.k


Statement = Union[Draw, For]
Program = tuple[Statement, ...]

LOOP_KINDS = ("Translation", "Rotation")


def _draws(body):
    for s in body:
        if isinstance(s, For):
            yield from _draws(s.body)
        else:
            yield s


def _unknown_draw(sem: str, shape: str) -> str:
    if sem not in C.SEMANTICS:
        return f"unknown part {sem!r}: expected one of {', '.join(C.SEMANTICS)}"
    if shape not in C.SHAPES:
        return f"unknown shape {shape!r}: expected one of {', '.join(C.SHAPES)}"
    shapes = [s for (p, s) in C.DRAW_IDS if p == sem]
    return f"a {sem} cannot be a {shape}: expected {' or '.join(shapes)}"


def geometry_count(statement_id: int) -> int:
    """Number of G values of a draw (its argument count minus the 3 of P)."""
    return C.ARG_COUNTS[statement_id] - 3


def validate(program: Program, *, where=None, source=None) -> Program:
    """Check a program against the DSL's rules and return it unchanged.

    Raises :class:`ProgramError` naming the statement (its path ``2.1`` = second
    statement, its first child), or :class:`ProgramSyntaxError` with line:col when
    ``where`` maps ``id(statement)`` to its text position, for: unknown part or shape, a wrong number of P/G values, non-integer,
    NaN or infinite values, values far outside the grid (|v| > ``ARG_LIMIT``), loop
    counts outside [1, MAX_FOR_TIMES], empty loop bodies, an unknown loop kind or
    axis, and a Rotation whose body holds anything but Base Line / Leg Line draws.
    """
    if not isinstance(program, (tuple, list)):
        raise ProgramError(f"a program is a sequence of statements, got {type(program).__name__}")
    _validate(tuple(program), (), _Fail(where or {}, source))
    return tuple(program)


class _Fail:
    """Raises a rule violation at a statement: with line:col when the statement came
    from text (``where`` maps ``id(statement)`` to ``(line, col)``), else by path."""

    def __init__(self, where, source):
        self.where, self.source = where, source

    def __call__(self, s, path, msg):
        if id(s) in self.where:
            line, col = self.where[id(s)]
            raise ProgramSyntaxError(msg, line=line, col=col, source=self.source)
        raise ProgramError("statement " + ".".join(str(i + 1) for i in path) + ": " + msg)


def _bad_values(values, what: str):
    for v in values:
        if isinstance(v, bool) or not isinstance(v, (int, float)):
            return f"{what} must hold numbers, got {v!r}"
        if isinstance(v, float) and not math.isfinite(v):
            return f"{what} must be finite, got {v}"
        if isinstance(v, float) and not v.is_integer():
            return f"{what} must hold integers, got {v}"
        if abs(v) > C.ARG_LIMIT:
            return f"{what} value {v} is far outside the grid (expected |v| <= {C.ARG_LIMIT})"
    return None


def _validate(body, prefix, fail, in_rotation=False) -> None:
    for i, s in enumerate(body):
        path = prefix + (i,)
        if isinstance(s, Draw):
            if (s.semantics, s.shape) not in C.DRAW_IDS:
                fail(s, path, _unknown_draw(s.semantics, s.shape))
            sid = s.statement_id
            name = f"{s.semantics} {s.shape}"
            if len(s.P) != 3:
                fail(s, path, f"P of {name} takes 3 values, got {len(s.P)}")
            if len(s.G) != geometry_count(sid):
                fail(s, path, f"G of {name} takes {geometry_count(sid)} values, got {len(s.G)}")
            msg = _bad_values(s.P, "P") or _bad_values(s.G, "G")
            if msg:
                fail(s, path, msg)
            if in_rotation and sid not in C.ROTATABLE:
                fail(s, path, f"a Rotation can only turn Base Line or Leg Line, got {name}")
        elif isinstance(s, For):
            if s.kind not in LOOP_KINDS:
                fail(s, path, f"unknown loop kind {s.kind!r}: expected Translation or Rotation")
            msg = _bad_values([s.times], "loop count") or _bad_values(s.u, "u") or _bad_values([s.k], "k")
            if msg:
                fail(s, path, msg)
            if not 1 <= s.times <= C.MAX_FOR_TIMES:
                fail(s, path, f"loop count must be in [1, {C.MAX_FOR_TIMES}], got {s.times}")
            if len(s.u) != 3:
                fail(s, path, f"u takes 3 values, got {len(s.u)}")
            if s.axis != "a0":
                fail(s, path, f"rotation axis must be a0 (vertical), got {s.axis!r}")
            if not s.body:
                fail(s, path, "empty loop body")
            _validate(s.body, path, fail, in_rotation or s.kind == "Rotation")
        else:
            fail(s, path, f"expected Draw or For, got {type(s).__name__}")


def canonical(program: Program) -> Program:
    """The program with every value an ``int`` (floats holding integers are converted)."""
    out = []
    for s in program:
        if isinstance(s, Draw):
            out.append(Draw(s.semantics, s.shape, tuple(int(v) for v in s.P), tuple(int(v) for v in s.G)))
        else:
            out.append(For(int(s.times), s.kind, canonical(s.body), tuple(int(v) for v in s.u), int(s.k), s.axis))
    return tuple(out)


def count_draws(program: Program) -> int:
    """Number of Draw statements (loops not unrolled)."""
    return sum(1 for _ in _draws(program))
