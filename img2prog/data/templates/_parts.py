"""Building blocks shared by the templates: part constructors, loops, random draws,
and the frame (exact bounding box of a program, and moving a program).

Every constructor takes the reference's argument order (see
``img2prog.dsl.program``) and turns numpy integers into plain ``int`` (validation
rejects ``np.int64``).
"""
from __future__ import annotations

import functools
import math

import numpy as np

from img2prog.core import constants as C
from img2prog.core.errors import Img2ProgError
from img2prog.dsl.program import Draw, For, Program
from img2prog.executor.symbolic import unroll

N = C.GRID_SIZE
O = C.CENTER  # program offset 0 = voxel index O


def _i(values) -> tuple[int, ...]:
    return tuple(int(v) for v in values)


# ------------------------------------------------------------------ parts
def corner(sem: str, h, s1, s2, t, r1, r2) -> Draw:
    """A corner-anchored box: a0 [h, h+t), a1 [s1, s1+r1), a2 [s2, s2+r2).
    ``sem`` in Leg, HorizontalBar, VerticalBoard, Locker, ChairBeam, BackSupport."""
    return Draw(sem, "Cuboid", _i((h, s1, s2)), _i((t, r1, r2)))


def leg(h, s1, s2, t, r1, r2) -> Draw:
    return corner("Leg", h, s1, s2, t, r1, r2)


def bar(h, s1, s2, t, r1, r2) -> Draw:
    return corner("HorizontalBar", h, s1, s2, t, r1, r2)


def board(h, s1, s2, t, r1, r2) -> Draw:
    return corner("VerticalBoard", h, s1, s2, t, r1, r2)


def locker(h, s1, s2, t, r1, r2) -> Draw:
    return corner("Locker", h, s1, s2, t, r1, r2)


def beam(h, s1, s2, t, r1, r2) -> Draw:
    return corner("ChairBeam", h, s1, s2, t, r1, r2)


def back_support(h, s1, s2, t, r1, r2) -> Draw:
    return corner("BackSupport", h, s1, s2, t, r1, r2)


def top(kind: str, h, c1, c2, t, r1, r2=None) -> Draw:
    """A top: ``kind`` rectangle (r1, r2 half-sizes), square or circle (radius r1)."""
    if kind == "rectangle":
        return Draw("Top", "Rectangle", _i((h, c1, c2)), _i((t, r1, r2)))
    return Draw("Top", kind.capitalize(), _i((h, c1, c2)), _i((t, r1)))


def layer(h, c1, c2, t, r1, r2) -> Draw:
    return Draw("Layer", "Rectangle", _i((h, c1, c2)), _i((t, r1, r2)))


def support(kind: str, h, c1, c2, t, r) -> Draw:
    """A support: ``kind`` cylinder or square (Support Cuboid)."""
    return Draw("Support", "Cylinder" if kind == "cylinder" else "Cuboid", _i((h, c1, c2)), _i((t, r)))


def base(kind: str, h, c1, c2, t, r) -> Draw:
    """A base slab: ``kind`` circle or square."""
    return Draw("Base", kind.capitalize(), _i((h, c1, c2)), _i((t, r)))


def arm(h, c1, c2, t, r, k) -> Draw:
    """A cross-base arm (Base Line): 2 wide, length r, direction k."""
    return Draw("Base", "Line", _i((h, c1, c2)), _i((t, r, k)))


def sideboard(h, s1, s2, t, r1, r2) -> Draw:
    """Centred in a1 [s1-r1, s1+r1), corner in a2 [s2, s2+r2)."""
    return Draw("Sideboard", "Cuboid", _i((h, s1, s2)), _i((t, r1, r2)))


def back(h, s1, s2, t, r1, r2, g) -> Draw:
    """A tilted back: t layers from a0 = h, layer k's a1 from rint(g / t * k + s1), depth r1."""
    return Draw("Back", "Cuboid", _i((h, s1, s2)), _i((t, r1, r2, g)))


def line(p, q, r=1) -> Draw:
    """A Leg Line between the voxel centres p and q (a0, a1, a2), radius r."""
    return Draw("Leg", "Line", _i(p), _i(tuple(q) + (r,)))


def tr(n, u, *body) -> For:
    """``For(n, Translation, u)`` over ``body``."""
    return For(int(n), "Translation", tuple(body), u=_i(u))


def grid(n1, u, n2, v, draw) -> For:
    """A 2-D grid of copies: ``For(n1, u) { For(n2, v) { draw } }``."""
    return tr(n1, u, tr(n2, v, draw))


def rot(n, k, draw) -> For:
    """``For(n, Rotation, k)`` over one Base Line or Leg Line."""
    return For(int(n), "Rotation", (draw,), k=int(k))


