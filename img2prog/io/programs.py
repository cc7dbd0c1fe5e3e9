"""Program files by extension: ``.prog`` (text, one program), ``.jsonl`` (one program a
line, with metadata) and ``.npy`` (the reference's integer labels: flat ``(20, 8)`` /
``(N, 20, 8)`` rows or blocks ``(10, 3, 8)`` / ``(N, 10, 3, 8)``)."""
from __future__ import annotations

import io
import os
from pathlib import Path

import numpy as np

from img2prog.core import constants as C
from img2prog.core.errors import Img2ProgError, InputError
from img2prog.dsl.program import Program

PROGRAM_EXTS = (".prog", ".jsonl", ".npy")


def _read_text(path: Path) -> str:
    try:
        return path.read_text()
    except FileNotFoundError:
        raise InputError(f"{path}: no such file") from None
    except (OSError, UnicodeDecodeError) as e:
        raise InputError(f"{path}: cannot read as text ({e.__class__.__name__})") from None


def load_programs(path: str | os.PathLike) -> list[tuple[Program, dict]]:
    """Read programs from a file, by extension -> [(program, metadata)]."""
    from img2prog.dsl.encoding import from_blocks, from_labels
    from img2prog.dsl.jsonio import read_jsonl
    from img2prog.dsl.text import parse_program

    path = Path(path)
    ext = path.suffix.lower()
    if ext not in PROGRAM_EXTS:
        raise InputError(f"{path}: unknown program format {ext or '(none)'!r}: expected one of {', '.join(PROGRAM_EXTS)}")
    if ext == ".prog":
        return [(parse_program(_read_text(path), source=str(path)), {})]
    if ext == ".jsonl":
        if not path.is_file():
            raise InputError(f"{path}: no such file")
        return read_jsonl(path)
    try:
        arr = np.load(path, allow_pickle=False)
    except FileNotFoundError:
        raise InputError(f"{path}: no such file") from None
    except (OSError, ValueError, EOFError) as e:
        raise InputError(f"{path}: not a readable .npy array ({e})") from None
    if not np.issubdtype(arr.dtype, np.number):
        raise InputError(f"{path}: expected a numeric label array, got dtype {arr.dtype}")
    blocks_shape = (C.NUM_STEPS, C.ROW_WIDTH)
    try:
        if arr.ndim == 2 and arr.shape[1] == C.ROW_WIDTH:
            return [(from_labels(arr), {})]
        if arr.ndim == 3 and arr.shape[1:] == blocks_shape:
            return [(from_blocks(arr, strict=True), {})]
        if arr.ndim == 3 and arr.shape[2] == C.ROW_WIDTH:
            return [(from_labels(a), {"index": i}) for i, a in enumerate(arr)]
        if arr.ndim == 4 and arr.shape[2:] == blocks_shape:
            return [(from_blocks(a, strict=True), {"index": i}) for i, a in enumerate(arr)]
    except Img2ProgError as e:
        raise InputError(f"{path}: {e}") from None
    raise InputError(f"{path}: expected labels (N, R, 8) or blocks (N, K, 3, 8), got shape {arr.shape}")


def save_programs(path: str | os.PathLike, items, *, form: str = "labels") -> None:
    """Write programs by extension (atomically).  ``.npy`` stores flat labels
    ``(N, 20, 8)`` (``form="labels"``) or blocks ``(N, 10, 3, 8)`` (``form="blocks"``)."""
    from img2prog.dsl.encoding import to_blocks, to_labels
    from img2prog.dsl.jsonio import write_jsonl
    from img2prog.dsl.text import format_program
    from img2prog.io.atomic import atomic_write_bytes, atomic_write_text

    path = Path(path)
    items = [it if isinstance(it, tuple) and len(it) == 2 and isinstance(it[1], dict) else (it, {}) for it in items]
    ext = path.suffix.lower()
    if ext == ".prog":
        if len(items) != 1:
            raise InputError(f"{path}: a .prog file holds one program, got {len(items)}; use .jsonl")
        atomic_write_text(path, format_program(items[0][0]) + "\n")
    elif ext == ".jsonl":
        write_jsonl(path, items)
    elif ext == ".npy":
        enc = {"labels": to_labels, "blocks": to_blocks}[form]
        arr = np.stack([enc(p) for p, _ in items]) if items else np.zeros((0, C.MAX_ROWS, C.ROW_WIDTH), np.int64)
        buf = io.BytesIO()
        np.save(buf, arr)
        atomic_write_bytes(path, buf.getvalue())
    else:
        raise InputError(f"{path}: unknown program format {ext or '(none)'!r}: expected one of {', '.join(PROGRAM_EXTS)}")
