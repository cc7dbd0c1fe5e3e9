"""Shape programs as OpenSCAD scripts that read like the program and draw what the
symbolic executor draws.

The script has three parts: named variables for every statement's values and every
loop's count and step (``top_h = 7; ...``, ``loop_1_u = [0, 0, 20];``), the drawing (one
call per Draw, its part named in a comment, inside the program's own ``for`` loops),
and the DSL's shapes as modules.  Coordinates are the program frame in voxels: x = a0
(up), y = a1, z = a2, voxel i spans ``[i, i + 1)``, and a value v sits at ``16 + v``;
the drawing is clipped to the 32^3 grid, as the executor clips.

Exactness (the executor, :mod:`img2prog.executor.symbolic`, is the truth):

* boxes (corner, centred, sideboard, cross arm) have integer faces, half a voxel from
  every voxel centre, and a loop of them is a ``for`` of ``translate`` s;
* a disc is the polygon of :data:`~img2prog.core.constants.SCAD_DISC_FACETS` sides
  around the circle of 1.01 r (the executor keeps the centres within 1.01 r);
* a tilted back is drawn layer by layer in the script, each layer's a1 start rounded
  by ``rint`` (half to even, as numpy), a layer below the grid on a0 = 0; a loop
  moving a back passes its offset into the layers (a half rounds by the moved start);
* a segment (Leg Line) is a cylinder between the two voxel centres, grown by
  :data:`~img2prog.core.constants.SCAD_EPS`; a loop moving one moves its first end
  point only (the DSL's rule), so it passes the offset instead of a ``translate``;
  a rotation loop's end points are rounded per copy by the executor, so the script
  lists them (``leg_Q_turned``), computed here by :func:`~img2prog.executor.symbolic.unroll`;
* a rotation loop around other loops that turns a segment (no template writes one) is
  written out copy by copy, from the executor's unrolling.
"""
from __future__ import annotations

from dataclasses import dataclass, field

from img2prog.core import constants as C
from img2prog.dsl.program import Draw, For, Program, validate
from img2prog.dsl.text import format_statement

__all__ = ["to_scad", "ARG_NAMES"]

ARG_NAMES: dict[int, tuple[str, ...]] = {
    **{i: ("h", "s1", "s2", "t", "r1", "r2") for i in C.CORNER_CUBOIDS | {C.ID_SIDEBOARD}},
    **{i: ("h", "c1", "c2", "t", "r1", "r2") for i in C.CENTRED_RECTANGLES},
    **{i: ("h", "c1", "c2", "t", "r") for i in C.CENTRED_SQUARES | C.DISCS},
    C.ID_BASE_LINE: ("h", "c1", "c2", "t", "r", "k"),
    C.ID_BACK: ("h", "s1", "s2", "t", "r1", "r2", "tilt"),
    C.ID_LINE: ("x1", "y1", "z1", "x2", "y2", "z2", "r"),
}
"""The names of each draw's values, in the published order (as the README's table)."""

_INDENT = "  "


@dataclass(frozen=True)
class _Scope:
    """Where a draw sits: the loop offsets to add to its first point (loops that cannot
    be a ``translate``), the arm turns of the rotation loops around it, and the rotation
    loop (with its index variable) whose copies turn a segment directly inside it."""

    offsets: tuple[str, ...] = ()
    turns: tuple[str, ...] = ()
    turning: tuple[For, str] | None = None
    depth: int = 2

    def inside(self, *, offset: str | None = None, turn: str | None = None,
               turning: tuple[For, str] | None = None) -> "_Scope":
        """The scope of a loop's body, one level deeper."""
        return _Scope(self.offsets + ((offset,) if offset else ()), self.turns + ((turn,) if turn else ()),
                      turning, self.depth + 1)


@dataclass
class _Script:
    """The lines being written: declarations (the variables) and the drawing."""

    names: dict[str, int]
    decl: list[str] = field(default_factory=list)
    draw: list[str] = field(default_factory=list)
    used: dict[str, int] = field(default_factory=dict)
    loops: int = 0

    def name(self, s: Draw) -> str:
        """``leg`` for the only Leg of the program, ``leg_1``, ``leg_2`` for several."""
        base = _snake(s.semantics)
        if self.names[base] == 1:
            return base
        self.used[base] = self.used.get(base, 0) + 1
        return f"{base}_{self.used[base]}"

    def line(self, scope: _Scope, text: str) -> None:
        self.draw.append(_INDENT * scope.depth + text)