def legs4(h, s1, s2, t, w, l) -> For:
    """Four legs of section (w, l) at the corners: a1 [-s1-w, -s1) and [s1, s1+w),
    a2 [-s2-l, -s2) and [s2, s2+l); one block ``[T, T, P]``."""
    return grid(2, (0, 2 * s1 + w, 0), 2, (0, 0, 2 * s2 + l), leg(h, -s1 - w, -s2 - l, t, w, l))


def star(n, hub, foot, radius, angle_deg) -> For:
    """A star base of ``n`` Leg Lines (radius 1) from the ``hub`` (a0, a1, a2) to feet
    at height ``foot`` and horizontal distance ``radius``, the first at ``angle_deg``
    (0 = toward +a2, 90 = toward -a1)."""
    a = math.radians(angle_deg)
    end = (foot, hub[1] + int(np.rint(-radius * math.sin(a))), hub[2] + int(np.rint(radius * math.cos(a))))
    return rot(n, 1, line(hub, end, 1))


def floor_star(n, drop, radius, angle_deg) -> tuple[For, int]:
    """A :func:`star` whose feet stand on layer a0 offset 0, its hub ``drop`` voxels
    above the feet' centres; returns ``(loop, hub height)``."""
    s = star(n, (1 + drop, 0, 0), 1, radius, angle_deg)
    d = O - bbox((s,))[0][0]
    return shift((s,), (d, 0, 0))[0], 1 + drop + d


# ------------------------------------------------------------------ random draws
def ri(rng: np.random.Generator, lo: int, hi: int) -> int:
    """A uniform integer in [lo, hi] (both inclusive)."""
    return int(rng.integers(lo, hi + 1)) if hi > lo else int(lo)


def pick(rng: np.random.Generator, options, p=None):
    """One of ``options`` (weights ``p``, normalised here)."""
    if p is None:
        return options[int(rng.integers(len(options)))]
    w = np.asarray(p, dtype=float)
    return options[int(rng.choice(len(options), p=w / w.sum()))]


def chance(rng: np.random.Generator, p: float) -> bool:
    return bool(rng.random() < p)


# ------------------------------------------------------------------ frame
def shift(program: Program, d) -> Program:
    """The program moved by ``d = (d0, d1, d2)`` voxels: every top-level position moves
    (loop offsets and rotations are translation-invariant; a Leg Line moves both ends)."""
    d = _i(d)

    def move(s):
        if isinstance(s, For):
            return For(s.times, s.kind, tuple(move(c) for c in s.body), s.u, s.k, s.axis)
        P = tuple(p + q for p, q in zip(s.P, d))
        G = s.G
        if s.statement_id == C.ID_LINE:
            G = tuple(g + q for g, q in zip(G[:3], d)) + G[3:]
        return Draw(s.semantics, s.shape, P, G)

    return tuple(move(s) for s in program)


def row_bbox(row) -> tuple[tuple[int, int, int], tuple[int, int, int]] | None:
    """Exact voxel bounding box ``[lo, hi)`` (voxel indices on the 32^3 grid, not
    clamped) of one unrolled primitive row, or None when it draws nothing."""
    sid = int(row[0])
    a = [int(v) for v in row[1:]]
    h, p1, p2 = a[0] + O, a[1] + O, a[2] + O
    if sid == C.ID_LINE:
        return _line_bbox(a)
    t = a[3]
    if sid in C.CORNER_CUBOIDS:
        lo, hi = (h, p1, p2), (h + t, p1 + a[4], p2 + a[5])
    elif sid in C.CENTRED_RECTANGLES:
        lo, hi = (h, p1 - a[4], p2 - a[5]), (h + t, p1 + a[4], p2 + a[5])
    elif sid in C.CENTRED_SQUARES or sid in C.DISCS:
        # an integer-radius disc holds exactly the voxels of [c - r, c + r) on each axis
        r = a[4]
        lo, hi = (h, p1 - r, p2 - r), (h + t, p1 + r, p2 + r)
    elif sid == C.ID_SIDEBOARD:
        lo, hi = (h, p1 - a[4], p2), (h + t, p1 + a[4], p2 + a[5])
    elif sid == C.ID_BASE_LINE:
        r, k = a[4], a[5] % 4
        lo1, hi1, lo2, hi2 = [(p1 - 1, p1 + 1, p2 - r, p2), (p1, p1 + r, p2 - 1, p2 + 1),
                              (p1 - 1, p1 + 1, p2, p2 + r), (p1 - r, p1, p2 - 1, p2 + 1)][k]
        lo, hi = (h, lo1, lo2), (h + t, hi1, hi2)
    elif sid == C.ID_BACK:
        r1, r2, g = a[4], a[5], a[6]
        # layer k starts at rint(g / t * k + s1), as the executor draws it (s1 inside the rounding)
        shifts = [g] if t == 0 else [int(np.rint(g / t * k + a[1])) - a[1] for k in range(t)]
        lo, hi = (h, p1 + min(shifts), p2), (h + t, p1 + max(shifts) + r1, p2 + r2)
    else:
        return None
    if any(x >= y for x, y in zip(lo, hi)):
        return None
    return lo, hi


