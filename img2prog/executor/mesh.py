"""Triangle meshes of voxel grids and of shape programs, and their export.

Coordinates: mesh x, y, z are the grid axes a0 (up), a1, a2 in voxel-index
units, where voxel ``i`` spans ``[i, i + 1)`` (its centre is at ``i + 0.5``) and
an N^3 grid spans ``[0, N]`` on each axis.  Meshes of voxels and meshes of
programs therefore overlay exactly.
"""
from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import numpy as np

from img2prog.io.atomic import atomic_write_bytes
from img2prog.core.check import check_shape
from img2prog.core.constants import (
    CENTER,
    CENTRED_RECTANGLES,
    CENTRED_SQUARES,
    CORNER_CUBOIDS,
    DISCS,
    DRAW_NAMES,
    GRID_SIZE,
    ID_BACK,
    ID_BASE_LINE,
    ID_LINE,
    ID_SIDEBOARD,
    ID_VACANT,
    MARCHING_CUBES_LEVEL,
    ROW_WIDTH,
)
from img2prog.core.errors import Img2ProgError, InputError, ShapeError

__all__ = ["voxels_to_mesh", "primitives_to_mesh", "export_mesh", "MESH_FORMATS"]

MESH_FORMATS: dict[str, str] = {".obj": "obj", ".glb": "glb", ".ply": "ply", ".stl": "stl"}
"""File extension -> trimesh file type accepted by :func:`export_mesh`."""

_DISC_SECTIONS = 48  # polygon sides of discs/cylinders: < 0.05 voxel error at r = 16
_LINE_SECTIONS = 16
_MIN_LINE_RADIUS = 0.5  # a thinner segment would vanish; half a voxel keeps it visible


def voxels_to_mesh(voxels: Any, *, level: float = MARCHING_CUBES_LEVEL, voxel_size: float = 1.0):
    """Surface of a voxel grid by marching cubes.

    The grid is padded with one layer of zeros first, so surfaces that touch the
    grid's sides are still closed.  Vertices are shifted so that voxel ``i``'s
    centre sits at ``(i + 0.5) * voxel_size``: the grid spans ``[0, N * voxel_size]``
    on each axis and, at ``level=0.5``, a solid box of voxels ``[i0, i1)`` gets a
    surface whose bounds are exactly ``[i0, i1]`` (its edges and corners are cut
    off, so its volume is a little smaller than the voxel count).

    Args:
        voxels: (D, H, W) bool occupancy or float occupancy probabilities.
        level: Iso-value of the surface; must lie in (0, max(voxels)).
        voxel_size: Edge length of one voxel in output units.

    Returns:
        trimesh.Trimesh: a closed (watertight) mesh with outward normals; mesh
        x, y, z are a0, a1, a2.

    Raises:
        ShapeError: ``voxels`` is not a 3-D numeric array, or nothing is above ``level``.
        Img2ProgError: ``level`` or ``voxel_size`` is not positive.
    """
    import trimesh
    from skimage import measure

    grid = np.asarray(voxels)
    check_shape(grid, ["D", "H", "W"], name="voxels")
    if grid.dtype != bool and not np.issubdtype(grid.dtype, np.number):
        raise ShapeError(f"voxels: expected a bool or numeric array, got dtype {grid.dtype}")
    if not level > 0:  # the zero padding must lie outside the surface
        raise Img2ProgError(f"level: expected a positive iso-value, got {level!r}")
    if not voxel_size > 0:
        raise Img2ProgError(f"voxel_size: expected a positive size, got {voxel_size!r}")
    grid = grid.astype(np.float32)
    if grid.size == 0 or not np.any(grid > level):
        raise ShapeError(f"voxels: empty grid (no value above level {level}), nothing to mesh")
    verts, faces, _, _ = measure.marching_cubes(np.pad(grid, 1), level=level, allow_degenerate=False)
    # Padded index p holds voxel p - 1, whose centre is at (p - 1) + 0.5.
    mesh = trimesh.Trimesh((verts - 0.5) * voxel_size, faces, process=True)
    if mesh.volume < 0:
        mesh.invert()
    return mesh


def _as_rows(rows: Any) -> np.ndarray:
    arr = np.asarray(rows)
    check_shape(arr, ["P", str(ROW_WIDTH)], name="rows")
    if arr.dtype == bool or not np.issubdtype(arr.dtype, np.number):
        raise ShapeError(f"rows: expected an integer array, got dtype {arr.dtype}")
    if not np.issubdtype(arr.dtype, np.integer):
        if not np.all(np.isfinite(arr)) or not np.all(arr == np.round(arr)):
            raise ShapeError("rows: expected integer values")
    arr = arr.astype(np.int64)
    for k, ident in enumerate(arr[:, 0]):
        if ident == ID_VACANT:
            continue
        if ident not in DRAW_NAMES:
            kind = "a loop statement; unroll loops first" if 19 <= ident <= 21 else "not a draw statement"
            raise ShapeError(f"rows[{k}]: statement ID {ident} is {kind}")
    return arr