# ------------------------------------------------------------------ names and values
def _snake(name: str) -> str:
    """``HorizontalBar`` -> ``horizontal_bar``: OpenSCAD names in the script's style."""
    return "".join("_" + ch.lower() if ch.isupper() and i else ch.lower() for i, ch in enumerate(name))


def _vec(values) -> str:
    return "[" + ", ".join(str(int(v)) for v in values) + "]"


def _count_names(body, out: dict[str, int]) -> dict[str, int]:
    """How many draws of each part a program holds (to number them only where needed)."""
    for s in body:
        if isinstance(s, For):
            _count_names(s.body, out)
        else:
            out[_snake(s.semantics)] = out.get(_snake(s.semantics), 0) + 1
    return out


def _has(body, ids: frozenset) -> bool:
    """Whether any draw under ``body`` has one of the statement ``ids``."""
    return any(_has(s.body, ids) if isinstance(s, For) else s.statement_id in ids for s in body)


_MOVED_BY_OFFSET = frozenset({C.ID_LINE, C.ID_BACK})
"""Draws a loop moves by an offset passed in, not by ``translate``: a segment's second
end point stays where it is; a back's layers round by the moved start."""


# ------------------------------------------------------------------ calls
def _call(sid: int, v: dict[str, str], scope: _Scope) -> str:
    """The module call drawing statement ``sid`` whose values are the expressions ``v``
    (variable names or numbers), moved by the scope's offsets and turns."""
    moved = "".join(f" + {o}" for o in scope.offsets)
    if sid == C.ID_LINE:
        p = f"{v['P']}{moved}"
        return f"segment({p}, {v['Q']}, {v['r']});"
    p = f"[{v['h']}, {v[ARG_NAMES[sid][1]]}, {v[ARG_NAMES[sid][2]]}]{moved}"
    if sid in C.CORNER_CUBOIDS:
        return f"cuboid({p}, {v['t']}, {v['r1']}, {v['r2']});"
    if sid in C.CENTRED_RECTANGLES:
        return f"centred_box({p}, {v['t']}, {v['r1']}, {v['r2']});"
    if sid in C.CENTRED_SQUARES:
        return f"centred_box({p}, {v['t']}, {v['r']}, {v['r']});"
    if sid in C.DISCS:
        return f"disc({p}, {v['t']}, {v['r']});"
    if sid == C.ID_SIDEBOARD:
        return f"sideboard({p}, {v['t']}, {v['r1']}, {v['r2']});"
    if sid == C.ID_BASE_LINE:
        k = v["k"] + "".join(f" + {t}" for t in scope.turns)
        return f"arm({p}, {v['t']}, {v['r']}, {k});"
    return f"tilted_back({p}, {v['t']}, {v['r1']}, {v['r2']}, {v['tilt']});"  # ID_BACK


def _part_comment(s: Draw) -> str:
    return f"// {s.semantics} ({s.shape})"


def _declare(out: _Script, s: Draw) -> tuple[str, dict[str, str]]:
    """Name a draw and declare its values: (its name, the variable of each value)."""
    sid, n = s.statement_id, out.name(s)
    values = [int(x) for x in s.P + s.G]
    out.decl.append(f"{_part_comment(s)}: {format_statement(s)[0]}")
    if sid == C.ID_LINE:  # two end points and a radius
        out.decl.append(f"{n}_P = {_vec(values[:3])}; {n}_Q = {_vec(values[3:6])}; {n}_r = {values[6]};")
        return n, {"P": f"{n}_P", "Q": f"{n}_Q", "r": f"{n}_r"}
    out.decl.append(" ".join(f"{n}_{a} = {x};" for a, x in zip(ARG_NAMES[sid], values)))
    return n, {a: f"{n}_{a}" for a in ARG_NAMES[sid]}


def _draw(out: _Script, s: Draw, scope: _Scope) -> None:
    """Declare a draw's values by name and draw it with them."""
    sid = s.statement_id
    n, v = _declare(out, s)
    if sid == C.ID_LINE and scope.turning is not None:
        loop, i = scope.turning
        out.decl.append(f"// {n}'s end point in copy {i}: turned by {i} * 360 / clamp(loop_{i[1:]}_n, 3, 6) degrees "
                        f"about the vertical through {n}_P, rounded")
        out.decl.append(f"{n}_Q_turned = [{', '.join(_vec(q) for q in _turned_ends(s, loop))}];")
        v["Q"] = f"{n}_Q_turned[{i}]"
    out.line(scope, _part_comment(s))
    out.line(scope, _call(sid, v, scope))


