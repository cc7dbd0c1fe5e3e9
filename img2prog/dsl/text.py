"""The readable text form of programs (``.prog``), in the paper's style.

Grammar (whitespace between tokens is free; indentation is only for people)::

    program   := { line }
    line      := [ statement ] [ "#" any text ] newline
    statement := draw | loop | "EndFor"
    draw      := "Draw" "(" PART "," SHAPE "," "P" "=" tuple "," "G" "=" tuple ")"
    loop      := "For" "(" INT "," "Translation" "," "u" "=" tuple ")"
               | "For" "(" INT "," "Rotation" "," "k" "=" INT [ "," "axis" "=" "a0" ] ")"
    tuple     := "(" INT { "," INT } ")"
    INT       := [ "+" | "-" ] digit { digit }

Each ``For`` opens a body closed by its ``EndFor``.  :func:`format_program` writes
the canonical form (two spaces of indent per level, ``", "`` separators), and
``format_program(parse_program(t)) == t`` holds for canonical text ``t``;
``parse_program(format_program(p)) == p`` holds for every valid program ``p``.

Example:
    >>> p = parse_program('''
    ... Draw(Top, Square, P=(7, 0, 0), G=(2, 11))  # the top
    ... For(2, Translation, u=(0, 0, 16))
    ...   Draw(Leg, Cuboid, P=(-8, -9, -9), G=(15, 2, 2))
    ... EndFor''')
    >>> print(format_program(p))
    Draw(Top, Square, P=(7, 0, 0), G=(2, 11))
    For(2, Translation, u=(0, 0, 16))
      Draw(Leg, Cuboid, P=(-8, -9, -9), G=(15, 2, 2))
    EndFor
"""
from __future__ import annotations

import re

from img2prog.core.errors import ProgramSyntaxError
from img2prog.dsl.program import Draw, For, Program, validate

_TOKEN = re.compile(r"\s*(?:(?P<float>[+-]?(?:\d+\.\d*|\.\d+|\d+(?=[eE]))(?:[eE][+-]?\d+)?)|(?P<int>[+-]?\d+)|(?P<name>[A-Za-z_][A-Za-z0-9_]*)|(?P<punct>[(),=])|(?P<bad>\S))")
_INDENT = "  "


class _Line:
    """Tokens of one line with their 1-based columns."""

    def __init__(self, text: str, lineno: int, source):
        self.lineno, self.source = lineno, source
        self.tokens: list[tuple[str, str, int]] = []  # (kind, text, col)
        pos = 0
        while pos < len(text):
            m = _TOKEN.match(text, pos)
            if m is None:  # only trailing whitespace is left
                break
            kind = m.lastgroup
            col = m.start(kind) + 1
            if kind == "bad":
                self.fail(f"unexpected character {m.group(kind)!r}", col)
            if kind == "float":
                self.fail(f"expected an integer, got {m.group(kind)!r}", col)
            self.tokens.append((kind, m.group(kind), col))
            pos = m.end()
        self.end_col = len(text.rstrip()) + 1
        self.i = 0

    def fail(self, msg: str, col: int):
        raise ProgramSyntaxError(msg, line=self.lineno, col=col, source=self.source)

    def peek(self):
        return self.tokens[self.i] if self.i < len(self.tokens) else ("end", "end of line", self.end_col)

    def take(self, kind: str, text: str | None = None, what: str | None = None) -> str:
        k, t, col = self.peek()
        if k != kind or (text is not None and t != text):
            want = what or (repr(text) if text else {"int": "an integer", "name": "a name"}.get(kind, kind))
            got = "end of line" if k == "end" else repr(t)
            self.fail(f"expected {want}, got {got}", col)
        self.i += 1
        return t

    def col(self) -> int:
        return self.peek()[2]

    def integer(self) -> int:
        return int(self.take("int"))

    def tuple_(self) -> tuple[int, ...]:
        self.take("punct", "(")
        vals = [self.integer()]
        while self.peek()[1] == ",":
            self.take("punct", ",")
            vals.append(self.integer())
        self.take("punct", ")", what="',' or ')'")
        return tuple(vals)

    def keyword(self, name: str) -> None:
        self.take("name", name)
        self.take("punct", "=")

    def done(self) -> None:
        k, t, col = self.peek()
        if k != "end":
            self.fail(f"expected end of statement, got {t!r}", col)


