"""What ``img2prog serve`` opens: a template, a program file, or a result folder.

A :class:`Session` is read once, when the server starts, so that a missing or
malformed input fails there (one line, exit code 2) and not in the page:

* nothing: one template program per category (the chair first), to play with;
* a program file (``.prog``, ``.jsonl``, ``.npy``): its programs;
* an ``img2prog photo`` folder (``program.prog`` beside ``raw.npz`` / ``info.json``):
  its program, the photo's crop (a panel of ``summary.png``, which is all
  ``write_photo`` keeps of the photo) and the raw voxels' mesh, to compare;
* an ``img2prog infer`` folder (``<name>.prog`` files, else ``programs.jsonl``):
  its programs, each with its ``<name>.png`` (input | execution) when there.
"""
from __future__ import annotations

import io
import json
import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from img2prog.core.errors import InputError

__all__ = ["Session", "load_session", "summary_crop_box", "TEMPLATE_CATEGORIES"]

TEMPLATE_CATEGORIES = ("chair", "table", "bench", "bed", "sofa", "cabinet")
"""The templates offered without RESULT_DIR, in the picker's order (the chair opens)."""

_SUMMARY_COLS, _SUMMARY_PAD = 7, 8  # summary_picture's render_grid layout (completion/photo.py)


@dataclass
class Session:
    """The programs a page edits and the references shown beside them.

    ``programs`` holds ``{"name", "text", "picture"}`` (``picture``: a key of
    ``images`` or None); ``images`` maps a key to PNG bytes or a file; ``raw`` is
    the photo's raw voxels as (32, 32, 32) bool, or None."""

    kind: str
    title: str
    programs: list[dict]
    source: str | None = None
    images: dict[str, bytes | Path] = field(default_factory=dict)
    raw: np.ndarray | None = None
    info: dict = field(default_factory=dict)

    def to_json(self) -> dict:
        """The page's view of the session (no file paths beyond the source's name)."""
        photo = None
        if self.kind == "photo":
            photo = {"crop": "/api/image/crop" if "crop" in self.images else None,
                     "summary": "/api/image/summary" if "summary" in self.images else None,
                     "raw": "/api/raw" if self.raw is not None else None, **self.info}
        return {"kind": self.kind, "title": self.title, "source": self.source, "photo": photo,
                "programs": [{"name": p["name"], "text": p["text"],
                              "picture": None if p["picture"] is None else f"/api/image/{p['picture']}"}
                             for p in self.programs]}


def _entry(name: str, text: str, picture: str | None = None) -> dict:
    return {"name": name, "text": text if text.endswith("\n") else text + "\n", "picture": picture}


def _checked_text(path: Path) -> str:
    """A ``.prog`` file's own text (comments kept), parsed once so that a bad one fails at start."""
    from img2prog.dsl.text import parse_program

    try:
        text = path.read_text()
    except (OSError, UnicodeDecodeError) as e:
        raise InputError(f"{path}: cannot read as text ({e.__class__.__name__})") from None
    parse_program(text, source=str(path))
    return text


def template_session() -> Session:
    """One sampled template program per category (seed 0), the chair first."""
    from img2prog.data.sampling import sample_programs
    from img2prog.dsl.text import format_program

    progs = [_entry(f"template {c}", format_program(sample_programs(c, 1, seed=0)[0][0]))
             for c in TEMPLATE_CATEGORIES]
    return Session("template", "template programs", progs)


def _program_name(meta: dict, index: int) -> str:
    for key in ("name", "id"):
        if meta.get(key) not in (None, ""):
            return str(meta[key])
    return f"#{index}"


def file_session(path: Path) -> Session:
    """The programs of one program file (``.prog`` text kept as written)."""
    from img2prog.dsl.text import format_program
    from img2prog.io.programs import load_programs

    if path.suffix.lower() == ".prog":
        progs = [_entry(path.stem, _checked_text(path))]
    else:
        items = load_programs(path)
        if not items:
            raise InputError(f"{path}: holds no program")
        progs = [_entry(_program_name(meta, i), format_program(p)) for i, (p, meta) in enumerate(items)]
    return Session("program" if len(progs) == 1 else "programs", path.name, progs, source=str(path))


def summary_crop_box(width: int, height: int, *, cols: int = _SUMMARY_COLS,
                     pad: int = _SUMMARY_PAD) -> tuple[int, int, int, int] | None:
    """(left, top, right, bottom) of the first panel (the photo's crop) of a ``summary.png``
    of ``width`` x ``height``, or None when the picture is not laid out as
    ``summary_picture`` lays it (one row of ``cols`` square tiles under a title band).

    Example:
        >>> summary_crop_box(8 + 7 * (256 + 8), 8 + 19 + 256 + 8)
        (8, 27, 264, 283)
        >>> summary_crop_box(640, 480) is None
        True
    """
    tile, rest = divmod(width - pad, cols)
    tile -= pad
    band = height - 2 * pad - tile
    if rest or tile <= 0 or not 0 <= band <= tile:
        return None
    return pad, pad + band, pad + tile, pad + band + tile