def _turned_ends(s: Draw, loop: For) -> list[list[int]]:
    """The end point of each copy of a segment turned by ``loop``, as the executor
    rounds it (its own unrolling, so the script cannot disagree with it)."""
    from img2prog.executor.symbolic import unroll

    rows = unroll((For(int(loop.times), "Rotation", (s,), k=int(loop.k), axis=loop.axis),))
    return [[int(x) for x in r[4:7]] for r in rows]


# ------------------------------------------------------------------ loops
def _loop(out: _Script, s: For, scope: _Scope) -> None:
    out.loops += 1
    n, i = f"loop_{out.loops}", f"i{out.loops}"
    head = format_statement(s)[0]
    out.decl.append(f"// {head}")
    if s.kind == "Translation":
        out.decl.append(f"{n}_n = {int(s.times)}; {n}_u = {_vec(s.u)};")
        out.line(scope, f"// {head}: copy {i} moved by {i} * {n}_u")
        if _has(s.body, _MOVED_BY_OFFSET):  # a segment or a back inside: the offset passed in
            out.line(scope, f"for ({i} = [0 : {n}_n - 1]) {{")
            inner = scope.inside(offset=f"{i} * {n}_u")
        else:
            out.line(scope, f"for ({i} = [0 : {n}_n - 1]) translate({i} * {n}_u) {{")
            inner = scope.inside()
    else:
        why = ("an arm turns by k * 90 degrees a copy" if _has(s.body, frozenset({C.ID_BASE_LINE}))
               else "a segment turns by 360 / clamp(n, 3, 6) degrees a copy, whatever k")
        out.decl.append(f"{n}_n = {int(s.times)}; {n}_k = {int(s.k)};  // {why}")
        nested = any(isinstance(c, For) for c in s.body)
        if nested and _has(s.body, frozenset({C.ID_LINE})):
            _unrolled(out, s, scope)
            return
        out.line(scope, f"// {head}: copy {i} turned about the vertical a0 axis")
        out.line(scope, f"for ({i} = [0 : {n}_n - 1]) {{")
        inner = scope.inside(turn=f"{i} * {n}_k", turning=None if nested else (s, i))
    _body(out, s.body, inner)
    out.line(scope, "}")


def _unrolled(out: _Script, s: For, scope: _Scope) -> None:
    """A rotation loop around other loops turning a segment, written copy by copy with
    its values (the executor rounds each turned end point after the inner loops moved
    the first one: no loop of the script's would say the same)."""
    from img2prog.executor.symbolic import unroll

    for c in s.body:  # the body's values, declared for the reader
        _declare_only(out, c)
    out.line(scope, f"// {format_statement(s)[0]}: written out copy by copy")
    for row in unroll((s,)).tolist():
        sid = int(row[0])
        semantics, shape = C.DRAW_NAMES[sid]
        v = dict(zip(ARG_NAMES[sid], (str(x) for x in row[1:])))
        if sid == C.ID_LINE:
            v = {"P": _vec(row[1:4]), "Q": _vec(row[4:7]), "r": str(row[7])}
        out.line(scope, f"// {semantics} ({shape})")
        out.line(scope, _call(sid, v, _Scope(scope.offsets, (), None, scope.depth)))  # the row holds its turns


def _declare_only(out: _Script, s) -> None:
    if isinstance(s, For):
        out.loops += 1
        out.decl.append(f"// {format_statement(s)[0]} (inside a rotation, written out below)")
        for c in s.body:
            _declare_only(out, c)
        return
    _declare(out, s)


def _body(out: _Script, body, scope: _Scope) -> None:
    for s in body:
        if isinstance(s, For):
            _loop(out, s, scope)
        else:
            _draw(out, s, scope)


# ------------------------------------------------------------------ the script
def _header(title: str | None) -> list[str]:
    g, c = C.GRID_SIZE, C.CENTER
    return [
        f"// {title or 'A shape program'}, as OpenSCAD (written by `img2prog export`).",
        f"// Frame: x = a0 (up), y = a1, z = a2, in voxels: voxel i spans [i, i + 1) of the {g}^3 grid,",
        f"// and a program value v sits at {c} + v.  Render: openscad -o shape.stl this.scad",
        "",
        f"grid = {g};  // the executor's grid, which clips every part",
        f"c = {c};  // program values are offsets from voxel c",
        f"disc_fn = {C.SCAD_DISC_FACETS};  // sides of a disc's polygon (drawn around its circle)",
        f"segment_fn = {C.SCAD_SEGMENT_FACETS};  // sides of a segment's cylinder",
        f"eps = {C.SCAD_EPS};  // segments grown by this: the executor's tests include the boundary",
    ]


