"""Templates for bed, bench, sofa and cabinet (our own; the reference had none).

Conventions (the build frame of ``table.py``, before the sampler centres the shape):
floor at a0 offset 0, the shape centred near a1 = a2 = 0, and the side one leans
against or faces away from toward **+a1**, as a chair's back:

* bed: length along a1, **headboard at +a1**, footboard at -a1, width along a2;
* bench, sofa: length along a2, the back (if any) at +a1, the sitter faces -a1;
* cabinet: width along a2, back board at +a1, **doors / drawer fronts at -a1**.

Each template is built only from the DSL's statements; the part names carry their
usual roles: mattress = Top Rectangle, bed frame / sofa base / shelf / cabinet
bottom = Layer Rectangle, headboard = Back (or Vertical board), footboard and
doors = Vertical board, side rails and cabinet walls = Sideboard, drawers = Locker,
guard rails and stretchers = Horizontal bar.  Within a category templates have
uniform weights.

bed (4): ``platform`` (frame slab on the floor, mattress, headboard, optional low
footboard); ``legged`` (4 short legs, frame, mattress, headboard as a Back or a
Vertical board, optional footboard); ``bunk`` (4 corner posts, two frame + mattress
levels in translation loops, guard rails on the upper bunk, on both sides or one);
``box`` (side rails as sideboards, headboard, footboard, mattress).
Sizes: half-length 10-13, half-width 6-11 (narrower than long), mattress top 4-10,
headboard 11-20 tall.

bench (3): ``legged`` (seat + 4 legs, optional stretchers along a2 or a shelf);
``panel`` (seat + 2 end sideboards, optional shelf); ``backed`` (a park bench:
seat on 4 legs or 2 end panels, a tilted back 6-10 tall at +a1, optional arm
panels at both ends).  Seat half-depth 3-7, half-length 10-13, seat top 7-11.

sofa (3): ``standard`` (base block on the floor or on short legs, seat cushion,
tilted back 2-4 thick, 2 arm panels 2-4 wide), ``armless`` (short legs, base,
cushion, back), ``sectional`` (``standard`` plus a chaise block toward -a1 on one
side).  Half-length 10-14 (armless 8-12), half-depth 6-9 (sectional 6-8), seat top
6-9, back top 13-19.

cabinet (4): a box of 2 sideboards, a top, a bottom layer and a back board,
standing on the floor or on 4 legs (p 0.3, 1-4 tall); ``bookshelf`` (1-5 shelves,
one Translation loop, open front), ``drawers`` (a stack of 2-5 lockers, 1 or 2
columns, in a 1-D or 2-D loop), ``cupboard`` (1 or 2 doors, optional drawer row
above them), ``sideboard`` (a low wide unit: 2-4 lockers side by side).  Half-width
6-12 (sideboard 10-13), half-depth 4-8, height 10-28 (sideboard 8-14).
"""
from __future__ import annotations

from img2prog.data.templates import _parts as X


# ================================================================== bed
def _bed_size(rng):
    L = X.ri(rng, 10, 13)
    W = X.ri(rng, 6, min(11, L - 1))
    return L, W


def _headboard(rng, h0, L, W, top_h, as_board=False):
    t = X.ri(rng, 1, 2)
    if as_board:
        return X.board(h0, L, -W, top_h - h0, t, 2 * W)
    return X.back(h0, L, -W, top_h - h0, t, 2 * W, X.ri(rng, 0, 1))


def bed_platform(rng):
    L, W = _bed_size(rng)
    ft = X.ri(rng, 2, 4)
    mt = X.ri(rng, 2, 3)
    inset = X.ri(rng, 0, 1)
    prog = [X.layer(0, 0, 0, ft, L, W),
            X.top("rectangle", ft, 0, 0, mt, L - inset, W - inset),
            _headboard(rng, 0, L, W, ft + mt + X.ri(rng, 6, 11))]
    foot = X.chance(rng, 0.4)
    if foot:
        prog.append(X.board(0, -L - 1, -W, ft + mt + X.ri(rng, 0, 2), 1, 2 * W))
    return tuple(prog), {"footboard": foot}


def bed_legged(rng):
    L, W = _bed_size(rng)
    lh = X.ri(rng, 2, 5)
    w = X.ri(rng, 1, 2)
    ft = X.ri(rng, 1, 2)
    mt = X.ri(rng, 2, 3)
    as_board = X.chance(rng, 0.5)
    prog = [X.legs4(0, L - w, W - w, lh, w, w),
            X.layer(lh, 0, 0, ft, L, W),
            X.top("rectangle", lh + ft, 0, 0, mt, L, W - X.ri(rng, 0, 1)),
            _headboard(rng, 0, L, W, lh + ft + mt + X.ri(rng, 5, 10), as_board)]
    foot = X.chance(rng, 0.5)
    if foot:
        prog.append(X.board(0, -L - 1, -W, lh + ft + mt + X.ri(rng, 0, 3), 1, 2 * W))
    return tuple(prog), {"headboard": "board" if as_board else "back", "footboard": foot}


