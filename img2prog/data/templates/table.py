"""Table templates: the reference's ten, with its parameter ranges.

Frame.  Every template is built with the floor at a0 offset 0, the top centred on
a1 = a2 = 0, the long side of a rectangle top along a2 (``r1 < r2``), and the front
(for a desk, the side one sits at) toward -a1.  :func:`img2prog.data.sampling.sample_program`
then moves the whole program into the chosen frame (default ``"centred"``: the exact
voxel bounding box centred on the 32^3 grid on all three axes, which is what the
reference's generators do (legs start at ``-total_height / 2``) and what the real-data
voxelisation does; ``"floor"``: lowest voxel on layer a0 = 0, centred in a1 and a2).
Tables are at most 24 voxels wide and 24 tall, so they always fit.

Shared parameters (the reference's):

* top thickness ``t``: U{1, 2} with p 0.8, else 3;
* leg height ``2 * U{4..12} - t`` (so legs + top = 8..24 voxels);
* top shape: rectangle (p 0.5), square (0.25), circle (0.25);
  rectangle half-sizes ``r1`` U{4..12}, ``r2`` U{10..12}, sorted, ``r1 < r2``
  (equal draws give ``r1 - 1``); square / circle ``r``: U{11, 12} p 0.75, U{9, 10}
  p 0.2, 8 p 0.05;
* leg cross-section (a1 x a2) from {1, 2, 3}^2, mostly 2x2 (weights in ``_SECTIONS``);
  legs sit at the corners of the top (of the inscribed square of a circle,
  ``round(r / sqrt 2)``), inset by 0 (p 0.5) or 0-1 voxel in a1 and 0-2 in a2.

Legs run from the floor to the underside of the top (the reference runs them through
the top; the voxels are the same).

Templates (uniform weights, 0.1 each):

1. ``four_legs``: top + 4 legs (one ``[T, T, P]`` block).
2. ``pedestal``: top + central support (cylinder r 1-3 or square r 3) + base: circle
   or square slab (thickness 1-2, radius support + 3 .. top - 1) or a 4-arm cross
   (``For(4, Rotation, k=1)`` over one Base Line, arm length 6-10).
3. ``shelf``: 4 legs + a middle shelf (Layer, thickness 1, spanning the legs' outer
   faces, at 25-60% of the leg height).
4. ``thick_support``: top + one thick support (cylinder r 5-6 or square r 4-5).
5. ``sideboards``: rectangle top + 2 sideboards (panel legs at the a2 ends,
   thickness 1-3, inset 0-1), optional middle layer (p 0.5).
6. ``floor_bars``: 4 legs + 2 floor bars (thickness 1-2) joining them along a1 or a2.
7. ``bars``: 4 legs + 3 bars (H stretcher: two along a1, one across along a2) or a
   4-bar frame (an apron right under the top, p 0.5, or low stretchers); bars 1-2
   thick, at 2 .. leg_h / 2 when low.
8. ``trestle``: rectangle top + 2 legs centred in a1 at the a2 ends (section 2 x
   1-3) standing on 2 foot bars along a1, optional stretcher along a2 (p 0.5).
9. ``desk``: rectangle top (depth r1 >= 6; legs + top 2 * U{6..9}, not taller than
   wide) + 2 sideboards, optional modesty board at
   the back (+a1, p 0.6, covering the upper 50-70% of the legs), lockers (drawer
   units, 4-7 wide on one side or 3-5 on both, leaving at least 8 voxels of knee
   space), standing on the floor or hanging under the top (height 3-5).
10. ``star_pedestal``: like 2 with a base of 3-6 Leg Lines (radius 1) in one
    ``For(n, Rotation)``, spoke length 7-10, hub 0-2 voxels above the feet.

Vague points settled here: the cross-arm and spoke lengths, the base radii, the shelf
height range, the desk's board and locker sizes, the trestle's foot bars.
"""
from __future__ import annotations

import math

from img2prog.data.templates import _parts as X

