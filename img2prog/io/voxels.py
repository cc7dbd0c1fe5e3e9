"""Voxel files: load and save occupancy grids, and bring real shapes into the program frame.

Axis convention (the one of :mod:`img2prog.core.constants`): every grid this module
returns is indexed ``[a0, a1, a2]``; **a0 is up** (a higher index is higher), a chair's
back sits toward **+a1** and its front faces -a1.  Each reader below converts its file's
frame to this one with a fixed, proper rotation (never a mirror):

* ``.npz`` / ``.npy``: stored as they are, already in our frame (key ``voxels`` in npz).
* ``.binvox``: a plain reshape of the run-length-decoded data indexes ``(x, z, y)``
  (y runs fastest); the usual readers transpose that to ``(x, y, z)``.  ShapeNet is
  +y up with the front toward -z, so ``raw.transpose(2, 1, 0)`` gives
  ``[a0, a1, a2] = [y, z, x]``: up, back (+z), and x.  The writer applies the same
  (self-inverse) transpose, so write -> read is the identity.
* ``.mat`` (Pix3D ``voxel.mat``, variable ``voxel``, 128^3): Pix3D's voxel frame is
  ``(x, y, z)`` with +z up.  Measured on the 216 Pix3D chairs: the back (the part in the
  top quarter of the height) sits toward **-y** in 192 of them and toward +y in none
  (the other 24 are stools, benches or near-symmetric); x is the left-right symmetry
  axis (mean offset of the top quarter < 0.1 of the width in all 216).  So
  ``raw.transpose(2, 1, 0)[:, ::-1, :]`` gives ``[a0, a1, a2] = [z, -y, x]``: up, back,
  and x (a rotation, determinant +1).

Pix3D (Sun, Wu, Zhang, Zhang, Zhang, Xue, Tenenbaum, Freeman; CVPR 2018) is licensed
CC BY 4.0; its ``voxel.mat`` and ``pix3d.json`` layouts are read here.
"""
from __future__ import annotations

import dataclasses
import json
import os
from pathlib import Path
from typing import Any

import numpy as np

from img2prog.core.constants import (
    FRAME_LONGEST_SIDE,
    FRAME_MARGIN,
    GRID_SIZE,
    IOU_THRESHOLD,
    NPZ_VOXEL_KEY,
    PIX3D_VOXEL_KEY,
)
from img2prog.io.atomic import atomic_path
from img2prog.core.errors import Img2ProgError, InputError, ShapeError

__all__ = [
    "Pix3DEntry",
    "downsample",
    "frame_box",
    "load_pix3d_entries",
    "load_shape",
    "load_voxels",
    "normalize_to_frame",
    "save_binvox",
    "save_voxels",
]

_READ_EXTS = (".npz", ".npy", ".binvox", ".mat")
_WRITE_EXTS = (".npz", ".npy", ".binvox")
_BINVOX_MAX_HEADER_LINES = 16  # a valid header has 5 lines; more means we are reading binary data


# --------------------------------------------------------------------------- helpers

def _occupancy(voxels: Any, *, name: str = "voxels", stack: bool = False) -> np.ndarray:
    """Return ``voxels`` as a (D, H, W) bool grid (or (n, D, H, W) when ``stack``).

    bool stays as it is, integers are occupied where non-zero, floats where
    ``>= IOU_THRESHOLD`` (probabilities); NaN is empty.
    """
    arr = np.asarray(voxels)
    if stack and arr.ndim == 4:
        pass
    elif arr.ndim != 3:
        raise ShapeError(f"{name}: expected a 3-D grid (D, H, W), got shape {arr.shape}")
    if arr.dtype == bool:
        return arr
    if np.issubdtype(arr.dtype, np.integer):
        return arr != 0
    if np.issubdtype(arr.dtype, np.floating):
        return np.nan_to_num(arr, nan=0.0) >= IOU_THRESHOLD
    raise ShapeError(f"{name}: expected a bool or numeric grid, got dtype {arr.dtype}")


