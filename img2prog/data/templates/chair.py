"""Chair templates: the reference's four, with its parameter ranges.

Frame (before :func:`img2prog.data.sampling.sample_program` moves the program into
the chosen frame, see ``table.py``): floor at a0 offset 0, seat centred on
a1 = a2 = 0, **the back at the +a1 edge of the seat, tilting toward +a1**, the front
toward -a1, width along a2.  Seat plus back are 22-26 voxels tall.

Seats: rectangle (half-width r along a2, half-depth r - U{1, 2} along a1), square or
circle (radius r).  Legs, arms and backs use the seat's leg rectangle: the seat itself,
or the inscribed square ``round(r / sqrt 2)`` of a circle.  Leg sections (a1 x a2)
are 1x1 (p 0.4), 1x2 (0.25), 2x1 (0.2), 2x2 (0.15); legs are inset by 0 (p 0.5) or
by 0-1 (a1) and 0-2 (a2) voxels.

Templates (uniform weights, 0.25 each):

1. ``general``: seat (rectangle / square / circle, r 6-11, thickness 1-3 with p 0.8
   else 3-4, seat top 8-13 above the floor), one of 7 leg types (uniform):
   ``four`` legs; ``cylinder`` post (r 1-3) or ``square`` post (r 2-3), each with no
   base, a circle or square base (thickness 1-2, radius post + 2 .. seat - 2), or a star
   of 3-6 Leg Lines in one Rotation loop (spoke length 7-11, hub 0-2 above the feet),
   uniform; ``two_legs_bars`` (2 front legs + 2 floor runners + a floor bar at the
   back: a cantilever/sled frame); ``four_runners`` (4 legs + 2 runners along a1,
   0-3 above the floor); ``front_panel`` (a vertical board at the front + a square
   base); ``side_panels`` (2 sideboards, thickness 1-2 with p 0.75 else 3).
   Back (uniform): ``tilted`` (full seat width, tilt 0-4, thickness 1-3, 2-3 when
   tilted) or ``support`` (a back support 3-4 tall, 1-2 thick, 2-50% of the seat
   width, under a tilted back 70-100% of the seat width, x1.3 on circle seats).
   Arms (weights 2:1:1:2:2 of 8, i.e. none p 0.25): ``none``, ``panels`` (2
   sideboards), ``four_beams`` (4 chair beams + 2 bars), ``two_beams`` (2 front beams
   + 2 bars), ``bars`` (2 bars reaching forward from the back); 3-6 above the seat,
   70-100% of the seat depth, aligned with the back's sides; the bars run back to the
   tilted back at their height.
2. ``swivel``: seat (r 6-10), cylinder post (r 1-2, p 0.8) or square post (r 2), star
   base of 3-6 spokes (5 most often, length 7-10), back as in 1, arms none (0.4),
   ``two_beams`` (0.35) or ``panels`` (0.25).
3. ``straight``: rectangle or square seat (r 6-11), 4 legs, a full-width back (tilt
   0-4) on the seat, or (p 0.5) an upright back between rear legs that run up to the
   top (posts); bars 2-4 voxels above the floor: 2 side bars, side bars + a front bar,
   or a 4-bar frame.
4. ``club``: thick seat (2-5, rectangle or square, r 7-11, seat top 8-12), a large
   square or cylinder support (the seat's size minus 0-2) on a square or circle base,
   a thick back (2-4, tilt 0-2), 2 thick arm panels (2-4 wide, 4-8 above the seat,
   from the floor or from under the seat).

Vague points settled here: seat depth vs width, the inset, the base radii, the
spoke lengths, the straight chair's posts variant, the club chair's arm panels.
"""
from __future__ import annotations

from img2prog.data.templates import _parts as X
from img2prog.data.templates.table import corners

_SECTIONS = [(1, 1), (1, 2), (2, 1), (2, 2)]
_SECTION_P = [0.4, 0.25, 0.2, 0.15]
LEG_TYPES = ("four", "cylinder", "square", "two_legs_bars", "four_runners", "front_panel", "side_panels")
ARM_TYPES = ("none", "panels", "four_beams", "two_beams", "bars")
ARM_P = (2, 1, 1, 2, 2)


def _seat(rng, lo, hi, kinds=("rectangle", "square", "circle")):
    """(kind, r1, r2, e1, e2): half-sizes along a1 / a2 and of the leg rectangle."""
    kind = X.pick(rng, list(kinds))
    r = X.ri(rng, lo, hi)
    r1, r2 = (r - X.ri(rng, 1, 2), r) if kind == "rectangle" else (r, r)
    e1, e2 = corners(kind, r1, r2)
    return kind, r1, r2, e1, e2


