"""Checking an OpenSCAD export against the executor: render it with the real
``openscad``, voxelise the mesh at the voxel centres, score the IoU.

The voxeliser is exact for closed meshes in the program frame: it casts one ray
along a0 through each (a1, a2) column of voxel centres and sums the signed crossings
(a winding number), so overlapping closed solids (a part mesh) count as their union.
A ray through an edge or a vertex is counted once, by the rasteriser's top-left rule
on edge functions that are exact negatives of each other across a shared edge: box
faces split along a diagonal pass through voxel centres, which a naive test counts
twice or not at all.

Standalone, the issue's acceptance check (100 template programs of every category)::

    python -m img2prog.export.check --count 100 --workers 2
"""
from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np

from img2prog.core import constants as C
from img2prog.core.errors import InputError

__all__ = ["voxelise_triangles", "render_scad", "scad_voxels", "scad_ious", "openscad_path", "main"]


def openscad_path() -> str | None:
    """The ``openscad`` binary on PATH (``$OPENSCAD`` overrides it), or None."""
    return os.environ.get("OPENSCAD") or shutil.which("openscad")


# ------------------------------------------------------------------ voxelising
def _edge(a1, a2, b1, b2, p1, p2):
    """Edge function of a -> b at p in the (a1, a2) plane; swapping a and b negates it
    exactly (the products commute, the subtraction flips), so a shared edge decides
    alike for both triangles."""
    return (a1 - p1) * (b2 - p2) - (a2 - p2) * (b1 - p1)


def _owns(w, d1, d2):
    """A point on an edge (w = 0) belongs to the triangle on one side only: the edge's
    direction (d1, d2) decides, and the reversed edge decides the other way."""
    return (w > 0) | ((w == 0) & ((d2 > 0) | ((d2 == 0) & (d1 < 0))))


def voxelise_triangles(triangles, *, size: int = C.GRID_SIZE) -> np.ndarray:
    """The voxels whose centre ``(i + 0.5)`` lies inside a closed triangle mesh.

    Args:
        triangles: (F, 3, 3) vertex coordinates in voxels, x = a0, y = a1, z = a2 (the
            frame of :func:`~img2prog.export.to_scad` and of ``executor.mesh``).
        size: N, the grid side; the grid spans ``[0, N]^3``.

    Returns:
        (N, N, N) bool indexed [a0, a1, a2]: nonzero winding number at the centre.
    """
    t = np.asarray(triangles, dtype=np.float64).reshape(-1, 3, 3)
    area = _edge(t[:, 0, 1], t[:, 0, 2], t[:, 1, 1], t[:, 1, 2], t[:, 2, 1], t[:, 2, 2])
    t = t[area != 0]  # faces along a0 are never crossed by an a0 ray
    sign = np.where(area[area != 0] > 0, 1, -1)
    flip = sign < 0  # each triangle counter-clockwise in (a1, a2), its facing kept in ``sign``
    t[flip] = t[flip][:, ::-1]
    lo = np.clip(np.ceil(t[:, :, 1:].min(1) - 0.5), 0, size).astype(np.int64)  # (F, 2) first column
    hi = np.clip(np.floor(t[:, :, 1:].max(1) - 0.5) + 1, 0, size).astype(np.int64)
    n = np.maximum(hi - lo, 0)
    count = n[:, 0] * n[:, 1]
    tri = np.repeat(np.arange(len(t)), count)
    q = np.arange(len(tri)) - np.repeat(np.cumsum(count) - count, count)
    j = lo[tri, 0] + q // np.maximum(n[tri, 1], 1)
    k = lo[tri, 1] + q % np.maximum(n[tri, 1], 1)
    p1, p2 = j + 0.5, k + 0.5
    v = t[tri]
    inside = np.ones(len(tri), dtype=bool)
    w = []
    for e in range(3):
        a, b = v[:, (e + 1) % 3], v[:, (e + 2) % 3]  # the edge opposite vertex e
        we = _edge(a[:, 1], a[:, 2], b[:, 1], b[:, 2], p1, p2)
        inside &= _owns(we, b[:, 1] - a[:, 1], b[:, 2] - a[:, 2])
        w.append(we)
    w = np.stack(w, 1)[inside]
    x = (w * v[inside][:, :, 0]).sum(1) / w.sum(1)  # the crossing's a0, by barycentric weights
    # the crossing counts for the centres above it: voxels i with i + 0.5 > x
    first = np.clip(np.floor(x - 0.5).astype(np.int64) + 1, 0, size)
    delta = np.zeros((size, size, size + 1), dtype=np.int64)
    np.add.at(delta, (j[inside], k[inside], first), -sign[tri[inside]])
    winding = np.cumsum(delta, axis=2)[:, :, :size]
    return np.moveaxis(winding != 0, 2, 0)


