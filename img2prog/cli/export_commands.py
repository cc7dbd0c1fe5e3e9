"""The ``export`` subcommand of ``img2prog``: one program to an OpenSCAD script, the
executed shape's mesh (.obj, .glb) or the program's JSON.

Wired with ``add_parsers(sub)``; user errors raise
:class:`~img2prog.core.errors.Img2ProgError` (one line, exit code 2, from the main CLI),
before anything is written.
"""
from __future__ import annotations

from pathlib import Path

from img2prog.core import constants as C
from img2prog.core.errors import InputError

__all__ = ["add_parsers", "cmd_export", "pick_program"]


def pick_program(path, index: int = 0):
    """Program ``index`` (default the first) of a program file (a .jsonl or a stacked
    .npy holds several) -> (program, metadata)."""
    from img2prog.io.programs import load_programs

    items = load_programs(path)
    if not items:
        raise InputError(f"{path}: holds no program")
    if not 0 <= index < len(items):
        raise InputError(f"--index {index}: expected 0..{len(items) - 1}, {path} holds {len(items)} program(s)")
    return items[index]


def cmd_export(a) -> int:
    from img2prog.export.files import export_format, export_program

    fmt = export_format(a.out, a.to)  # the name checked before the program is read
    if a.mesh is not None and fmt not in ("obj", "glb"):
        raise InputError(f"--mesh is an option of --to obj|glb, got --to {fmt}")
    program, meta = pick_program(a.program, a.index)
    meta = {"source": str(a.program), **meta} if fmt == "json" else meta
    title = Path(a.program).name + (f", program {a.index}" if a.index else "")
    export_program(program, a.out, to=fmt, mesh=a.mesh or "voxels", meta=meta, title=title)
    print(f"exported {a.program} -> {a.out} ({fmt})")
    return 0


def add_parsers(sub) -> None:
    p = sub.add_parser("export", help="a program to an OpenSCAD script, a mesh (.obj, .glb) or JSON",
                       description="scad: a script that reads like the program (named values, for loops, the "
                                   "parts named) and draws what the executor draws (x = a0 up, y = a1, z = a2, "
                                   "voxel i spans [i, i + 1)); obj, glb: the executed shape's mesh; json: the "
                                   "program's .jsonl statement JSON.")
    p.add_argument("program", type=Path, help=".prog, .jsonl or reference label .npy")
    p.add_argument("--to", choices=list(C.EXPORT_SUFFIXES), help="the format (default: by the --out extension)")
    p.add_argument("--out", required=True, type=Path,
                   help="the file: " + ", ".join(f"{'/'.join(v)} for {k}" for k, v in C.EXPORT_SUFFIXES.items()))
    p.add_argument("--index", type=int, default=0,
                   help="which program of a file holding several (.jsonl, stacked .npy; default 0, the first)")
    p.add_argument("--mesh", choices=["voxels", "parts"],
                   help="obj, glb: the executed voxels' surface (default; exactly the executor's shape) or the "
                        "parts' solids (as `execute --mesh`)")
    p.set_defaults(run=cmd_export)