def _box_bounds(row: np.ndarray) -> tuple[np.ndarray, np.ndarray] | None:
    """Unclamped [lo, hi) voxel bounds (reference 32 grid) of the box-like statements."""
    ident, a = int(row[0]), [int(v) for v in row[1:]]
    c = CENTER
    if ident in CORNER_CUBOIDS:
        h, s1, s2, t, r1, r2 = a[:6]
        return np.array([c + h, c + s1, c + s2]), np.array([c + h + t, c + s1 + r1, c + s2 + r2])
    if ident in CENTRED_RECTANGLES or ident in CENTRED_SQUARES:
        h, c1, c2, t, r1 = a[:5]
        r2 = a[5] if ident in CENTRED_RECTANGLES else r1
        return (np.array([c + h, c + c1 - r1, c + c2 - r2]),
                np.array([c + h + t, c + c1 + r1, c + c2 + r2]))
    if ident == ID_SIDEBOARD:
        h, s1, s2, t, r1, r2 = a[:6]
        return np.array([c + h, c + s1 - r1, c + s2]), np.array([c + h + t, c + s1 + r1, c + s2 + r2])
    if ident == ID_BASE_LINE:
        h, c1, c2, t, r, k = a[:6]
        a1, a2 = {
            0: ((c1 - 1, c1 + 1), (c2 - r, c2)),
            1: ((c1, c1 + r), (c2 - 1, c2 + 1)),
            2: ((c1 - 1, c1 + 1), (c2, c2 + r)),
            3: ((c1 - r, c1), (c2 - 1, c2 + 1)),
        }[k % 4]
        return (np.array([c + h, c + a1[0], c + a2[0]]),
                np.array([c + h + t, c + a1[1], c + a2[1]]))
    return None


def _part_mesh(row: np.ndarray, grid: float):
    """The solid of one statement in reference (32^3) coordinates, or None when empty.

    Boxes are clamped to the grid here, like the voxel executor's slice bounds; other
    solids are returned unclipped and clipped by the caller.
    """
    import trimesh

    ident, a = int(row[0]), [int(v) for v in row[1:]]
    c = CENTER
    bounds = _box_bounds(row)
    if bounds is not None:
        lo, hi = np.clip(bounds[0], 0, grid), np.clip(bounds[1], 0, grid)
        if np.any(hi <= lo):
            return None
        return trimesh.creation.box(bounds=np.stack([lo, hi]).astype(float))
    if ident in DISCS:
        h, c1, c2, t, r = a[:5]
        z0, z1 = np.clip([c + h, c + h + t], 0, grid)
        if z1 <= z0 or r <= 0:
            return None
        return trimesh.creation.cylinder(radius=float(r), sections=_DISC_SECTIONS,
                                         segment=[[z0, c + c1, c + c2], [z1, c + c1, c + c2]])
    if ident == ID_BACK:
        h, s1, s2, t, r1, r2, g = a[:7]
        if t <= 0 or r1 <= 0 or r2 <= 0:
            return None
        z0 = float(c + h)
        box = trimesh.creation.box(bounds=[[z0, c + s1, c + s2], [z0 + t, c + s1 + r1, c + s2 + r2]])
        # Shear a1 by g over the height: the bottom starts at s1, the top at s1 + g.
        shear = np.eye(4)
        shear[1, 0] = g / t
        shear[1, 3] = -z0 * g / t
        box.apply_transform(shear)
        return box
    if ident == ID_LINE:
        x1, y1, z1, x2, y2, z2, r = a[:7]
        p = np.array([x1, y1, z1], float) + c + 0.5
        q = np.array([x2, y2, z2], float) + c + 0.5
        radius = max(float(r), _MIN_LINE_RADIUS)
        if np.allclose(p, q):  # a segment of length 0 is a point: draw a small ball
            ball = trimesh.creation.icosphere(subdivisions=1, radius=radius)
            ball.apply_translation(p)
            return ball
        return trimesh.creation.cylinder(radius=radius, sections=_LINE_SECTIONS, segment=[p, q])
    raise ShapeError(f"statement ID {ident} has no mesh")  # unreachable after _as_rows


def _convex_outside(mesh, points: np.ndarray) -> np.ndarray:
    """(M,) signed distance-like value of ``points`` to a convex mesh (0 on the surface)."""
    normals = mesh.face_normals
    offsets = np.einsum("ij,ij->i", normals, mesh.triangles[:, 0])
    planes = np.unique(np.round(np.column_stack([normals, offsets]), 9), axis=0)
    return (points @ planes[:, :3].T - planes[:, 3]).max(axis=1)