def bed_bunk(rng):
    L = X.ri(rng, 10, 12)
    W = X.ri(rng, 6, 9)
    pw = X.ri(rng, 1, 2)
    h1 = X.ri(rng, 1, 3)
    ft = X.ri(rng, 1, 2)
    mt = X.ri(rng, 1, 2)
    dh = X.ri(rng, 9, 11)
    rail_h = X.ri(rng, 3, 4)
    height = h1 + dh + ft + mt + rail_h + X.ri(rng, 0, 2)
    up = h1 + dh + ft + mt + rail_h - 1
    sides = X.pick(rng, ["both", "one"])
    rail = X.bar(up, -L + pw, -W, 1, 2 * (L - pw), 1)
    prog = [X.legs4(0, L - pw, W - pw, height, pw, pw),
            X.tr(2, (dh, 0, 0), X.layer(h1, 0, 0, ft, L, W)),
            X.tr(2, (dh, 0, 0), X.top("rectangle", h1 + ft, 0, 0, mt, L - pw, W)),
            X.tr(2, (0, 0, 2 * W - 1), rail) if sides == "both" else rail]
    return tuple(prog), {"rails": sides}


def bed_box(rng):
    L, W = _bed_size(rng)
    sw = X.ri(rng, 1, 2)
    rh = X.ri(rng, 4, 6)
    mt = X.ri(rng, 2, 3)
    prog = (X.tr(2, (0, 0, 2 * W - sw), X.sideboard(0, 0, -W, rh, L, sw)),
            X.layer(0, 0, 0, rh - 1, L, W - sw),
            X.top("rectangle", rh - 1, 0, 0, mt, L, W - sw),
            X.board(0, L, -W, rh + mt + X.ri(rng, 6, 10), X.ri(rng, 1, 2), 2 * W),
            X.board(0, -L - 1, -W, rh + X.ri(rng, 0, 3), 1, 2 * W))
    return prog, {}


# ================================================================== bench
def _bench_seat(rng):
    r1 = X.ri(rng, 3, 7)
    r2 = X.ri(rng, 10, 13)
    t = X.ri(rng, 1, 2)
    top = X.ri(rng, 7, 11)
    return r1, r2, t, top