_SECTIONS = [(2, 2), (1, 1), (1, 2), (2, 1), (3, 3), (2, 3), (3, 2), (1, 3), (3, 1)]
_SECTION_P = [0.40, 0.14, 0.12, 0.12, 0.10, 0.04, 0.04, 0.02, 0.02]


# ------------------------------------------------------------------ shared draws
def top_thickness(rng) -> int:
    return X.ri(rng, 1, 2) if X.chance(rng, 0.8) else 3


def leg_height(rng, t: int) -> int:
    return 2 * X.ri(rng, 4, 12) - t


def round_radius(rng) -> int:
    q = rng.random()
    if q < 0.75:
        return X.ri(rng, 11, 12)
    if q < 0.95:
        return X.ri(rng, 9, 10)
    return 8


def rect_radii(rng) -> tuple[int, int]:
    a, b = sorted((X.ri(rng, 4, 12), X.ri(rng, 10, 12)))
    return (a - 1, b) if a == b else (a, b)


def top_shape(rng, kinds=("rectangle", "square", "circle"), p=(0.5, 0.25, 0.25)):
    """(kind, r1, r2): half-sizes along a1 and a2 (r1 = r2 = r for square/circle)."""
    kind = X.pick(rng, list(kinds), p)
    if kind == "rectangle":
        r1, r2 = rect_radii(rng)
    else:
        r1 = r2 = round_radius(rng)
    return kind, r1, r2


def corners(kind: str, r1: int, r2: int) -> tuple[int, int]:
    """Half-sizes of the rectangle the legs stand in (the inscribed square of a circle)."""
    if kind == "circle":
        s = int(round(r1 / math.sqrt(2)))
        return s, s
    return r1, r2


def section(rng) -> tuple[int, int]:
    return X.pick(rng, _SECTIONS, _SECTION_P)


def leg_spacing(rng, e1: int, e2: int, w: int, l: int) -> tuple[int, int]:
    """(s1, s2) for legs of section (w, l) under a top whose leg rectangle has half-sizes
    (e1, e2): legs at a1 [-s1-w, -s1), [s1, s1+w) (same in a2 with l)."""
    sh1 = sh2 = 0
    if X.chance(rng, 0.5):
        sh1, sh2 = X.ri(rng, 0, 1), X.ri(rng, 0, 2)
    s1 = max(e1 - sh1 - w, 1)
    s2 = max(e2 - sh2 - l, 1)
    return s1, s2


def _common(rng, kinds=("rectangle", "square", "circle"), p=(0.5, 0.25, 0.25)):
    t = top_thickness(rng)
    h = leg_height(rng, t)
    kind, r1, r2 = top_shape(rng, kinds, p)
    return t, h, kind, r1, r2


def _legs(rng, kind, r1, r2, h):
    w, l = section(rng)
    e1, e2 = corners(kind, r1, r2)
    s1, s2 = leg_spacing(rng, e1, e2, w, l)
    return X.legs4(0, s1, s2, h, w, l), (s1, s2, w, l)


# ------------------------------------------------------------------ templates
def four_legs(rng):
    t, h, kind, r1, r2 = _common(rng)
    legs, _ = _legs(rng, kind, r1, r2, h)
    return (X.top(kind, h, 0, 0, t, r1, r2), legs), {"top": kind}


def _base(rng, base_kind, sup_r, top_r, h0=0):
    """A base slab or cross under a central support; returns (statements, thickness)."""
    bt = X.ri(rng, 1, 2)
    if base_kind == "cross":
        length = X.ri(rng, 6, min(10, top_r))
        return [X.rot(4, 1, X.arm(h0, 0, 0, bt, length, 0))], bt
    br = X.ri(rng, sup_r + 3, max(sup_r + 3, top_r - 1))
    return [X.base(base_kind, h0, 0, 0, bt, br)], bt


def pedestal(rng):
    t, h, kind, r1, r2 = _common(rng)
    sup = X.pick(rng, ["cylinder", "square"])
    sup_r = X.ri(rng, 1, 3) if sup == "cylinder" else 3
    base_kind = X.pick(rng, ["circle", "cross", "square"])
    stmts, bt = _base(rng, base_kind, sup_r, min(r1, r2))
    prog = (X.top(kind, h, 0, 0, t, r1, r2), X.support(sup, bt, 0, 0, h - bt, sup_r), *stmts)
    return prog, {"top": kind, "support": sup, "base": base_kind}