def primitives_to_mesh(rows: Any, *, grid_size: int = GRID_SIZE, union: bool = False):
    """Mesh of a program from its unrolled statement rows.

    Each row ``[ID, a1..a7]`` (published encoding, program coordinates offset from
    voxel 16 of the reference 32^3 grid) becomes one solid in the same coordinates
    as the voxels (see the module docstring): boxes for the cuboids, rectangles,
    squares, cross arms and sideboards; a 48-sided cylinder of radius ``r`` for
    discs; a sheared box for the tilted back (bottom a1 start ``16+s1``, top start
    ``16+s1+g``, which the voxel executor approximates layer by layer); a 16-sided
    cylinder (not a capsule) between the two voxel centres for segments, at least
    half a voxel thick, or a small ball when both ends coincide.

    Box bounds are clamped to the grid ``[0, 32]^3`` before the box is built, as
    the voxel executor clamps its slices, and discs are clamped in a0; a disc,
    back or segment that still leaves the grid is clipped by intersecting it with
    the grid box (manifold3d).  Parts left empty are dropped, so an empty program
    gives an empty mesh.  On ``grid_size != 32`` all coordinates are scaled by
    ``grid_size / 32``.

    Args:
        rows: (P, 8) int statement rows, loops already unrolled; rows with ID 0 are
            ignored.
        grid_size: Side N of the target grid; the mesh lies in ``[0, N]^3``.
        union: Boolean-union the parts (manifold3d) into one watertight solid
            instead of concatenating them (overlaps then stay inside).

    Returns:
        trimesh.Trimesh with ``metadata['part_ids']`` (F,) int: the statement ID that
        made each face, and ``metadata['part_rows']`` (F,) int: the index of that
        row in ``rows``, for colouring parts.  After a union every face is credited
        to the part whose surface it lies on.

    Raises:
        ShapeError: ``rows`` is not (P, 8) integer, or holds loop (19-21) or unknown IDs.
        Img2ProgError: ``grid_size`` is not a positive integer.
    """
    import trimesh

    arr = _as_rows(rows)
    if not isinstance(grid_size, (int, np.integer)) or isinstance(grid_size, bool) or grid_size <= 0:
        raise Img2ProgError(f"grid_size: expected a positive integer, got {grid_size!r}")
    grid_box = trimesh.creation.box(bounds=[[0.0] * 3, [float(GRID_SIZE)] * 3])
    parts, ids, row_index = [], [], []
    for k, row in enumerate(arr):
        if row[0] == ID_VACANT:
            continue
        part = _part_mesh(row, GRID_SIZE)
        if part is None:
            continue
        if np.any(part.bounds[0] < -1e-9) or np.any(part.bounds[1] > GRID_SIZE + 1e-9):
            part = trimesh.boolean.intersection([part, grid_box], engine="manifold")
            if part.is_empty or len(part.faces) == 0:
                continue
        parts.append(part)
        ids.append(int(row[0]))
        row_index.append(k)
    scale = grid_size / GRID_SIZE
    for part in parts:
        if scale != 1.0:
            part.apply_scale(scale)

    if not parts:
        mesh = trimesh.Trimesh(np.zeros((0, 3)), np.zeros((0, 3), dtype=np.int64), process=False)
        face_ids = np.zeros(0, np.int64)
        face_rows = np.zeros(0, np.int64)
    elif union and len(parts) > 1:
        mesh = trimesh.boolean.union(parts, engine="manifold")
        # Every union face lies on the surface of some (convex) part: credit it to the
        # part whose surface is nearest its centroid.
        centroids = mesh.triangles_center
        dist = np.stack([np.abs(_convex_outside(p, centroids)) for p in parts], axis=1)
        owner = dist.argmin(axis=1)
        face_ids = np.asarray(ids, np.int64)[owner]
        face_rows = np.asarray(row_index, np.int64)[owner]
    else:
        # Stack by hand (process=False) so faces stay aligned with their part.
        offsets = np.cumsum([0] + [len(p.vertices) for p in parts[:-1]])
        mesh = trimesh.Trimesh(
            np.concatenate([p.vertices for p in parts]),
            np.concatenate([p.faces + o for p, o in zip(parts, offsets)]),
            process=False,
        )
        counts = [len(p.faces) for p in parts]
        face_ids = np.repeat(np.asarray(ids, np.int64), counts)
        face_rows = np.repeat(np.asarray(row_index, np.int64), counts)
    mesh.metadata["part_ids"] = face_ids
    mesh.metadata["part_rows"] = face_rows
    return mesh


def export_mesh(mesh, path: str | os.PathLike[str]) -> Path:
    """Write a mesh to .obj, .glb, .ply or .stl, chosen by the file extension.

    The file is written atomically (a temp file in the same folder, then
    ``os.replace``), so a failed export never leaves a half-written file.

    Args:
        mesh: trimesh.Trimesh to write.
        path: Target file; its folder must exist and be writable.

    Returns:
        The path written.

    Raises:
        InputError: unknown extension (the message names the supported ones), a
            missing or read-only folder, or a failed write.
    """
    target = Path(path)
    ext = target.suffix.lower()
    if ext not in MESH_FORMATS:
        raise InputError(f"{target}: unknown mesh format {ext or '(none)'!r}; "
                         f"supported: {', '.join(MESH_FORMATS)}")
    # Metadata holds numpy arrays (part_ids), which some writers (glTF extras) cannot
    # serialise: export a light copy without it.
    plain = mesh.copy()
    plain.metadata = {}
    data = plain.export(file_type=MESH_FORMATS[ext])
    if isinstance(data, str):
        data = data.encode("utf-8")
    atomic_write_bytes(target, data)
    return target


