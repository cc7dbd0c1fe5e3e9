"""The JSON form of programs, and ``.jsonl`` files holding one program per line.

A statement is an object::

    {"draw": ["Top", "Square"], "P": [7, 0, 0], "G": [2, 11]}
    {"for": "Translation", "times": 2, "u": [0, 0, 16], "body": [ ... ]}
    {"for": "Rotation", "times": 4, "k": 1, "axis": "a0", "body": [ ... ]}

A program is a list of statements.  A ``.jsonl`` line is an object with the
program under ``"program"`` and any metadata beside it (``id``, ``category``,
``template``, ``seed``...); a bare list is accepted too.
"""
from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any, Iterable

from img2prog.core.errors import InputError, ProgramError
from img2prog.dsl.program import Draw, For, Program, validate


def statement_to_json(s) -> dict[str, Any]:
    if isinstance(s, Draw):
        return {"draw": [s.semantics, s.shape], "P": [int(v) for v in s.P], "G": [int(v) for v in s.G]}
    out: dict[str, Any] = {"for": s.kind, "times": int(s.times)}
    if s.kind == "Translation":
        out["u"] = [int(v) for v in s.u]
    else:
        out["k"] = int(s.k)
        out["axis"] = s.axis
    out["body"] = [statement_to_json(c) for c in s.body]
    return out


def program_to_json(program: Program) -> list[dict[str, Any]]:
    """Program -> JSON-ready list."""
    validate(program)
    return [statement_to_json(s) for s in program]


def _expect(obj, key, kind, where):
    if not isinstance(obj, dict) or key not in obj:
        raise ProgramError(f"{where}: expected key {key!r}, got {sorted(obj) if isinstance(obj, dict) else type(obj).__name__}")
    v = obj[key]
    if not isinstance(v, kind) or isinstance(v, bool):
        raise ProgramError(f"{where}: {key!r} must be {getattr(kind, '__name__', kind)}, got {v!r}")
    return v


def _statement(obj, where: str):
    if isinstance(obj, dict) and "draw" in obj:
        name = _expect(obj, "draw", list, where)
        if len(name) != 2 or not all(isinstance(n, str) for n in name):
            raise ProgramError(f"{where}: 'draw' must be [part, shape], got {name!r}")
        return Draw(name[0], name[1], tuple(_expect(obj, "P", list, where)), tuple(_expect(obj, "G", list, where)))
    if isinstance(obj, dict) and "for" in obj:
        kind = _expect(obj, "for", str, where)
        times = _expect(obj, "times", (int, float), where)
        body = _expect(obj, "body", list, where)
        kids = tuple(_statement(c, f"{where}.{i + 1}") for i, c in enumerate(body))
        if kind == "Translation":
            return For(times, kind, kids, u=tuple(_expect(obj, "u", list, where)))
        if kind == "Rotation":
            axis = obj.get("axis", "a0")
            return For(times, kind, kids, k=_expect(obj, "k", (int, float), where), axis=axis)
        raise ProgramError(f"{where}: unknown loop kind {kind!r}: expected Translation or Rotation")
    raise ProgramError(f"{where}: expected an object with 'draw' or 'for', got {json.dumps(obj)[:60]}")


def program_from_json(data) -> Program:
    """JSON list (or an object with ``"program"``) -> validated program."""
    if isinstance(data, dict) and "program" in data:
        data = data["program"]
    if not isinstance(data, list):
        raise ProgramError(f"expected a list of statements, got {type(data).__name__}")
    program = tuple(_statement(s, f"statement {i + 1}") for i, s in enumerate(data))
    return validate(program)


def dumps(program: Program, **meta) -> str:
    """One ``.jsonl`` line (no newline) for a program and its metadata."""
    return json.dumps({**meta, "program": program_to_json(program)}, separators=(",", ":"))


def read_jsonl(path: str | os.PathLike) -> list[tuple[Program, dict]]:
    """Read a ``.jsonl`` file -> [(program, metadata)].  Errors name ``file:line:col``."""
    path = Path(path)
    try:
        text = path.read_text()
    except (OSError, UnicodeDecodeError) as e:
        raise InputError(f"{path}: cannot read ({e.__class__.__name__}: {e})") from None
    out = []
    for n, line in enumerate(text.splitlines(), start=1):
        if not line.strip():
            continue
        try:
            obj = json.loads(line)
        except json.JSONDecodeError as e:
            raise InputError(f"{path}:{n}:{e.colno}: invalid JSON: {e.msg}") from None
        try:
            program = program_from_json(obj)
        except ProgramError as e:
            raise InputError(f"{path}:{n}:1: {e}") from None
        meta = {k: v for k, v in obj.items() if k != "program"} if isinstance(obj, dict) else {}
        out.append((program, meta))
    return out


def write_jsonl(path: str | os.PathLike, items: Iterable[tuple[Program, dict] | Program]) -> None:
    """Write programs (or (program, metadata) pairs) to ``.jsonl``, atomically."""
    from img2prog.io.atomic import atomic_write_text

    lines = []
    for it in items:
        prog, meta = (it if isinstance(it, tuple) and len(it) == 2 and isinstance(it[1], dict) else (it, {}))
        lines.append(dumps(prog, **meta))
    atomic_write_text(path, "\n".join(lines) + ("\n" if lines else ""))