def _file_grid(arr: Any, path: Path, stack: bool = False) -> np.ndarray:
    """Check an array read from ``path`` and return it as a contiguous bool grid."""
    arr = np.asarray(arr)
    if stack and arr.ndim == 4:
        pass
    elif arr.ndim != 3:
        raise InputError(f"{path}: expected a 3-D voxel grid, got an array of shape {arr.shape}")
    if 0 in arr.shape:
        raise InputError(f"{path}: expected a non-empty voxel grid, got shape {arr.shape}")
    if not (arr.dtype == bool or np.issubdtype(arr.dtype, np.number)):
        raise InputError(f"{path}: expected a bool or numeric voxel grid, got dtype {arr.dtype}")
    return np.ascontiguousarray(_occupancy(arr, name=str(path), stack=stack))


def _atomic_write(path: Path, write) -> None:
    """Call ``write(fileobj)`` on a temp file beside ``path``, then rename it into place."""
    with atomic_path(path) as tmp, open(tmp, "wb") as f:
        write(f)


# --------------------------------------------------------------------------- binvox

def _read_binvox(path: Path) -> np.ndarray:
    """Decode a binvox file into our [a0=up(y), a1=z, a2=x] frame (see module doc)."""
    data = path.read_bytes()
    pos, header = 0, []
    while True:
        end = data.find(b"\n", pos)
        if end < 0 or len(header) >= _BINVOX_MAX_HEADER_LINES:
            raise InputError(f"{path}: expected a binvox header ending in 'data', got "
                             f"{len(header)} header line(s) and no 'data' line")
        line = data[pos:end].strip()
        pos = end + 1
        header.append(line)
        if line == b"data":
            break
    if header[0] != b"#binvox 1":
        raise InputError(f"{path}: expected first line '#binvox 1', got {header[0][:40]!r}")
    dims = None
    for line in header[1:-1]:
        fields = line.split()
        if fields and fields[0] == b"dim":
            try:
                dims = tuple(int(v) for v in fields[1:])
            except ValueError:
                dims = ()
            if len(dims) != 3 or min(dims) <= 0:
                raise InputError(f"{path}: expected 'dim' with 3 positive integers, got {line!r}")
    if dims is None:
        raise InputError(f"{path}: expected a 'dim' line in the binvox header, got none")
    payload = np.frombuffer(data, dtype=np.uint8, offset=pos)
    if payload.size % 2:
        raise InputError(f"{path}: expected (value, count) byte pairs, got an odd "
                         f"{payload.size} data bytes (truncated?)")
    values, counts = payload[0::2], payload[1::2].astype(np.int64)
    expected, got = int(np.prod(dims)), int(counts.sum())
    if got != expected:
        raise InputError(f"{path}: expected {expected} voxels for dim {dims}, run lengths "
                         f"give {got} (truncated or corrupt)")
    if values.size and values.max() > 1:
        raise InputError(f"{path}: expected run values 0 or 1, got {int(values.max())}")
    # 'dim' is read as the shape of the stored (x, z, y) array; cubes make this moot.
    raw = np.repeat(values.astype(bool), counts).reshape(dims)
    return np.ascontiguousarray(raw.transpose(2, 1, 0))