def bench_legged(rng):
    r1, r2, t, top = _bench_seat(rng)
    lh = top - t
    w = X.ri(rng, 1, 2)
    l = X.ri(rng, 1, 3)
    s1 = max(r1 - w - X.ri(rng, 0, 1), 1)
    s2 = max(r2 - l - X.ri(rng, 0, 2), 1)
    prog = [X.top("rectangle", lh, 0, 0, t, r1, r2), X.legs4(0, s1, s2, lh, w, l)]
    extra = X.pick(rng, ["none", "stretchers", "shelf"])
    hb = X.ri(rng, 1, max(1, lh // 2))
    if extra == "stretchers":
        prog.append(X.tr(2, (0, 2 * s1 + w, 0), X.bar(hb, -s1 - w, -s2 - l, 1, w, 2 * (s2 + l))))
    elif extra == "shelf":
        prog.append(X.layer(hb, 0, 0, 1, s1 + w, s2 + l))
    return tuple(prog), {"extra": extra}


def _end_panels(rng, lh, r1, r2):
    pw = X.ri(rng, 1, 3)
    e2 = r2 - X.ri(rng, 0, 2)
    d1 = r1 - X.ri(rng, 0, 1)
    return X.tr(2, (0, 0, 2 * e2 - pw), X.sideboard(0, 0, -e2, lh, d1, pw)), d1, e2 - pw


def bench_panel(rng):
    r1, r2, t, top = _bench_seat(rng)
    lh = top - t
    panels, d1, inner = _end_panels(rng, lh, r1, r2)
    prog = [X.top("rectangle", lh, 0, 0, t, r1, r2), panels]
    shelf = X.chance(rng, 0.5)
    if shelf:
        prog.append(X.layer(X.ri(rng, 1, max(1, lh // 2)), 0, 0, 1, d1, inner))
    return tuple(prog), {"shelf": shelf}


def bench_backed(rng):
    r1, r2, t, top = _bench_seat(rng)
    r1 = max(r1, 4)
    lh = top - t
    prog = [X.top("rectangle", lh, 0, 0, t, r1, r2)]
    support = X.pick(rng, ["legs", "panels"])
    if support == "legs":
        w, l = X.ri(rng, 1, 2), X.ri(rng, 1, 2)
        prog.append(X.legs4(0, max(r1 - w, 1), max(r2 - l - X.ri(rng, 0, 2), 1), lh, w, l))
    else:
        prog.append(_end_panels(rng, lh, r1, r2)[0])
    bt = X.ri(rng, 1, 2)
    tilt = X.ri(rng, 0, 2)
    prog.append(X.back(top, r1 - bt, -r2, X.ri(rng, 6, 10), bt, 2 * r2, tilt))
    arms = X.chance(rng, 0.5)
    if arms:
        aw = X.ri(rng, 1, 2)
        L = r1 - X.ri(rng, 0, 1)
        prog.append(X.tr(2, (0, 0, 2 * r2 - aw), X.sideboard(top, r1 - L, -r2, X.ri(rng, 3, 5), L, aw)))
    return tuple(prog), {"support": support, "arms": arms}


# ================================================================== sofa
def _sofa(rng, W, D, arms=True, legs=None):
    """Base, cushion, back and optional arms; returns (statements, geometry)."""
    lh = 0
    if legs is None:
        legs = X.chance(rng, 0.5)
    out = []
    if legs:
        lh = X.ri(rng, 1, 3)
        lw = X.ri(rng, 1, 2)
        out.append(X.legs4(0, D - lw - 1, W - lw - 1, lh, lw, lw))
    seat_top = max(X.ri(rng, 6, 9), lh + 4)
    ct = X.ri(rng, 1, 2)
    bk = X.ri(rng, 2, 4)
    aw = X.ri(rng, 2, 4) if arms else 0
    tilt = X.ri(rng, 0, 2)
    back_top = X.ri(rng, 13, 19)
    half_c1 = (bk + 1) // 2
    out += [X.layer(lh, 0, 0, seat_top - ct - lh, D, W),
            X.top("rectangle", seat_top - ct, -half_c1, 0, ct, D - half_c1, W - aw),
            X.back(lh, D - bk, -W, back_top - lh, bk, 2 * W, tilt)]
    if arms:
        arm_top = seat_top + X.ri(rng, 3, 6)
        out.append(X.tr(2, (0, 0, 2 * W - aw), X.sideboard(lh, 0, -W, arm_top - lh, D, aw)))
    return out, {"lh": lh, "seat_top": seat_top, "aw": aw, "ct": ct}


def sofa_standard(rng):
    W, D = X.ri(rng, 10, 14), X.ri(rng, 6, 9)
    out, _ = _sofa(rng, W, D)
    return tuple(out), {}


def sofa_armless(rng):
    W, D = X.ri(rng, 8, 12), X.ri(rng, 6, 9)
    out, _ = _sofa(rng, W, D, arms=False, legs=True)
    return tuple(out), {}


def sofa_sectional(rng):
    W, D = X.ri(rng, 11, 14), X.ri(rng, 6, 8)
    out, g = _sofa(rng, W, D, legs=False)
    e = X.ri(rng, 3, 4)
    cw = X.ri(rng, 4, 6)
    side = X.pick(rng, [-1, 1])
    c2 = side * (W - g["aw"] - cw)
    out.append(X.layer(g["lh"], -D - e, c2, g["seat_top"] - g["lh"], e, cw))
    return tuple(out), {"side": "+a2" if side > 0 else "-a2"}


# ================================================================== cabinet
def _box(rng, W, D, H, legs_p=0.3):
    """The carcass: returns (statements, geometry).  Interior: a0 [lo, hi),
    a2 [-iw, iw), front at a1 = -D, back board at a1 [D - 1, D)."""
    out = []
    b0 = 0
    if X.chance(rng, legs_p):
        b0 = X.ri(rng, 1, 4)
        lw = X.ri(rng, 1, 2)
        out.append(X.legs4(0, D - lw - X.ri(rng, 0, 1), W - lw - X.ri(rng, 0, 1), b0, lw, lw))
    st = X.ri(rng, 1, 2)
    tt = X.ri(rng, 1, 2)
    bt = X.ri(rng, 1, 2)
    H = max(H, b0 + bt + tt + 5)  # an interior at least 5 tall
    iw = W - st
    over = X.ri(rng, 0, 1)
    out += [X.tr(2, (0, 0, 2 * W - st), X.sideboard(b0, 0, -W, H - tt - b0, D, st)),
            X.top("rectangle", H - tt, 0, 0, tt, D + over, W + over),
            X.layer(b0, 0, 0, bt, D, iw),
            X.board(b0 + bt, D - 1, -iw, H - tt - b0 - bt, 1, 2 * iw)]
    return out, {"lo": b0 + bt, "hi": H - tt, "iw": iw, "legs": b0 > 0}


def cabinet_bookshelf(rng):
    W, D, H = X.ri(rng, 6, 12), X.ri(rng, 4, 8), X.ri(rng, 14, 28)
    out, g = _box(rng, W, D, H)
    inner = g["hi"] - g["lo"]
    n = X.ri(rng, 1, max(1, min(5, inner // 4 - 1)))
    dh = inner // (n + 1)
    out.append(X.tr(n, (dh, 0, 0), X.layer(g["lo"] + dh - 1, -1, 0, 1, D - 1, g["iw"])))
    return tuple(out), {"shelves": n, "legs": g["legs"]}


def cabinet_drawers(rng):
    W, D, H = X.ri(rng, 6, 12), X.ri(rng, 4, 8), X.ri(rng, 10, 24)
    out, g = _box(rng, W, D, H)
    inner = g["hi"] - g["lo"]
    n = X.ri(rng, 2, max(2, min(5, inner // 3)))
    dh = inner // n
    cols = 2 if g["iw"] >= 6 and X.chance(rng, 0.5) else 1
    iw = g["iw"]
    if cols == 1:
        out.append(X.tr(n, (dh, 0, 0), X.locker(g["lo"], -D, -iw, dh - 1, 2 * D - 1, 2 * iw)))
    else:  # columns a2 [-iw, -1) and [1, iw)
        out.append(X.grid(n, (dh, 0, 0), 2, (0, 0, iw + 1), X.locker(g["lo"], -D, -iw, dh - 1, 2 * D - 1, iw - 1)))
    return tuple(out), {"drawers": n, "columns": cols, "legs": g["legs"]}


def cabinet_cupboard(rng):
    W, D, H = X.ri(rng, 6, 12), X.ri(rng, 4, 8), X.ri(rng, 12, 28)
    out, g = _box(rng, W, D, H)
    lo, hi, iw = g["lo"], g["hi"], g["iw"]
    drawer_row = hi - lo >= 10 and X.chance(rng, 0.4)
    if drawer_row:
        dh = X.ri(rng, 3, 4)
        out.append(X.locker(hi - dh, -D, -iw, dh, 2 * D - 1, 2 * iw))
        hi -= dh + 1
    doors = 2 if iw >= 4 and X.chance(rng, 0.6) else 1
    if doors == 2:  # two doors a2 [-iw, -1) and [1, iw): a groove in the middle
        out.append(X.tr(2, (0, 0, iw + 1), X.board(lo, -D, -iw, hi - lo, 1, iw - 1)))
    else:
        out.append(X.board(lo, -D, -iw, hi - lo, 1, 2 * iw))
    return tuple(out), {"doors": doors, "drawer_row": drawer_row, "legs": g["legs"]}


def cabinet_sideboard(rng):
    W, D, H = X.ri(rng, 10, 13), X.ri(rng, 4, 7), X.ri(rng, 8, 14)
    out, g = _box(rng, W, D, H, legs_p=0.6)
    n = X.ri(rng, 2, 4)
    iw = g["iw"]
    dw = (2 * iw + 1) // n  # n lockers dw - 1 wide with 1-voxel grooves, centred
    s2 = -iw + (2 * iw + 1 - n * dw) // 2
    out.append(X.tr(n, (0, 0, dw), X.locker(g["lo"], -D, s2, g["hi"] - g["lo"], 2 * D - 1, dw - 1)))
    return tuple(out), {"lockers": n, "legs": g["legs"]}


BED = (("platform", bed_platform, 1.0), ("legged", bed_legged, 1.0),
       ("bunk", bed_bunk, 1.0), ("box", bed_box, 1.0))
BENCH = (("legged", bench_legged, 1.0), ("panel", bench_panel, 1.0), ("backed", bench_backed, 1.0))
SOFA = (("standard", sofa_standard, 1.0), ("armless", sofa_armless, 1.0), ("sectional", sofa_sectional, 1.0))
CABINET = (("bookshelf", cabinet_bookshelf, 1.0), ("drawers", cabinet_drawers, 1.0),
           ("cupboard", cabinet_cupboard, 1.0), ("sideboard", cabinet_sideboard, 1.0))
"""(name, builder, weight) per category: ``builder(rng) -> (program, variant dict)``."""

__all__ = ["BED", "BENCH", "SOFA", "CABINET"]