def _line_bbox(a):
    """Bounding box of the voxels whose centre lies within r of the segment's line and
    projects onto the segment (integer arithmetic: the executor's set on 32^3)."""
    return _segment_bbox(*(int(v) for v in a[:7]))


@functools.lru_cache(maxsize=1 << 14)
def _segment_bbox(p0, p1, p2, q0, q1, q2, r):
    # Per axis, the first and last slab holding a voxel of the set.  Broadcast over the
    # box's axes (no meshgrid copies), cached: templates draw the same legs again and
    # again, and this is most of a training batch's template sampling.
    p = np.array((p0, p1, p2), dtype=np.int64) + O
    d = np.array((q0 - p0, q1 - p1, q2 - p2), dtype=np.int64)
    r = abs(r)
    lo, hi = np.minimum(p, p + d) - r, np.maximum(p, p + d) + r
    X, Y, Z = (np.arange(lo[i], hi[i] + 1) - p[i] for i in range(3))
    X, Y, Z = X[:, None, None], Y[None, :, None], Z[None, None, :]
    dd = int(d @ d)
    if dd == 0:
        on = X * X + Y * Y + Z * Z <= r * r
    else:
        proj = X * d[0] + Y * d[1] + Z * d[2]
        cx, cy, cz = Y * d[2] - Z * d[1], Z * d[0] - X * d[2], X * d[1] - Y * d[0]
        on = (cx * cx + cy * cy + cz * cz <= r * r * dd) & (proj >= 0) & (proj <= dd)
    spans = [np.flatnonzero(on.any(axis=tuple(j for j in range(3) if j != i))) for i in range(3)]
    if not len(spans[0]):
        return None
    return (tuple(int(lo[i] + spans[i][0]) for i in range(3)),
            tuple(int(lo[i] + spans[i][-1] + 1) for i in range(3)))


def bbox(program: Program) -> tuple[tuple[int, int, int], tuple[int, int, int]]:
    """Exact voxel bounding box ``[lo, hi)`` of everything the program draws (voxel
    indices on the 32^3 grid, not clamped, so a box reaching outside shows it)."""
    boxes = [b for b in (row_bbox(r) for r in unroll(program)) if b is not None]
    if not boxes:
        raise Img2ProgError("program draws nothing")
    lo = tuple(min(b[0][i] for b in boxes) for i in range(3))
    hi = tuple(max(b[1][i] for b in boxes) for i in range(3))
    return lo, hi


FRAMES = ("centred", "floor")


def place(program: Program, frame: str) -> tuple[Program, tuple[int, int, int]]:
    """Move a program into ``frame``; returns it and the shift applied.

    * ``"centred"``: the bounding box is centred on the grid on all three axes (an
      extent of ``e`` voxels starts at ``16 - e // 2``), as the reference's templates
      and its ShapeNet voxelisation (bounding-box centred) do; in a1, within half a
      voxel where a tilted back's rounding leaves no exactly centred step (rare).
    * ``"floor"``: centred in a1 and a2, lowest voxel on layer a0 = 0.
    """
    if frame not in FRAMES:
        raise Img2ProgError(f"unknown frame {frame!r}: expected one of {', '.join(FRAMES)}")
    lo, hi = bbox(program)
    d = [O - (hi[i] - lo[i]) // 2 - lo[i] for i in range(3)]
    if frame == "floor":
        d[0] = -lo[0]
    moved = shift(program, d)
    # A tilted back's layer k starts at rint(g / t * k + s1), an exact half rounding to the
    # even start, so an odd a1 step can move its shifted layers by one more or one less:
    # then the a1 step is the one of d1 - 1, d1, d1 + 1 whose drawing is centred (or
    # within half a voxel of it).
    lo, hi = bbox(moved)
    if lo[1] != O - (hi[1] - lo[1]) // 2:
        best = None
        for d1 in (d[1], d[1] - 1, d[1] + 1):
            p = shift(program, (d[0], d1, d[2]))
            lo, hi = bbox(p)
            key = (lo[1] != O - (hi[1] - lo[1]) // 2, abs(lo[1] + hi[1] - 2 * O) > 1, abs(d1 - d[1]))
            if best is None or key < best[0]:
                best = key, p, d1
        moved, d[1] = best[1], best[2]
    return moved, tuple(d)