def save_binvox(path: str | os.PathLike, voxels: Any, *,
                translate: tuple[float, float, float] = (0.0, 0.0, 0.0),
                scale: float = 1.0) -> None:
    """Write a grid in our frame as a binvox file (atomically).

    The stored array is ``voxels.transpose(2, 1, 0)``, i.e. binvox ``(x, z, y)`` =
    ``(a2, a1, a0)``, so :func:`load_voxels` returns the same grid (module doc).

    Args:
        path: destination ``.binvox`` file.
        voxels: (D, H, W) bool (or numeric, see :func:`load_voxels` for occupancy).
        translate: binvox ``translate`` header field (metadata only).
        scale: binvox ``scale`` header field (metadata only).

    Raises:
        ShapeError: ``voxels`` is not a non-empty 3-D grid.
    """
    occ = _occupancy(voxels)
    if 0 in occ.shape:
        raise ShapeError(f"voxels: expected a non-empty grid, got shape {occ.shape}")
    raw = occ.transpose(2, 1, 0)
    flat = np.ascontiguousarray(raw).ravel().astype(np.uint8)
    starts = np.concatenate([[0], np.flatnonzero(np.diff(flat)) + 1])
    lengths = np.diff(np.concatenate([starts, [flat.size]]))
    # A count byte holds at most 255: split longer runs into 255-pieces plus a remainder.
    pieces = (lengths + 254) // 255
    run_values = np.repeat(flat[starts], pieces)
    run_counts = np.full(int(pieces.sum()), 255, dtype=np.int64)
    run_counts[np.cumsum(pieces) - 1] = lengths - 255 * (pieces - 1)
    body = np.empty(2 * run_values.size, dtype=np.uint8)
    body[0::2], body[1::2] = run_values, run_counts
    header = (f"#binvox 1\ndim {raw.shape[0]} {raw.shape[1]} {raw.shape[2]}\n"
              f"translate {translate[0]} {translate[1]} {translate[2]}\n"
              f"scale {scale}\ndata\n").encode("ascii")
    _atomic_write(Path(path), lambda f: (f.write(header), f.write(body.tobytes())))


# --------------------------------------------------------------------------- npz / npy / mat

def _read_npz(path: Path, key: str | None) -> np.ndarray:
    key = NPZ_VOXEL_KEY if key is None else key
    try:
        with np.load(path, allow_pickle=False) as npz:
            if not hasattr(npz, "files"):
                raise InputError(f"{path}: expected an npz archive, got a plain npy array")
            if key not in npz.files:
                raise InputError(f"{path}: expected an array named {key!r}, got keys "
                                 f"{sorted(npz.files)}")
            return npz[key]
    except Img2ProgError:
        raise
    except Exception as exc:  # zip, zlib and header errors all mean the same to a user
        raise InputError(f"{path}: expected a readable npz archive, got "
                         f"{type(exc).__name__}: {exc}") from exc


def _read_npy(path: Path) -> np.ndarray:
    try:
        arr = np.load(path, allow_pickle=False)
    except Exception as exc:
        raise InputError(f"{path}: expected a readable npy array, got "
                         f"{type(exc).__name__}: {exc}") from exc
    if not isinstance(arr, np.ndarray):
        raise InputError(f"{path}: expected a single npy array, got {type(arr).__name__}")
    return arr


def _read_mat(path: Path, key: str | None) -> np.ndarray:
    """Read a Pix3D voxel.mat and rotate it to [a0=z up, a1=-y (back), a2=x]."""
    import scipy.io

    key = PIX3D_VOXEL_KEY if key is None else key
    try:
        mat = scipy.io.loadmat(path)
    except Exception as exc:  # scipy raises ValueError/TypeError/OSError/... for bad files
        raise InputError(f"{path}: expected a readable MATLAB (v5) file, got "
                         f"{type(exc).__name__}: {exc}") from exc
    if key not in mat:
        names = sorted(k for k in mat if not k.startswith("__"))
        raise InputError(f"{path}: expected a variable named {key!r}, got {names}")
    raw = _file_grid(mat[key], path)
    return np.ascontiguousarray(raw.transpose(2, 1, 0)[:, ::-1, :])


# --------------------------------------------------------------------------- public I/O