def _spacing(rng, e1, e2, w, l):
    sh1 = sh2 = 0
    if X.chance(rng, 0.5):
        sh1, sh2 = X.ri(rng, 0, 1), X.ri(rng, 0, 2)
    return max(e1 - sh1 - w, 1), max(e2 - sh2 - l, 1)


def _star(rng, lo=7, hi=11, counts=(3, 3, 4, 4, 5, 6)):
    """A star base on the floor: (loop, hub height)."""
    n = X.pick(rng, list(counts))
    radius = X.ri(rng, lo, hi)
    angle = X.pick(rng, [90, 135, 45, 0])
    return X.floor_star(n, X.ri(rng, 0, 2), radius, angle)


def _post_with_base(rng, post, lh, seat_r):
    r = X.ri(rng, 1, 3) if post == "cylinder" else X.ri(rng, 2, 3)
    base_kind = X.pick(rng, ["none", "circle", "square", "star"])
    if base_kind == "none":
        return [X.support(post, 0, 0, 0, lh, r)], base_kind
    if base_kind == "star":
        spokes, hub = _star(rng, 7, max(7, min(11, seat_r)))
        return [X.support(post, hub, 0, 0, lh - hub, r), spokes], base_kind
    bt = 1 if X.chance(rng, 0.75) else 2
    br = X.ri(rng, r + 2, max(r + 3, seat_r - 2))
    return [X.base(base_kind, 0, 0, 0, bt, br), X.support(post, bt, 0, 0, lh - bt, r)], base_kind


def _legs(rng, leg_type, lh, kind, r1, r2, e1, e2):
    """Statements under the seat (whose underside is at ``lh``)."""
    w, l = X.pick(rng, _SECTIONS, _SECTION_P)
    s1, s2 = _spacing(rng, e1, e2, w, l)
    info = {}
    if leg_type == "four":
        out = [X.legs4(0, s1, s2, lh, w, l)]
    elif leg_type in ("cylinder", "square"):
        out, info["base"] = _post_with_base(rng, leg_type, lh, min(r1, r2))
    elif leg_type == "two_legs_bars":
        bt = X.ri(rng, 1, 2)
        out = [X.tr(2, (0, 0, 2 * s2 + l), X.leg(0, -s1 - w, -s2 - l, lh, w, l)),
               X.tr(2, (0, 0, 2 * s2 + l), X.bar(0, -s1 - w, -s2 - l, bt, 2 * (s1 + w), l)),
               X.bar(0, s1, -s2 - l, bt, w, 2 * (s2 + l))]
    elif leg_type == "four_runners":
        rh = X.ri(rng, 0, 3)
        out = [X.legs4(0, s1, s2, lh, w, l),
               X.tr(2, (0, 0, 2 * s2 + l), X.bar(rh, -s1 - w, -s2 - l, X.ri(rng, 1, 2), 2 * (s1 + w), l))]
    elif leg_type == "front_panel":
        out = [X.board(0, -e1, -e2, lh, X.ri(rng, 1, 2), 2 * e2),
               X.base("square", 0, 0, 0, X.ri(rng, 1, 2), min(e1, e2))]
    else:  # side_panels
        pw = X.ri(rng, 1, 2) if X.chance(rng, 0.75) else 3
        out = [X.tr(2, (0, 0, 2 * e2 - pw), X.sideboard(0, 0, -e2, lh, e1, pw))]
    return out, info


def _back(rng, style, seat_top, back_h, kind, r2, e1, e2):
    """The back on the seat's +a1 edge.  Returns (statements, geometry) where geometry
    holds the back's a1 start ``s1``, half-width ``w``, ``tilt``, its base height
    ``h`` and height ``t``."""
    tilt = X.ri(rng, 0, 4)
    bt = X.ri(rng, 1, 3) if tilt == 0 else X.ri(rng, 2, 3)
    s1 = e1 - bt + X.ri(rng, 0, 1)
    if style == "tilted":
        geo = {"s1": s1, "w": e2, "tilt": tilt, "h": seat_top, "t": back_h}
        return [X.back(seat_top, s1, -e2, back_h, bt, 2 * e2, tilt)], geo
    sh = X.ri(rng, 3, 4)
    st = min(X.ri(rng, 1, 2), bt)
    sw = max(1, int(e2 * 0.5 * rng.random()))
    w = int(e2 * (0.7 + 0.3 * rng.random()))
    if kind == "circle":
        w = min(int(w * 1.3), r2 - 1)
    w = max(w, 3)
    geo = {"s1": s1, "w": w, "tilt": tilt, "h": seat_top + sh, "t": back_h - sh, "support_h": sh}
    return [X.back_support(seat_top, s1 + bt - st, -sw, sh, st, 2 * sw),
            X.back(seat_top + sh, s1, -w, back_h - sh, bt, 2 * w, tilt)], geo