_MODULES = f"""
// ---- the DSL's shapes, in program values (the drawing is moved to voxel [c, c, c])

// voxels [lo, hi) on each axis; nothing where a side is empty, as the executor
module box(lo, hi) {{
  if (hi[0] > lo[0] && hi[1] > lo[1] && hi[2] > lo[2]) translate(lo) cube(hi - lo);
}}

// corner-anchored: a0 [h, h + t), a1 [s1, s1 + r1), a2 [s2, s2 + r2)
module cuboid(p, t, r1, r2) box(p, p + [t, r1, r2]);

// centred: a1 [c1 - r1, c1 + r1), a2 [c2 - r2, c2 + r2) (a square: r1 = r2 = r)
module centred_box(p, t, r1, r2) box(p - [0, r1, r2], p + [t, r1, r2]);

// centred along a1, corner along a2
module sideboard(p, t, r1, r2) box(p - [0, r1, 0], p + [t, r1, r2]);

// the voxel centres within {C.DISC_RADIUS_SCALE} r of (c1, c2): a polygon around that circle
module disc(p, t, r) {{
  if (t > 0 && r != 0) translate(p) rotate([0, 90, 0])
    cylinder(h = t, r = {C.DISC_RADIUS_SCALE} * abs(r) / cos(180 / disc_fn), $fn = disc_fn);
}}

// a 2-wide arm of length r leaving (c1, c2) toward k mod 4 = 0: -a2, 1: +a1, 2: +a2, 3: -a1
module arm(p, t, r, k) {{
  d = ((k % 4) + 4) % 4;
  if (d == 0) box(p + [0, -1, -r], p + [t, 1, 0]);
  else if (d == 1) box(p + [0, 0, -1], p + [t, r, 1]);
  else if (d == 2) box(p + [0, -1, 0], p + [t, 1, r]);
  else box(p + [0, -r, -1], p + [t, 0, 1]);
}}

// numpy's rint: to the nearest integer, a half to the even one
function rint(x) = let(f = floor(x), d = x - f) d > 0.5 ? f + 1 : d < 0.5 ? f : f + abs(f % 2);

// tilted toward +a1: layer k of t starts at a1 = rint(tilt / t * k + s1); a layer below
// the grid is drawn on a0 = 0
module tilted_back(p, t, r1, r2, tilt) {{
  if (t > 0) for (k = [0 : t - 1]) {{
    a0 = max(p[0] + k, -c);
    a1 = rint(tilt / t * k + p[1]);
    box([a0, a1, p[2]], [a0 + 1, a1 + r1, p[2] + r2]);
  }}
}}

// the voxel centres within r of the segment between the centres of voxels p and q that
// project between them: a cylinder with flat ends (a ball where p = q)
module segment(p, q, r) {{
  d = q - p;
  len = norm(d);
  translate(p + [0.5, 0.5, 0.5])
    if (len == 0) sphere(r = (abs(r) + eps) / cos(180 / segment_fn) / cos(90 / floor((segment_fn + 1) / 2)),
                         $fn = segment_fn);  // its polygon rings around the ball
    else rotate([0, acos(d[2] / len), atan2(d[1], d[0])]) translate([0, 0, -eps])
      cylinder(h = len + 2 * eps, r = (abs(r) + eps) / cos(180 / segment_fn), $fn = segment_fn);
}}
"""


def to_scad(program: Program, *, title: str | None = None) -> str:
    """An OpenSCAD script drawing ``program`` as the symbolic executor does.

    Args:
        program: a program (validated here).
        title: the first comment line's name for the shape (default "A shape program").

    Returns:
        The script's text (``openscad -o shape.stl`` renders it; voxelised at the voxel
        centres it gives the executor's grid).

    Example:
        >>> from img2prog.dsl.text import parse_program
        >>> text = to_scad(parse_program("Draw(Top, Square, P=(0, 0, 0), G=(1, 2))"))
        >>> "top_h = 0;" in text and "centred_box([top_h, top_c1, top_c2], top_t, top_r, top_r);" in text
        True
    """
    program = validate(program)
    out = _Script(_count_names(program, {}))
    _body(out, program, _Scope())
    lines = _header(title)
    lines += ["", "// ---- the program's values"] + out.decl
    lines += ["", "// ---- the drawing", "intersection() {",
              f"{_INDENT}cube([grid, grid, grid]);  // clipped to the grid, as the executor clips",
              f"{_INDENT}translate([c, c, c]) {{"] + out.draw + [f"{_INDENT}}}", "}"]
    return "\n".join(lines) + "\n" + _MODULES