def parse_program(text: str, *, source: str | None = None) -> Program:
    """Parse program text.  Raises :class:`ProgramSyntaxError` (with ``line:col``,
    prefixed by ``source`` when given) for any text that is not a valid program."""
    if not isinstance(text, str):
        raise ProgramSyntaxError(f"expected text, got {type(text).__name__}", line=1, col=1, source=source)
    where: dict[int, tuple[int, int]] = {}
    stack: list[tuple[list, dict, tuple[int, int]]] = []  # open loops: (body, header, position)
    body: list = []
    for lineno, raw in enumerate(text.splitlines(), start=1):
        line = _Line(raw.split("#", 1)[0], lineno, source)
        if not line.tokens:
            continue
        col = line.col()
        head = line.take("name", what="Draw, For or EndFor")
        if head == "Draw":
            line.take("punct", "(")
            sem = line.take("name", what="a part name")
            line.take("punct", ",")
            shape = line.take("name", what="a shape name")
            line.take("punct", ",")
            line.keyword("P")
            P = line.tuple_()
            line.take("punct", ",")
            line.keyword("G")
            G = line.tuple_()
            line.take("punct", ")")
            line.done()
            stmt = Draw(sem, shape, P, G)
            where[id(stmt)] = (lineno, col)
            body.append(stmt)
        elif head == "For":
            line.take("punct", "(")
            times = line.integer()
            line.take("punct", ",")
            kcol = line.col()
            kind = line.take("name", what="Translation or Rotation")
            line.take("punct", ",")
            header = {"times": times, "kind": kind}
            if kind == "Translation":
                line.keyword("u")
                header["u"] = line.tuple_()
            elif kind == "Rotation":
                line.keyword("k")
                header["k"] = line.integer()
                if line.peek()[1] == ",":
                    line.take("punct", ",")
                    line.keyword("axis")
                    header["axis"] = line.take("name", what="an axis name")
            else:
                line.fail(f"unknown loop kind {kind!r}: expected Translation or Rotation", kcol)
            line.take("punct", ")")
            line.done()
            stack.append((body, header, (lineno, col)))
            body = []
        elif head == "EndFor":
            line.done()
            if not stack:
                line.fail("EndFor without an open For", col)
            outer, header, pos = stack.pop()
            stmt = For(body=tuple(body), **header)
            where[id(stmt)] = pos
            outer.append(stmt)
            body = outer
        else:
            line.fail(f"expected Draw, For or EndFor, got {head!r}", col)
    if stack:
        line_no, col = stack[-1][2]
        raise ProgramSyntaxError("For without a closing EndFor", line=line_no, col=col, source=source)
    program = tuple(body)
    validate(program, where=where, source=source)
    return program


def _fmt_tuple(values) -> str:
    return "(" + ", ".join(str(int(v)) for v in values) + ")"


def format_statement(s, depth: int = 0) -> list[str]:
    pad = _INDENT * depth
    if isinstance(s, Draw):
        return [f"{pad}Draw({s.semantics}, {s.shape}, P={_fmt_tuple(s.P)}, G={_fmt_tuple(s.G)})"]
    if s.kind == "Translation":
        head = f"{pad}For({int(s.times)}, Translation, u={_fmt_tuple(s.u)})"
    else:
        head = f"{pad}For({int(s.times)}, Rotation, k={int(s.k)}, axis={s.axis})"
    lines = [head]
    for child in s.body:
        lines += format_statement(child, depth + 1)
    return lines + [f"{pad}EndFor"]


def format_program(program: Program) -> str:
    """The canonical text of a program (no trailing newline)."""
    lines: list[str] = []
    for s in program:
        lines += format_statement(s)
    return "\n".join(lines)