def _arms(rng, style, seat_top, e1, e2, geo):
    if style == "none":
        return []
    aw = X.pick(rng, [1, 2], [0.6, 0.4])
    bar_t = X.ri(rng, 1, 2)
    arm_h = X.ri(rng, 3, 6)
    arm_h = max(arm_h, geo.get("support_h", 0) + bar_t)
    ao = max(min(geo["w"], e2) - X.ri(rng, 0, 1), aw + 2)
    bs1 = geo["s1"]
    alen = max(4, int(round(2 * e1 * (0.7 + 0.3 * rng.random()))))
    front = max(bs1 - alen, -e1 - 1)
    alen = bs1 - front
    du = 2 * ao - aw
    if style == "panels":
        L = max(alen // 2, 2)
        return [X.tr(2, (0, 0, du), X.sideboard(seat_top, bs1 - L, -ao, arm_h, L, aw))]
    # the bars run back to where the tilted back is at the bars' height
    k = seat_top + arm_h - bar_t - geo["h"]
    # (layer k of the back starts at rint(tilt / t * k + s1), an exact half rounding to the
    # even start; placing the chair may move s1 by an odd step, so the bars reach the
    # farther of the two starts, floor(tilt * k / t + 1/2), and never stop short of it)
    reach = (2 * geo["tilt"] * max(k, 0) + geo["t"]) // (2 * geo["t"]) if geo["t"] else 0
    bars = X.tr(2, (0, 0, du), X.bar(seat_top + arm_h - bar_t, front, -ao, bar_t, alen + reach, aw))
    bw = X.ri(rng, 1, 2)
    if style == "four_beams":
        beams = X.grid(2, (0, alen - bw, 0), 2, (0, 0, du), X.beam(seat_top, front, -ao, arm_h - bar_t, bw, aw))
        return [beams, bars]
    if style == "two_beams":
        return [X.tr(2, (0, 0, du), X.beam(seat_top, front, -ao, arm_h - bar_t, bw, aw)), bars]
    return [bars]


def _seat_thickness(rng):
    return X.ri(rng, 1, 3) if X.chance(rng, 0.8) else X.ri(rng, 3, 4)


def general(rng):
    height = X.ri(rng, 22, 26)
    ts = _seat_thickness(rng)
    seat_top = X.ri(rng, 8, 13)
    lh = seat_top - ts
    kind, r1, r2, e1, e2 = _seat(rng, 6, 11)
    leg_type = X.pick(rng, list(LEG_TYPES))
    legs, info = _legs(rng, leg_type, lh, kind, r1, r2, e1, e2)
    style = X.pick(rng, ["tilted", "support"])
    backs, geo = _back(rng, style, seat_top, height - seat_top, kind, r2, e1, e2)
    arm_style = X.pick(rng, list(ARM_TYPES), ARM_P)
    arms = _arms(rng, arm_style, seat_top, e1, e2, geo)
    prog = (X.top(kind, lh, 0, 0, ts, r1, r2), *legs, *backs, *arms)
    return prog, {"seat": kind, "legs": leg_type, "back": style, "arms": arm_style, **info}


def swivel(rng):
    height = X.ri(rng, 22, 26)
    ts = X.ri(rng, 1, 3)
    seat_top = X.ri(rng, 9, 13)
    lh = seat_top - ts
    kind, r1, r2, e1, e2 = _seat(rng, 6, 10)
    spokes, hub = _star(rng, 7, 10, (3, 4, 5, 5, 5, 6))
    post = "cylinder" if X.chance(rng, 0.8) else "square"
    pr = X.ri(rng, 1, 2) if post == "cylinder" else 2
    legs = [X.support(post, hub, 0, 0, lh - hub, pr), spokes]
    style = X.pick(rng, ["tilted", "support"])
    backs, geo = _back(rng, style, seat_top, height - seat_top, kind, r2, e1, e2)
    arm_style = X.pick(rng, ["none", "two_beams", "panels"], [0.4, 0.35, 0.25])
    arms = _arms(rng, arm_style, seat_top, e1, e2, geo)
    prog = (X.top(kind, lh, 0, 0, ts, r1, r2), *legs, *backs, *arms)
    return prog, {"seat": kind, "post": post, "back": style, "arms": arm_style}


def straight(rng):
    height = X.ri(rng, 22, 26)
    ts = X.ri(rng, 1, 2) if X.chance(rng, 0.8) else 3
    seat_top = X.ri(rng, 9, 13)
    lh = seat_top - ts
    kind, r1, r2, e1, e2 = _seat(rng, 6, 11, ("rectangle", "square"))
    w, l = X.pick(rng, _SECTIONS, _SECTION_P)
    s1, s2 = _spacing(rng, e1, e2, w, l)
    du = 2 * s2 + l
    prog = [X.top(kind, lh, 0, 0, ts, r1, r2)]
    posts = X.chance(rng, 0.5)
    if posts:
        bt = min(w, X.ri(rng, 1, 2))
        gap = X.ri(rng, 0, 4)
        top_gap = X.ri(rng, 0, 1)
        prog += [X.tr(2, (0, 0, du), X.leg(0, -s1 - w, -s2 - l, lh, w, l)),
                 X.tr(2, (0, 0, du), X.leg(0, s1, -s2 - l, height, w, l)),
                 X.back(seat_top + gap, s1 + w - bt, -s2, height - seat_top - gap - top_gap, bt, 2 * s2, 0)]
    else:
        tilt = X.ri(rng, 0, 4)
        bt = X.ri(rng, 1, 3) if tilt == 0 else X.ri(rng, 2, 3)
        prog += [X.legs4(0, s1, s2, lh, w, l),
                 X.back(seat_top, e1 - bt + X.ri(rng, 0, 1), -e2, height - seat_top, bt, 2 * e2, tilt)]
    hb = X.ri(rng, 2, 4)
    bars = X.pick(rng, ["sides", "sides_front", "frame"])
    prog.append(X.tr(2, (0, 0, du), X.bar(hb, -s1 - w, -s2 - l, 1, 2 * (s1 + w), l)))
    if bars == "sides_front":
        prog.append(X.bar(hb, -s1 - w, -s2 - l, 1, w, 2 * (s2 + l)))
    elif bars == "frame":
        prog.append(X.tr(2, (0, 2 * s1 + w, 0), X.bar(hb, -s1 - w, -s2 - l, 1, w, 2 * (s2 + l))))
    return tuple(prog), {"seat": kind, "posts": posts, "bars": bars}


def club(rng):
    height = X.ri(rng, 22, 26)
    ts = X.ri(rng, 2, 5)
    seat_top = X.ri(rng, 8, 12)
    lh = seat_top - ts
    kind, r1, r2, e1, e2 = _seat(rng, 7, 11, ("rectangle", "square"))
    sup = X.pick(rng, ["square", "cylinder"])
    sr = min(e1, e2) - X.ri(rng, 0, 2)
    base_kind = X.pick(rng, ["square", "circle"])
    bt = X.ri(rng, 1, 2)
    br = min(sr + X.ri(rng, 0, 2), min(r1, r2))
    bk = X.ri(rng, 2, 4)
    tilt = X.ri(rng, 0, 2)
    aw = X.ri(rng, 2, 4)
    arm_top = seat_top + X.ri(rng, 4, 8)
    from_floor = X.chance(rng, 0.5)
    h0 = 0 if from_floor else lh
    L = e1 - X.ri(rng, 0, 1)
    prog = (X.top(kind, lh, 0, 0, ts, r1, r2),
            X.support(sup, bt, 0, 0, lh - bt, sr),
            X.base(base_kind, 0, 0, 0, bt, br),
            X.back(seat_top, e1 - bk, -e2, height - seat_top, bk, 2 * e2, tilt),
            X.tr(2, (0, 0, 2 * e2 - aw), X.sideboard(h0, e1 - L, -e2, arm_top - h0, L, aw)))
    return prog, {"seat": kind, "support": sup, "base": base_kind, "arms_from_floor": from_floor}


TEMPLATES = (
    ("general", general, 1.0),
    ("swivel", swivel, 1.0),
    ("straight", straight, 1.0),
    ("club", club, 1.0),
)
"""(name, builder, weight): ``builder(rng) -> (program, variant dict)`` in the build frame."""

__all__ = ["TEMPLATES", "LEG_TYPES", "ARM_TYPES"]