def shelf(rng):
    t, h, kind, r1, r2 = _common(rng)
    legs, (s1, s2, w, l) = _legs(rng, kind, r1, r2, h)
    hs = X.ri(rng, max(1, h // 4), max(1, (3 * h) // 5))
    hs = min(hs, h - 3)
    prog = (X.top(kind, h, 0, 0, t, r1, r2), legs, X.layer(hs, 0, 0, 1, s1 + w, s2 + l))
    return prog, {"top": kind}


def thick_support(rng):
    t, h, kind, r1, r2 = _common(rng)
    sup = X.pick(rng, ["cylinder", "square"])
    sup_r = X.ri(rng, 5, 6) if sup == "cylinder" else X.ri(rng, 4, 5)
    sup_r = min(sup_r, min(r1, r2) - 1)
    return (X.top(kind, h, 0, 0, t, r1, r2), X.support(sup, 0, 0, 0, h, sup_r)), {"top": kind, "support": sup}


def _sideboards(rng, h, r1, r2):
    """Two panel legs at the a2 ends: returns (loop, depth half-size, a2 inner half-span, thickness)."""
    bw = X.pick(rng, [1, 2, 3], [0.4, 0.4, 0.2])
    e2 = r2 - X.ri(rng, 0, 1)
    d1 = r1 - X.ri(rng, 0, 1)
    loop = X.tr(2, (0, 0, 2 * e2 - bw), X.sideboard(0, 0, -e2, h, d1, bw))
    return loop, d1, e2 - bw, bw


def sideboards(rng):
    t, h, kind, r1, r2 = _common(rng, ("rectangle",), (1.0,))
    boards, d1, inner, _ = _sideboards(rng, h, r1, r2)
    prog = [X.top(kind, h, 0, 0, t, r1, r2), boards]
    mid = X.chance(rng, 0.5)
    if mid:
        hs = min(X.ri(rng, max(1, h // 4), max(1, h // 2)), h - 3)
        prog.append(X.layer(hs, 0, 0, 1, d1, inner))
    return tuple(prog), {"top": kind, "layer": mid}


def floor_bars(rng):
    t, h, kind, r1, r2 = _common(rng)
    legs, (s1, s2, w, l) = _legs(rng, kind, r1, r2, h)
    bt = X.ri(rng, 1, 2)
    along = X.pick(rng, ["a1", "a2"])
    if along == "a1":
        bars = X.tr(2, (0, 0, 2 * s2 + l), X.bar(0, -s1 - w, -s2 - l, bt, 2 * (s1 + w), l))
    else:
        bars = X.tr(2, (0, 2 * s1 + w, 0), X.bar(0, -s1 - w, -s2 - l, bt, w, 2 * (s2 + l)))
    return (X.top(kind, h, 0, 0, t, r1, r2), legs, bars), {"top": kind, "bars": along}


def bars(rng):
    t, h, kind, r1, r2 = _common(rng)
    legs, (s1, s2, w, l) = _legs(rng, kind, r1, r2, h)
    bt = X.ri(rng, 1, 2)
    style = X.pick(rng, ["three", "frame"])
    apron = style == "frame" and X.chance(rng, 0.5)
    hb = h - bt if apron else X.ri(rng, 2, max(2, h // 2))
    side = X.tr(2, (0, 0, 2 * s2 + l), X.bar(hb, -s1 - w, -s2 - l, bt, 2 * (s1 + w), l))
    if style == "three":
        cross = X.bar(hb, -1, -s2, bt, 2, 2 * s2)
    else:
        cross = X.tr(2, (0, 2 * s1 + w, 0), X.bar(hb, -s1 - w, -s2 - l, bt, w, 2 * (s2 + l)))
    prog = (X.top(kind, h, 0, 0, t, r1, r2), legs, side, cross)
    return prog, {"top": kind, "bars": "apron" if apron else style}


def trestle(rng):
    t, h, kind, r1, r2 = _common(rng, ("rectangle",), (1.0,))
    l = X.ri(rng, 1, 3)
    ft = X.ri(rng, 1, 2)
    s2 = r2 - X.ri(rng, 1, 3) - l
    fl = r1 - X.ri(rng, 0, 1)
    legs = X.tr(2, (0, 0, 2 * s2 + l), X.leg(ft, -1, -s2 - l, h - ft, 2, l))
    feet = X.tr(2, (0, 0, 2 * s2 + l), X.bar(0, -fl, -s2 - l, ft, 2 * fl, l))
    prog = [X.top(kind, h, 0, 0, t, r1, r2), legs, feet]
    stretch = X.chance(rng, 0.5)
    if stretch:
        prog.append(X.bar(X.ri(rng, ft + 2, max(ft + 2, h - 3)), -1, -s2, X.ri(rng, 1, 2), 2, 2 * s2))
    return tuple(prog), {"top": kind, "stretcher": stretch}


def desk(rng):
    t = top_thickness(rng)
    h = 2 * X.ri(rng, 6, 9) - t  # a desk is 12-18 tall, lower than it is wide
    r2 = X.ri(rng, 10, 12)
    r1 = X.ri(rng, 6, r2 - 1)
    boards, d1, inner, bw = _sideboards(rng, h, r1, r2)
    prog = [X.top("rectangle", h, 0, 0, t, r1, r2), boards]
    has_board = X.chance(rng, 0.6)
    bt = 0
    if has_board:
        bt = 1
        hb0 = X.ri(rng, (3 * h) // 10, h // 2)
        prog.append(X.board(hb0, d1 - 1 - X.ri(rng, 0, 1), -inner, h - hb0, 1, 2 * inner))
    sides = X.pick(rng, ["one", "both"])
    # leave a knee space of at least 8 voxels between the lockers
    lw = X.ri(rng, 3, min(5, inner - 4)) if sides == "both" else X.ri(rng, 4, min(7, 2 * inner - 8))
    hanging = X.chance(rng, 0.5)
    lh = X.ri(rng, 3, 5) if hanging else h
    depth = 2 * d1 - bt - 1
    if sides == "both":
        prog.append(X.tr(2, (0, 0, 2 * inner - lw), X.locker(h - lh, -d1, -inner, lh, depth, lw)))
    else:
        s2 = -inner if X.chance(rng, 0.5) else inner - lw
        prog.append(X.locker(h - lh, -d1, s2, lh, depth, lw))
    return tuple(prog), {"board": has_board, "lockers": sides, "hanging": hanging}


def star_pedestal(rng):
    t, h, kind, r1, r2 = _common(rng)
    sup = X.pick(rng, ["cylinder", "square"], [0.7, 0.3])
    sup_r = X.ri(rng, 1, 3) if sup == "cylinder" else X.ri(rng, 2, 3)
    n = X.pick(rng, [3, 4, 4, 5, 5, 6])
    radius = X.ri(rng, 7, min(10, min(r1, r2)))
    angle = X.pick(rng, [90, 135, 45, 0])
    spokes, hub = X.floor_star(n, X.ri(rng, 0, 2), radius, angle)
    prog = (X.top(kind, h, 0, 0, t, r1, r2), X.support(sup, hub, 0, 0, h - hub, sup_r), spokes)
    return prog, {"top": kind, "support": sup, "spokes": n}


TEMPLATES = (
    ("four_legs", four_legs, 1.0),
    ("pedestal", pedestal, 1.0),
    ("shelf", shelf, 1.0),
    ("thick_support", thick_support, 1.0),
    ("sideboards", sideboards, 1.0),
    ("floor_bars", floor_bars, 1.0),
    ("bars", bars, 1.0),
    ("trestle", trestle, 1.0),
    ("desk", desk, 1.0),
    ("star_pedestal", star_pedestal, 1.0),
)
"""(name, builder, weight): ``builder(rng) -> (program, variant dict)`` in the build frame."""

__all__ = ["TEMPLATES"]