def load_voxels(path: str | os.PathLike, *, key: str | None = None, stack: bool = False) -> np.ndarray:
    """Load an occupancy grid, in our frame (a0 up, back toward +a1; module doc).

    Args:
        path: ``.npz`` (array ``key``, default ``"voxels"``), ``.npy``, ``.binvox`` or
            Pix3D ``.mat`` (variable ``key``, default ``"voxel"``).
        key: array/variable name for ``.npz`` and ``.mat``; ignored otherwise.
        stack: also accept a stack ``(n, D, H, W)`` in ``.npz`` / ``.npy`` (as
            ``img2prog execute`` and ``img2prog sample`` write for several shapes).

    Returns:
        voxels: (D, H, W) bool, or (n, D, H, W) for a stack.  Integer data is occupied where non-zero, float data
        where ``>= IOU_THRESHOLD``.

    Raises:
        InputError: missing, empty, truncated or corrupt file, unknown extension, a
            missing key, or an array that is not a non-empty 3-D grid.
    """
    p = Path(path)
    ext = p.suffix.lower()
    if ext not in _READ_EXTS:
        raise InputError(f"{p}: expected a voxel file with extension in {list(_READ_EXTS)}, "
                         f"got {ext or 'no extension'!r}")
    if not p.is_file():
        raise InputError(f"{p}: expected an existing voxel file, got no such file")
    if p.stat().st_size == 0:
        raise InputError(f"{p}: expected a {ext} voxel file, got an empty file")
    if ext == ".npz":
        return _file_grid(_read_npz(p, key), p, stack)
    if ext == ".npy":
        return _file_grid(_read_npy(p), p, stack)
    if ext == ".binvox":
        return _file_grid(_read_binvox(p), p)
    return _read_mat(p, key)


def save_voxels(path: str | os.PathLike, voxels: Any) -> None:
    """Save a grid as ``.npz`` (compressed, key ``voxels``), ``.npy`` or ``.binvox``.

    The write is atomic: a temp file in the destination folder, then ``os.replace``.

    Args:
        path: destination; the extension picks the format.
        voxels: (D, H, W) bool (or numeric, made bool as in :func:`load_voxels`), or a
            stack (n, D, H, W) for ``.npz`` / ``.npy``.

    Raises:
        InputError: unsupported extension.
        ShapeError: ``voxels`` is not a non-empty 3-D grid.
    """
    p = Path(path)
    ext = p.suffix.lower()
    if ext not in _WRITE_EXTS:
        raise InputError(f"{p}: expected an extension in {list(_WRITE_EXTS)} to save voxels, "
                         f"got {ext or 'no extension'!r}")
    occ = _occupancy(voxels, stack=ext != ".binvox")
    if 0 in occ.shape:
        raise ShapeError(f"voxels: expected a non-empty grid, got shape {occ.shape}")
    if ext == ".binvox":
        save_binvox(p, occ)
    elif ext == ".npz":
        _atomic_write(p, lambda f: np.savez_compressed(f, **{NPZ_VOXEL_KEY: occ}))
    else:
        _atomic_write(p, lambda f: np.save(f, occ, allow_pickle=False))


# --------------------------------------------------------------------------- resampling

def downsample(voxels: Any, size: int = GRID_SIZE) -> np.ndarray:
    """Max-pool a cubic grid to ``size``^3 (a block with any occupied voxel is occupied).

    Only whole blocks are pooled: the side must be a multiple of ``size``.  Other
    sizes raise instead of being padded or cropped, since either would move the
    shape; use :func:`normalize_to_frame` for those.

    Args:
        voxels: (N, N, N) bool or numeric with ``N % size == 0``.
        size: output side.

    Returns:
        (size, size, size), bool for bool input, else the block maximum (same dtype).

    Raises:
        ShapeError: not a cube, or its side is not a multiple of ``size``.
    """
    arr = np.asarray(voxels)
    if size < 1:
        raise Img2ProgError(f"downsample: expected size >= 1, got {size}")
    if arr.ndim != 3 or len(set(arr.shape)) != 1 or arr.shape[0] % size or arr.shape[0] == 0:
        raise ShapeError(f"voxels: expected a cube (N, N, N) with N a multiple of {size} "
                         f"(use normalize_to_frame otherwise), got shape {arr.shape}")
    f = arr.shape[0] // size
    return arr.reshape(size, f, size, f, size, f).max(axis=(1, 3, 5))