def _crop_png(summary: Path) -> bytes | None:
    """The photo's crop cut out of a summary picture as PNG bytes, or None when it has
    another layout or cannot be read (the page then shows the whole summary)."""
    from PIL import Image

    try:
        with Image.open(summary) as im:
            box = summary_crop_box(*im.size)
            if box is None:
                return None
            buf = io.BytesIO()
            im.convert("RGB").crop(box).save(buf, format="PNG")
    except OSError:
        return None
    return buf.getvalue()


def _raw_voxels(path: Path) -> np.ndarray | None:
    """A photo result's raw voxels: ``voxels`` (bool), else ``prob`` >= 0.5; None when empty."""
    try:
        with np.load(path, allow_pickle=False) as z:
            key = next((k for k in ("voxels", "prob") if k in z.files), None)
            vox = None if key is None else np.asarray(z[key]) >= 0.5
            names = ", ".join(z.files) or "none"
    except (OSError, ValueError, EOFError, AttributeError) as e:  # AttributeError: a bare .npy array
        raise InputError(f"{path}: not a readable .npz ({e.__class__.__name__})") from None
    if vox is None:
        raise InputError(f"{path}: expected an array `voxels` or `prob`, got {names}")
    if vox.ndim != 3:
        raise InputError(f"{path}: expected a (D, H, W) grid, got shape {vox.shape}")
    return vox if vox.any() else None


def _read_info(path: Path) -> dict:
    if not path.is_file():
        return {}
    try:
        info = json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as e:
        raise InputError(f"{path}: not readable JSON ({e.__class__.__name__})") from None
    return info if isinstance(info, dict) else {}


def photo_session(folder: Path) -> Session:
    """An ``img2prog photo`` folder: its program, the photo's crop and summary, the raw voxels."""
    info = _read_info(folder / "info.json")
    images: dict[str, bytes | Path] = {}
    summary = folder / "summary.png"
    if summary.is_file():
        images["summary"] = summary
        crop = _crop_png(summary)
        if crop is not None:
            images["crop"] = crop
    raw = _raw_voxels(folder / "raw.npz") if (folder / "raw.npz").is_file() else None
    keep = {"name": info.get("name"), "mask_source": info.get("mask_source"),
            "voxels_on": info.get("voxels_on"), "silhouette_iou": (info.get("evidence") or {}).get("silhouette_iou")}
    title = str(info.get("name") or folder.name)
    progs = [_entry(title, _checked_text(folder / "program.prog"))]
    return Session("photo", title, progs, source=str(folder), images=images, raw=raw,
                   info={k: v for k, v in keep.items() if v is not None})


def folder_session(folder: Path) -> Session:
    """An ``img2prog infer`` folder (or any folder of ``.prog`` files, else a ``programs.jsonl``)."""
    files = sorted(folder.rglob("*.prog"))
    if not files:
        if (folder / "programs.jsonl").is_file():
            return file_session(folder / "programs.jsonl")
        raise InputError(f"{folder}: no program.prog, *.prog or programs.jsonl here "
                         "(expected an `img2prog photo` or `img2prog infer` result, or a program file)")
    progs, images = [], {}
    for i, f in enumerate(files):
        name = f.relative_to(folder).with_suffix("").as_posix()
        picture = f.with_suffix(".png")
        key = None
        if picture.is_file():
            key = f"p{i}"
            images[key] = picture
        progs.append(_entry(name, _checked_text(f), key))
    kind = "program" if len(progs) == 1 else "programs"
    return Session(kind, folder.name or str(folder), progs, source=str(folder), images=images)


def is_photo_folder(folder: Path) -> bool:
    """``program.prog`` beside what ``write_photo`` writes with it."""
    return (folder / "program.prog").is_file() and any(
        (folder / n).is_file() for n in ("raw.npz", "info.json", "summary.png"))


def load_session(path: str | os.PathLike | None) -> Session:
    """The session for RESULT_DIR (None: the templates).  Raises :class:`InputError` for
    a missing path or a folder without programs, and the parser's line:col error for
    a malformed program file."""
    if path is None:
        return template_session()
    p = Path(path)
    if not p.exists():
        raise InputError(f"{p}: no such file or folder")
    if p.is_file():
        return file_session(p)
    if is_photo_folder(p):
        return photo_session(p)
    if (p / "program.prog").is_file():
        return file_session(p / "program.prog")
    return folder_session(p)