# ------------------------------------------------------------------ rendering
def render_scad(path: str | os.PathLike, *, openscad: str | None = None, timeout: float = 600) -> np.ndarray:
    """Render a ``.scad`` file with OpenSCAD to STL -> its (F, 3, 3) triangles.

    Raises:
        InputError: no ``openscad``, or it failed (its last message named).
    """
    import trimesh

    exe = openscad or openscad_path()
    if exe is None:
        raise InputError("openscad is not installed (apt-get install openscad), or set $OPENSCAD")
    with tempfile.TemporaryDirectory() as tmp:
        stl = Path(tmp) / "shape.stl"
        # binary STL: float32 vertices (ASCII STL keeps 6 digits, 1e-4 of a voxel at the grid's far side)
        r = subprocess.run([exe, "--export-format", "binstl", "-o", str(stl), str(path)],
                           capture_output=True, text=True, timeout=timeout)
        if r.returncode != 0 or not stl.is_file():
            last = (r.stderr.strip().splitlines() or ["no message"])[-1]
            raise InputError(f"{path}: openscad failed (exit {r.returncode}): {last}")
        mesh = trimesh.load(stl, file_type="stl", force="mesh", process=False)
    return np.asarray(mesh.triangles)


def scad_voxels(program, *, folder: str | os.PathLike, name: str = "shape", openscad: str | None = None) -> np.ndarray:
    """Export ``program`` to ``folder/name.scad``, render it and voxelise it: (32, 32, 32) bool."""
    from img2prog.export.files import export_program

    path = export_program(program, Path(folder) / f"{name}.scad", to="scad")
    return voxelise_triangles(render_scad(path, openscad=openscad))


def _iou(a: np.ndarray, b: np.ndarray) -> float:
    union = np.count_nonzero(a | b)
    return 1.0 if union == 0 else float(np.count_nonzero(a & b) / union)


def scad_ious(programs, *, workers: int = 2, openscad: str | None = None, folder=None) -> list[float]:
    """The IoU of each program's rendered OpenSCAD export with its execution (openscad
    runs ``workers`` at a time; the scripts go to ``folder``, a temporary one by default)."""
    from img2prog.executor.symbolic import execute

    programs = list(programs)
    truth = execute(programs).numpy() if programs else np.zeros((0,) + (C.GRID_SIZE,) * 3, bool)
    with tempfile.TemporaryDirectory() as tmp:
        where = Path(folder or tmp)
        where.mkdir(parents=True, exist_ok=True)

        def one(i: int) -> float:
            return _iou(scad_voxels(programs[i], folder=where, name=f"program-{i:04d}", openscad=openscad), truth[i])

        with ThreadPoolExecutor(max(1, workers)) as pool:
            return list(pool.map(one, range(len(programs))))


# ------------------------------------------------------------------ the acceptance check
def check_categories(*, count: int, seed: int = 0, workers: int = 2, categories=None,
                     openscad: str | None = None, folder=None, log=None) -> dict:
    """Per category: ``count`` template programs (``img2prog.sample(category, count,
    seed=seed)``) exported, rendered, voxelised: min and mean IoU, the programs below
    :data:`~img2prog.core.constants.SCAD_MIN_IOU` and the seconds taken."""
    from img2prog.data.sampling import CATEGORIES, sample_programs

    out = {}
    for cat in categories or CATEGORIES:
        t0 = time.perf_counter()
        progs = [p for p, _ in sample_programs(cat, count, seed=seed)]
        sub = None if folder is None else Path(folder) / cat
        ious = scad_ious(progs, workers=workers, openscad=openscad, folder=sub)
        out[cat] = {"count": len(ious), "min_iou": float(min(ious)), "mean_iou": float(np.mean(ious)),
                    "exact": int(sum(v == 1.0 for v in ious)),
                    "below": [i for i, v in enumerate(ious) if v < C.SCAD_MIN_IOU],
                    "seconds": round(time.perf_counter() - t0, 1)}
        if log:
            log(f"{cat}: {json.dumps(out[cat])}")
    return out


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m img2prog.export.check",
                                description="Render the OpenSCAD export of template programs of every category "
                                            "and score it against the executor (IoU of the voxels).")
    p.add_argument("--count", type=int, default=100, help="programs per category (default 100)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--workers", type=int, default=2, help="openscad processes at a time (default 2)")
    p.add_argument("--category", action="append", help="only these categories (repeat it)")
    p.add_argument("--keep", type=Path, help="keep the scripts in this folder")
    a = p.parse_args(argv)
    t0 = time.perf_counter()
    try:
        res = check_categories(count=a.count, seed=a.seed, workers=a.workers, categories=a.category,
                               folder=a.keep, log=lambda m: print(m, file=sys.stderr))
    except InputError as e:
        print(f"{p.prog}: error: {e}", file=sys.stderr)
        return 2
    print(json.dumps({"seconds": round(time.perf_counter() - t0, 1), "categories": res}, indent=1))
    return 0 if all(r["min_iou"] >= C.SCAD_MIN_IOU for r in res.values()) else 1


if __name__ == "__main__":
    sys.exit(main())