def _resample_axis_max(occ: np.ndarray, axis: int, n_out: int) -> np.ndarray:
    """Area-max resample of a bool grid along one axis to ``n_out`` cells.

    Output cell i covers source cells [i r, (i + 1) r) with r = n_in / n_out and is
    occupied if any source cell it touches is, so thin parts never vanish.
    """
    n_in = occ.shape[axis]
    r = n_in / n_out
    i = np.arange(n_out)
    starts = np.floor(i * r + 1e-9).astype(np.int64)
    ends = np.ceil((i + 1) * r - 1e-9).astype(np.int64)
    ends = np.clip(np.maximum(ends, starts + 1), 1, n_in)
    # Occupied count of [start, end) = C[end] - C[start] on the zero-led cumulative sum.
    csum = np.cumsum(occ, axis=axis, dtype=np.int64)
    pad = [(0, 0)] * occ.ndim
    pad[axis] = (1, 0)
    csum = np.pad(csum, pad)
    return (np.take(csum, ends, axis=axis) - np.take(csum, starts, axis=axis)) > 0


def frame_box(occ: np.ndarray, *, size: int = GRID_SIZE,
              longest: int = FRAME_LONGEST_SIDE) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Where :func:`normalize_to_frame` puts a non-empty bool grid: ``(lo, ext, n_out,
    start)``, all (3,) int64: the occupied box starts at index ``lo`` with extent
    ``ext``; it becomes ``n_out`` voxels starting at ``start`` in the output.  So a
    continuous point ``x`` of the input (voxel ``i`` spans ``[i, i + 1)``) lands at
    ``start + (x - lo) * n_out / ext`` (per axis): what meshes of a real shape use to
    match its voxels (:mod:`img2prog.render.pix3d`)."""
    idx = np.argwhere(occ)
    lo, hi = idx.min(axis=0), idx.max(axis=0)
    ext = hi - lo + 1
    n_out = np.maximum(1, np.floor(ext * longest / ext.max() + 0.5).astype(np.int64))
    return lo, ext, n_out, (size - n_out) // 2


def normalize_to_frame(voxels: Any, *, size: int = GRID_SIZE, longest: int = FRAME_LONGEST_SIDE,
                       margin: int = FRAME_MARGIN) -> np.ndarray:
    """Bring a real shape into the program frame (the reference's ShapeNet voxelisation).

    Crops to the occupied bounding box, scales uniformly so that the longest side spans
    ``longest`` voxels (the others ``round(side * longest / max_side)``, at least 1),
    resamples by area-max (an output voxel is occupied if any source voxel it covers is,
    so one-voxel legs survive), and centres the box: it starts at ``(size - extent) // 2``
    on each axis, so its centre is at the grid centre, or half a voxel toward index 0 for
    an odd extent.  Axes are not permuted: a0 stays up.

    Args:
        voxels: (D, H, W) bool or numeric (occupancy as in :func:`load_voxels`).
        size: output side.
        longest: voxels spanned by the longest side.
        margin: minimum free voxels on each side; ``longest + 2 * margin <= size``.

    Returns:
        (size, size, size) bool.

    Raises:
        ShapeError: not a 3-D grid, or no occupied voxel.
        Img2ProgError: inconsistent ``size`` / ``longest`` / ``margin``.
    """
    if longest < 1 or margin < 0 or longest + 2 * margin > size:
        raise Img2ProgError(f"normalize_to_frame: expected longest >= 1, margin >= 0 and "
                            f"longest + 2 * margin <= size, got longest={longest}, "
                            f"margin={margin}, size={size}")
    occ = _occupancy(voxels)
    if not occ.any():
        raise ShapeError(f"voxels: expected at least one occupied voxel, got an empty grid "
                         f"of shape {occ.shape}")
    lo, ext, n_out, s = frame_box(occ, size=size, longest=longest)
    crop = occ[lo[0]:lo[0] + ext[0], lo[1]:lo[1] + ext[1], lo[2]:lo[2] + ext[2]]
    for axis in range(3):
        crop = _resample_axis_max(crop, axis, int(n_out[axis]))
    out = np.zeros((size, size, size), dtype=bool)
    out[s[0]:s[0] + n_out[0], s[1]:s[1] + n_out[1], s[2]:s[2] + n_out[2]] = crop
    return out


def load_shape(path: str | os.PathLike) -> np.ndarray:
    """Load a shape ready for the generator: (32, 32, 32) bool in the program frame.

    Policy: a Pix3D ``.mat`` always goes through :func:`normalize_to_frame` (after its
    fixed rotation, module doc); ``.npz`` / ``.npy`` / ``.binvox`` grids that are already
    32^3 are used as they are (assumed to be in the frame); any other size is normalised
    (crop, longest side 24, centred) rather than max-pooled, since pooling a 128^3
    ShapeNet grid would give a 32-long shape, not the 24-long frame.

    Args:
        path: a file :func:`load_voxels` reads.

    Returns:
        voxels: (32, 32, 32) bool, indexed [a0 up, a1 toward the back, a2].

    Raises:
        InputError: unreadable file (see :func:`load_voxels`).
        ShapeError: a grid to normalise that is empty (message names the file).
    """
    p = Path(path)
    vox = load_voxels(p)
    if p.suffix.lower() != ".mat" and vox.shape == (GRID_SIZE,) * 3:
        return vox
    try:
        return normalize_to_frame(vox)
    except ShapeError as exc:
        raise ShapeError(f"{p}: {exc}") from exc


# --------------------------------------------------------------------------- pix3d.json

@dataclasses.dataclass(frozen=True, eq=False)
class Pix3DEntry:
    """One annotation of Pix3D's ``pix3d.json`` (Pix3D, CC BY 4.0), paths resolved.

    Attributes:
        img, mask, model, voxel: absolute paths (``model``/``voxel`` are None if null).
        category: e.g. ``"chair"``.
        img_size: (width, height) of the photo in pixels.
        bbox: (x0, y0, x1, y1) of the object in pixels.
        keypoints_3d: path of ``3d_keypoints.txt`` or None.
        rot_mat: (3, 3) float, model -> camera rotation, or None when unknown.
        trans_mat: (3,) float, model -> camera translation, or None.
        focal_length: in mm (32 mm sensor width), or None.
        cam_position: (3,) float, camera position in the model frame, or None.
        inplane_rotation: radians, or None.
        truncated, occluded, slightly_occluded: flags, or None.
        raw: the entry as read from the json (every other field, e.g. 2d_keypoints).
    """

    img: Path
    mask: Path
    category: str
    model: Path | None
    voxel: Path | None
    img_size: tuple[int, int]
    bbox: tuple[float, float, float, float]
    keypoints_3d: Path | None = None
    rot_mat: np.ndarray | None = None
    trans_mat: np.ndarray | None = None
    focal_length: float | None = None
    cam_position: np.ndarray | None = None
    inplane_rotation: float | None = None
    truncated: bool | None = None
    occluded: bool | None = None
    slightly_occluded: bool | None = None
    raw: dict = dataclasses.field(default_factory=dict)


_PIX3D_REQUIRED = ("img", "mask", "category", "model", "voxel", "img_size", "bbox")


def _pix3d_entry(e: Any, i: int, base: Path, src: Path) -> Pix3DEntry:
    where = f"{src}: entry {i}"
    if not isinstance(e, dict):
        raise InputError(f"{where}: expected an object, got {type(e).__name__}")
    missing = [k for k in _PIX3D_REQUIRED if k not in e]
    if missing:
        raise InputError(f"{where}: expected keys {list(_PIX3D_REQUIRED)}, missing {missing}")

    def path(k: str) -> Path | None:
        v = e.get(k)
        if v is None:
            return None
        if not isinstance(v, str):
            raise InputError(f"{where}: expected {k!r} to be a path string, got {v!r}")
        return Path(os.path.abspath(base / v))  # normalised, symlinks kept

    def array(k: str, shape: tuple[int, ...]) -> np.ndarray | None:
        if e.get(k) is None:
            return None
        try:
            a = np.asarray(e[k], dtype=np.float64)
        except (TypeError, ValueError):
            a = None
        if a is None or a.shape != shape:
            raise InputError(f"{where}: expected {k!r} of shape {shape}, got {e[k]!r}"[:300])
        return a

    def number(k: str) -> float | None:
        v = e.get(k)
        if v is None:
            return None
        if isinstance(v, bool) or not isinstance(v, (int, float)):
            raise InputError(f"{where}: expected {k!r} to be a number, got {v!r}")
        return float(v)

    def flag(k: str) -> bool | None:
        v = e.get(k)
        if v is not None and not isinstance(v, bool):
            raise InputError(f"{where}: expected {k!r} to be true/false, got {v!r}")
        return v

    size, bbox = e["img_size"], e["bbox"]
    if not (isinstance(size, list) and len(size) == 2 and all(isinstance(v, int) for v in size)):
        raise InputError(f"{where}: expected 'img_size' [width, height], got {size!r}")
    if not (isinstance(bbox, list) and len(bbox) == 4
            and all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in bbox)):
        raise InputError(f"{where}: expected 'bbox' [x0, y0, x1, y1], got {bbox!r}")
    if not isinstance(e["category"], str):
        raise InputError(f"{where}: expected 'category' to be a string, got {e['category']!r}")
    img, mask = path("img"), path("mask")
    if img is None or mask is None:
        raise InputError(f"{where}: expected 'img' and 'mask' paths, got null")
    return Pix3DEntry(
        img=img, mask=mask, category=e["category"], model=path("model"), voxel=path("voxel"),
        img_size=(size[0], size[1]), bbox=tuple(bbox), keypoints_3d=path("3d_keypoints"),
        rot_mat=array("rot_mat", (3, 3)), trans_mat=array("trans_mat", (3,)),
        focal_length=number("focal_length"), cam_position=array("cam_position", (3,)),
        inplane_rotation=number("inplane_rotation"), truncated=flag("truncated"),
        occluded=flag("occluded"), slightly_occluded=flag("slightly_occluded"), raw=dict(e),
    )


def load_pix3d_entries(json_path: str | os.PathLike, *,
                       root: str | os.PathLike | None = None) -> list[Pix3DEntry]:
    """Read Pix3D's ``pix3d.json`` (Pix3D, CC BY 4.0).

    Entries without pose fields (``rot_mat``, ``trans_mat``, ``focal_length``,
    ``cam_position``, ``inplane_rotation``, flags) load with those fields set to None.

    Args:
        json_path: the json file (a list of entries).
        root: folder the entries' relative paths start from; default the json's folder.

    Returns:
        One :class:`Pix3DEntry` per entry, in file order, with absolute paths.

    Raises:
        InputError: unreadable or malformed json (``file:line:col``), or an entry that
            lacks a required key or holds a value of the wrong kind.
    """
    p = Path(json_path)
    try:
        text = p.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise InputError(f"{p}: expected a readable UTF-8 json file, got "
                         f"{type(exc).__name__}: {exc}") from exc
    try:
        data = json.loads(text)
    except json.JSONDecodeError as exc:
        raise InputError(f"{p}:{exc.lineno}:{exc.colno}: malformed json: {exc.msg}") from exc
    if not isinstance(data, list):
        raise InputError(f"{p}: expected a json list of entries, got {type(data).__name__}")
    base = Path(root) if root is not None else p.parent
    return [_pix3d_entry(e, i, base, p) for i, e in enumerate(data)]
