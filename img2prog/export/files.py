"""One program to a file, by format: OpenSCAD, the executed shape's mesh, the program's JSON.

Every file is written atomically (beside the target, then renamed), after the program
and the target's name have been checked, so a bad input leaves nothing behind.
"""
from __future__ import annotations

import os
from pathlib import Path

from img2prog.core import constants as C
from img2prog.core.errors import InputError
from img2prog.dsl.program import Program, validate

__all__ = ["export_format", "export_text", "export_program", "program_mesh", "MESH_KINDS"]

MESH_KINDS = ("voxels", "parts")
"""What an .obj / .glb export meshes: the executed voxels (the executor's shape exactly,
marching cubes) or the parts' solids (boxes, cylinders; as ``execute --mesh``)."""


def export_format(path: str | os.PathLike, to: str | None = None) -> str:
    """The format written to ``path``: ``to`` when given (its extension checked against
    it: a .obj file holding a script helps no one), else the one its extension names."""
    suffix = Path(path).suffix.lower()
    if to is not None:
        if to not in C.EXPORT_SUFFIXES:
            raise InputError(f"unknown export format {to!r}: expected one of {', '.join(C.EXPORT_SUFFIXES)}")
        if suffix not in C.EXPORT_SUFFIXES[to]:
            raise InputError(f"{path}: expected a {' or '.join(C.EXPORT_SUFFIXES[to])} file for {to}, "
                             f"got {suffix or 'no extension'!r}")
        return to
    for fmt, suffixes in C.EXPORT_SUFFIXES.items():
        if suffix in suffixes:
            return fmt
    known = ", ".join(s for v in C.EXPORT_SUFFIXES.values() for s in v)
    raise InputError(f"{path}: unknown export format {suffix or 'no extension'!r}: expected one of {known}")


def export_text(program: Program, *, to: str, meta: dict | None = None, title: str | None = None) -> str:
    """The text of a ``scad`` or ``json`` export (JSON: the ``.jsonl`` line of the program
    and its metadata, as :func:`img2prog.dsl.jsonio.read_jsonl` and
    :func:`~img2prog.dsl.jsonio.program_from_json` read it back)."""
    if to == "scad":
        from img2prog.export.scad import to_scad

        return to_scad(program, title=title)
    if to == "json":
        from img2prog.dsl.jsonio import dumps

        return dumps(validate(program), **(meta or {})) + "\n"
    raise InputError(f"export_text: expected to='scad' or 'json', got {to!r}")


def program_mesh(program: Program, *, mesh: str = "voxels"):
    """The trimesh of a program: its executed voxels' surface (``voxels``: bounds and
    voxels exactly the executor's) or its parts' solids (``parts``)."""
    from img2prog.executor.mesh import primitives_to_mesh, voxels_to_mesh
    from img2prog.executor.symbolic import execute, unroll

    if mesh not in MESH_KINDS:
        raise InputError(f"unknown mesh kind {mesh!r}: expected one of {', '.join(MESH_KINDS)}")
    program = validate(program)
    if mesh == "parts":
        parts = primitives_to_mesh(unroll(program))
        if len(parts.faces) == 0:
            raise InputError("the program draws no part inside the grid: nothing to mesh")
        return parts
    grid = execute(program)[0].numpy()
    if not grid.any():
        raise InputError("the program draws no voxel inside the grid: nothing to mesh")
    return voxels_to_mesh(grid)


def export_program(program: Program, path: str | os.PathLike, *, to: str | None = None, mesh: str = "voxels",
                   meta: dict | None = None, title: str | None = None) -> Path:
    """Write ``program`` to ``path`` as ``to`` (``scad``, ``obj``, ``glb``, ``json``;
    default: by the extension), atomically.

    Args:
        program: a program (validated before anything is written).
        path: the target file; its extension must fit ``to``.
        to: the format (see :data:`img2prog.core.constants.EXPORT_SUFFIXES`).
        mesh: for obj / glb, ``voxels`` or ``parts`` (:data:`MESH_KINDS`).
        meta: for json, metadata written beside the program (``id``, ``category``...).
        title: for scad, the shape's name in the first comment.

    Returns:
        The path written.
    """
    from img2prog.io.atomic import atomic_write_text

    fmt = export_format(path, to)
    program = validate(program)
    if fmt in ("scad", "json"):
        atomic_write_text(path, export_text(program, to=fmt, meta=meta, title=title))
        return Path(path)
    from img2prog.executor.mesh import export_mesh

    try:
        shape = program_mesh(program, mesh=mesh)
    except InputError as e:
        raise InputError(f"{path}: {e}") from None
    return export_mesh(shape, path)
