"""Rendered training sets: template programs -> pictures, depth, normals, masks, voxels.

What a **sample** is: one view of one program.  A set of ``--count N`` programs per
category, ``C`` categories and ``--views V`` holds ``N * C * V`` samples.  The look is
a named style (:mod:`img2prog.render.styles`: ``flat``, the default, or ``photo``);
with ``pix3d`` the shapes are Pix3D train-half models instead of programs
(:mod:`img2prog.render.pix3d`: up to N per category, no ``program.prog``; Pix3D: Sun et
al., CVPR 2018, CC BY 4.0).

Layout of a set folder (all files written to a temporary name, then renamed)::

    dataset.json                    what the set is (config, format, conventions)
    index.jsonl                     one sample a line (or index-I-of-K.jsonl per shard
                                    until every shard is done; then they are merged)
    <category>/<i:06d>/             one folder per program (i = sample index of the
                                    category, as in ``img2prog sample``)
        program.prog                the program text (img2prog.dsl.text.format_program)
        voxels.npy                  (32, 32, 32) bool, canonical program frame, a0 up
        view_voxels.npy             (V, 32, 32, 32) bool, the same shape in each view's frame
        meta.json                   template, materials, and per view: camera (K,
                                    extrinsics_cv, pose_gl, view_rotation, angles),
                                    lights, background; written last (= done)
        vNN_rgb.png                 (S, S, 3) uint8 sRGB, the object over a background
        vNN_depth.png               (S, S) uint16, linear camera z / depth_scale, 0 = background
        vNN_normal.png              (S, S, 3) uint8 (n + 1) / 2 * 255, OpenGL camera frame,
                                    background (128, 128, 128)
        vNN_mask.png                (S, S) uint8 255 = object (exactly depth > 0)

Determinism: program ``i`` of a category is ``sample_at(category, i, seed=seed)``;
its materials come from ``default_rng([seed, c, i, 1, *tag])`` and view ``v`` (camera,
lights, background, degradations) from ``default_rng([seed, c, i, 2, v, *tag])``, where
``c`` is the category's position in :data:`img2prog.data.sampling.CATEGORIES` and
``tag`` is empty for the flat style, ``[style.stream]`` for another, then ``1000``
(:data:`PIX3D_STREAM`) appended for a Pix3D set.
So every file depends only on (seed, category, i, v, size, options) -- not on
workers, shards, order or the other categories -- and the same seed gives
byte-identical files on one machine (PNG and .npy encodings hold no timestamps;
the rasteriser is deterministic).

Sharding: programs are numbered ``g = i * C + c`` (categories interleaved, in the
order given); shard ``I/K`` renders the ``g`` with ``g % K == I``.  Sample ids are
``g * V + v``.  Resuming: a program whose ``meta.json`` exists with all its files is
skipped; any other is rendered again from scratch (same bytes).
"""
from __future__ import annotations

import io
import json
import os
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import KW_ONLY, asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np

from img2prog.core import constants as C
from img2prog.core.errors import Img2ProgError, InputError
from img2prog.io.atomic import atomic_write_bytes, atomic_write_text, ensure_folder

__all__ = ["RenderSetConfig", "write_render_set", "render_program_views", "program_units",
           "shard_units", "parse_shard", "sample_files", "read_index", "contact_sheet",
           "depth_to_rgb", "DATASET_FILE", "INDEX_FILE"]

DATASET_FILE = "dataset.json"
INDEX_FILE = "index.jsonl"
MAPS = ("rgb", "depth", "normal", "mask")
_MAX_SIZE = 1024
_MIN_SIZE = 16
PIX3D_STREAM = 1000
"""Appended to the random streams' keys of a Pix3D set (after the style's ``stream``)."""


@dataclass(frozen=True)
class RenderSetConfig:
    """What a rendered set holds; a resumed or sharded run must ask for the same set."""

    categories: tuple[str, ...]
    count: int
    views: int = 5
    size: int | None = None
    seed: int = 0
    jitter: bool = False
    backgrounds: tuple[str, ...] = ("plain", "gradient", "photo", "texture")
    _: KW_ONLY
    style: str = "flat"
    pix3d: str | None = None
    pix3d_models: tuple[str, ...] | None = None
    pix3d_half: str = "train"  # "test": a set to evaluate on only (every trainer refuses it)

    def __post_init__(self):
        from img2prog.data.sampling import CATEGORIES
        from img2prog.render.scene import BACKGROUND_KINDS
        from img2prog.render.styles import get_style

        style = get_style(self.style)
        object.__setattr__(self, "style", style.name)
        if self.size is None:
            object.__setattr__(self, "size", style.size)

        cats = tuple(self.categories)
        if not cats:
            raise Img2ProgError(f"no categories given: expected some of {', '.join(CATEGORIES)}")
        for c in cats:
            if c not in CATEGORIES:
                raise Img2ProgError(f"unknown category {c!r}: expected one of {', '.join(CATEGORIES)}")
        if len(set(cats)) != len(cats):
            raise Img2ProgError(f"categories: {','.join(cats)} names a category twice")
        object.__setattr__(self, "categories", cats)
        for name, v, lo, hi in (("count", self.count, 1, None), ("views", self.views, 1, 100),
                                ("size", self.size, _MIN_SIZE, _MAX_SIZE), ("seed", self.seed, 0, None)):
            if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < lo or (hi is not None and v > hi):
                rng = f"{lo} to {hi}" if hi is not None else f">= {lo}"
                hint = " pixels (e.g. --size 128)" if name == "size" else ""
                raise Img2ProgError(f"{name}: expected an integer {rng}{hint}, got {v!r}")
            object.__setattr__(self, name, int(v))
        bgs = tuple(self.backgrounds)
        bad = [b for b in bgs if b not in BACKGROUND_KINDS]
        if bad or not bgs:
            raise Img2ProgError(f"unknown background {bad[0] if bad else '(none)'!r}: expected some of "
                                f"{', '.join(BACKGROUND_KINDS)}")
        object.__setattr__(self, "backgrounds", bgs)
        object.__setattr__(self, "jitter", bool(self.jitter))
        if style.backgrounds != "mixed" and bgs != BACKGROUND_KINDS:
            raise Img2ProgError(f"backgrounds: style {style.name!r} draws its own; expected the default "
                                f"{','.join(BACKGROUND_KINDS)}, got {','.join(bgs)}")
        if self.pix3d_models is not None and self.pix3d is None:
            raise Img2ProgError("pix3d_models: expected a Pix3D folder (pix3d) too, got none")
        if self.pix3d_half not in ("train", "test") or (self.pix3d_half == "test" and self.pix3d is None):
            raise Img2ProgError(f"pix3d_half: expected train, or test with a Pix3D folder, got {self.pix3d_half!r}")
        if self.pix3d is not None:
            object.__setattr__(self, "pix3d", str(self.pix3d))
            if self.pix3d_models is not None:
                object.__setattr__(self, "pix3d_models", tuple(self.pix3d_models))
            self.pix3d_selection()  # refuses test-half models here, before anything is written

    def pix3d_selection(self) -> dict[str, tuple[str, ...]]:
        """``{category: (Pix3D model, ...)}`` of a Pix3D set (of its half)."""
        from img2prog.render.pix3d import select_models

        return select_models(self.pix3d, self.categories, self.count, self.pix3d_models, half=self.pix3d_half)

    @property
    def programs(self) -> int:
        if self.pix3d is not None:
            return len(program_units(self))
        return self.count * len(self.categories)

    @property
    def samples(self) -> int:
        return self.programs * self.views

    def to_dict(self) -> dict:
        """The config as ``dataset.json`` holds it; the new options only when not at their
        defaults, so that sets of the original options keep their bytes."""
        d = asdict(self)
        d["categories"], d["backgrounds"] = list(self.categories), list(self.backgrounds)
        if self.style == "flat":
            del d["style"]
        for k in ("pix3d", "pix3d_models"):
            if d[k] is None:
                del d[k]
        if d["pix3d_half"] == "train":
            del d["pix3d_half"]
        if d.get("pix3d_models") is not None:
            d["pix3d_models"] = list(d["pix3d_models"])
        return d


def parse_shard(text: str) -> tuple[int, int]:
    """``"I/K"`` -> ``(I, K)`` with ``0 <= I < K``."""
    try:
        i, k = (int(p) for p in str(text).split("/"))
    except ValueError:
        raise Img2ProgError(f"--shard: expected I/K (e.g. 0/4), got {text!r}") from None
    if not (k >= 1 and 0 <= i < k):
        raise Img2ProgError(f"--shard: expected I/K with 0 <= I < K, got {text!r}")
    return i, k


def program_units(cfg: RenderSetConfig) -> list[tuple[int, str, int]]:
    """All programs (or Pix3D models) of the set as ``(g, category, i)`` in ``g`` order
    (a Pix3D category with fewer than ``count`` train models leaves gaps in ``g``)."""
    n = len(cfg.categories)
    have = ({c: len(v) for c, v in cfg.pix3d_selection().items()} if cfg.pix3d is not None
            else dict.fromkeys(cfg.categories, cfg.count))
    return [(i * n + c, cat, i) for i in range(cfg.count) for c, cat in enumerate(cfg.categories)
            if i < have[cat]]


def shard_units(cfg: RenderSetConfig, shard: int = 0, shards: int = 1) -> list[tuple[int, str, int]]:
    """The programs shard ``shard`` of ``shards`` renders (``g % shards == shard``)."""
    return [u for u in program_units(cfg) if u[0] % shards == shard]


def program_dir(category: str, index: int) -> str:
    return f"{category}/{index:06d}"


def sample_files(category: str, index: int, view: int, *, program: bool = True) -> dict[str, str]:
    """Paths (relative to the set folder) of one sample's files (``program=False``: a
    Pix3D model, which has no ``program.prog``)."""
    d = program_dir(category, index)
    files = {m: f"{d}/v{view:02d}_{m}.png" for m in MAPS}
    files.update(voxels=f"{d}/voxels.npy", view_voxels=f"{d}/view_voxels.npy",
                 program=f"{d}/program.prog", meta=f"{d}/meta.json")
    if not program:
        del files["program"]
    return files


# ----------------------------------------------------------------- encoding
def _png(image: np.ndarray) -> bytes:
    import cv2

    img = image
    if img.ndim == 3:
        img = np.ascontiguousarray(img[..., ::-1])  # OpenCV writes BGR
    ok, buf = cv2.imencode(".png", img)
    if not ok:
        raise InputError("PNG encoding failed")
    return buf.tobytes()


def _npy(array: np.ndarray) -> bytes:
    buf = io.BytesIO()
    np.save(buf, np.ascontiguousarray(array), allow_pickle=False)
    return buf.getvalue()


def _cat_id(category: str) -> int:
    from img2prog.data.sampling import CATEGORIES

    return CATEGORIES.index(category)


# ----------------------------------------------------------------- rendering
def _render_views(renderer, program, shape_rng, view_rngs, *, size: int, backgrounds, jitter: bool,
                  style: str = "flat"):
    """Render the views of one program -> (meta dict, canonical voxels, list of view dicts)."""
    from img2prog.executor.symbolic import execute, unroll
    from img2prog.render.scene import shape_parts

    parts = shape_parts(unroll(program))
    return _render_shape(renderer, parts, lambda: execute([program])[0].cpu().numpy().astype(bool), shape_rng,
                         view_rngs, size=size, backgrounds=backgrounds, jitter=jitter, style=style)


def _render_shape(renderer, parts, canonical, shape_rng, view_rngs, *, size: int, backgrounds, jitter: bool,
                  style: str):
    """Render the views of one shape (``parts`` as :func:`shape_parts` gives them,
    ``canonical`` its voxels or a function making them) in ``style``."""
    from img2prog.render.camera import rotate_voxels, sample_camera, sample_photo_camera, view_rotation
    from img2prog.render.scene import (composite, degrade, encode_depth, encode_normals, sample_lights,
                                       sample_materials, sample_point_lights)
    from img2prog.render.styles import FLAT, get_style

    st = get_style(style)
    if st.materials == "textured":
        from img2prog.render.materials import sample_textured_materials

        mode, materials = sample_textured_materials(shape_rng, [p[0] for p in parts])
    else:
        mode, materials = sample_materials(shape_rng, [p[0] for p in parts])
    renderer.set_shape(parts, materials)
    lo, hi = renderer.bounds
    diagonal, centre = float(np.linalg.norm(hi - lo)), 0.5 * (lo + hi)
    canonical = canonical() if callable(canonical) else canonical
    views = []
    for rng in view_rngs:
        extra = {}
        if st.focal_mm is None:
            cam = sample_camera(rng, size=size, diagonal=diagonal, target=centre, elevation=st.elevation,
                                distance_ratio=st.distance_ratio)
        else:
            cam, extra["camera_draw"] = sample_photo_camera(rng, st, size=size, diagonal=diagonal, target=centre)
        if st.lights == "point":  # the ambient term follows the background: draw it first
            background, bg_info = _sample_background(rng, size, st, backgrounds)
            lighting = sample_point_lights(rng, cam, background, centre=centre, diagonal=diagonal,
                                           count=st.point_lights)
        else:  # flat: camera, lights, background, as sets always drew them
            lighting = sample_lights(rng, cam)
            background, bg_info = _sample_background(rng, size, st, backgrounds)
        rgba, depth, normals = renderer.render(cam, lighting)
        rgb = composite(rgba, background)
        if jitter:
            rgb = degrade(rgb, rng)
        mask = depth > 0
        if st != FLAT:
            extra["truncated"] = bool(mask[0].any() or mask[-1].any() or mask[:, 0].any() or mask[:, -1].any())
        views.append({
            "rgb": rgb, "depth": encode_depth(depth), "normal": encode_normals(normals, mask),
            "mask": (mask * 255).astype(np.uint8),
            "view_voxels": rotate_voxels(canonical, view_rotation(cam)),
            "meta": {"camera": cam.to_dict(), "lighting": lighting.to_dict(), "background": bg_info, **extra},
        })
    meta = {
        "materials": {"mode": mode, "parts": {k: m.to_dict() for k, m in sorted(materials.items())}},
        "bounds_world": [lo.tolist(), hi.tolist()],
    }
    return meta, canonical, views


def _sample_background(rng, size: int, style, backgrounds):
    if style.backgrounds == "photo":
        from img2prog.render.backgrounds import sample_photo_background

        return sample_photo_background(rng, size, style)
    from img2prog.render.scene import sample_background

    return sample_background(rng, size, backgrounds)


def _write_program(root: Path, rel: str, program, meta: dict, canonical, views) -> None:
    """All files of one program (``program`` None: a Pix3D model, no program.prog);
    meta.json last (its presence marks the program done)."""
    from img2prog.dsl.text import format_program

    folder = root / rel
    for v, view in enumerate(views):
        for m in MAPS:
            atomic_write_bytes(folder / f"v{v:02d}_{m}.png", _png(view[m]))
    if program is not None:
        atomic_write_text(folder / "program.prog", format_program(program) + "\n")
    atomic_write_bytes(folder / "voxels.npy", _npy(canonical))
    atomic_write_bytes(folder / "view_voxels.npy", _npy(np.stack([v["view_voxels"] for v in views])))
    meta = dict(meta)
    meta["views"] = [dict(view=v, **view["meta"]) for v, view in enumerate(views)]
    atomic_write_text(folder / "meta.json", json.dumps(meta, indent=1, sort_keys=True) + "\n")


def _render_unit(renderer, cfg: RenderSetConfig, root: Path, category: str, index: int) -> None:
    from img2prog.data.sampling import sample_at
    from img2prog.render.styles import get_style

    c = _cat_id(category)
    stream = get_style(cfg.style).stream
    tag = ([stream] if stream else []) + ([PIX3D_STREAM] if cfg.pix3d is not None else [])
    shape_rng = np.random.default_rng([cfg.seed, c, index, 1, *tag])
    view_rngs = [np.random.default_rng([cfg.seed, c, index, 2, v, *tag]) for v in range(cfg.views)]
    if cfg.pix3d is not None:
        _render_pix3d_unit(renderer, cfg, root, category, index, shape_rng, view_rngs)
        return
    program, pmeta = sample_at(category, index, seed=cfg.seed)
    meta, canonical, views = _render_views(renderer, program, shape_rng, view_rngs, size=cfg.size,
                                           backgrounds=cfg.backgrounds, jitter=cfg.jitter, style=cfg.style)
    meta.update(category=category, index=index, seed=cfg.seed, template=pmeta["template"],
                variant=pmeta["variant"], depth_scale=C.RENDER_DEPTH_SCALE, size=cfg.size)
    _write_program(root, program_dir(category, index), program, _jsonable(meta), canonical, views)


def _render_pix3d_unit(renderer, cfg: RenderSetConfig, root: Path, category: str, index: int,
                       shape_rng, view_rngs) -> None:
    from img2prog.render.pix3d import PIX3D_CITATION, pix3d_shape

    name = cfg.pix3d_selection()[category][index]
    parts, canonical = pix3d_shape(cfg.pix3d, name, half=cfg.pix3d_half)
    meta, canonical, views = _render_shape(renderer, parts, canonical, shape_rng, view_rngs, size=cfg.size,
                                           backgrounds=cfg.backgrounds, jitter=cfg.jitter, style=cfg.style)
    meta.update(category=category, index=index, seed=cfg.seed, template="pix3d", variant=None,
                pix3d={"model": name, "source": PIX3D_CITATION, "half": cfg.pix3d_half},
                depth_scale=C.RENDER_DEPTH_SCALE, size=cfg.size)
    _write_program(root, program_dir(category, index), None, _jsonable(meta), canonical, views)


def _jsonable(x: Any):
    if isinstance(x, dict):
        return {str(k): _jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_jsonable(v) for v in x]
    if isinstance(x, np.ndarray):
        return _jsonable(x.tolist())
    if isinstance(x, np.integer):
        return int(x)
    if isinstance(x, np.floating):
        return float(x)
    if isinstance(x, np.bool_):
        return bool(x)
    return x


def _unit_done(root: Path, cfg: RenderSetConfig, category: str, index: int) -> dict | None:
    """The program's meta when all its files are there, else None."""
    files = sample_files(category, index, 0)
    meta_path = root / files["meta"]
    if not meta_path.is_file():
        return None
    try:
        meta = json.loads(meta_path.read_text())
    except (OSError, ValueError):
        return None
    if len(meta.get("views", ())) != cfg.views or meta.get("size") != cfg.size:
        return None
    for v in range(cfg.views):
        if not all((root / p).is_file() for p in sample_files(category, index, v, program=cfg.pix3d is None).values()):
            return None
    return meta


def _clean_partial(root: Path, category: str, index: int) -> None:
    """Remove temporary files a killed run left in the program's folder."""
    folder = root / program_dir(category, index)
    if folder.is_dir():
        for p in folder.glob(".*.tmp*"):
            p.unlink(missing_ok=True)


# ----------------------------------------------------------------- workers
_WORKER: dict = {}


def _init_worker() -> None:
    os.environ.setdefault("LP_NUM_THREADS", "1")
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    try:
        import torch

        torch.set_num_threads(1)
    except Exception:  # torch is a dependency; never fail a worker over threads
        pass


def _worker_task(args) -> tuple[int, float]:
    cfg, root, category, index = args
    if "renderer" not in _WORKER or _WORKER["renderer"].size != cfg.size:
        from img2prog.render.scene import ShapeRenderer

        _WORKER["renderer"] = ShapeRenderer(cfg.size)
    t0 = time.process_time()
    _render_unit(_WORKER["renderer"], cfg, Path(root), category, index)
    return cfg.views, time.process_time() - t0


def _probe_rendering() -> None:
    """Fail early, in the main process, when no OpenGL context can be made."""
    from img2prog.render.platform import offscreen_renderer

    r = offscreen_renderer(8, 8)
    r.delete()


# ----------------------------------------------------------------- the set
def _out_folder(out: Path) -> Path:
    """``out`` as a writable folder (made if missing), or a one-line error naming the fix."""
    try:
        return ensure_folder(out)
    except InputError as e:
        raise InputError(f"{e}; choose another --out") from None


def _prepare_out(out: Path, cfg: RenderSetConfig) -> None:
    _out_folder(out)
    want = {"format": "img2prog-rendered-set", "version": C.RENDER_FORMAT_VERSION, "config": cfg.to_dict(),
            "programs": cfg.programs, "samples": cfg.samples, "maps": list(MAPS),
            "depth_scale": C.RENDER_DEPTH_SCALE, "conventions": _CONVENTIONS}
    if cfg.style != "flat":
        from img2prog.render.styles import get_style

        want["style"] = get_style(cfg.style).to_dict()
    if cfg.pix3d is not None:
        from img2prog.render.pix3d import PIX3D_CITATION, split_digest

        want["pix3d"] = {"source": PIX3D_CITATION, "half": cfg.pix3d_half, "split_sha1": split_digest(cfg.pix3d),
                         "models": {c: list(v) for c, v in cfg.pix3d_selection().items()}}
    path = out / DATASET_FILE
    if path.exists():
        try:
            have = json.loads(path.read_text())
        except (OSError, ValueError):
            raise InputError(f"{path}: unreadable; remove it or choose another --out") from None
        if have.get("config") != want["config"] or have.get("version") != want["version"]:
            old = have.get("config", {})
            diff = ", ".join(f"{k} {old.get(k)!r} -> {v!r}" for k, v in want["config"].items()
                             if old.get(k) != v) or "format version"
            raise InputError(f"{out} holds a different rendered set ({diff}); "
                             "use another --out or the same options to resume")
        return
    atomic_write_text(path, json.dumps(want, indent=1, sort_keys=True) + "\n")


_CONVENTIONS = {
    "sample": "one view of one program; id = g * views + view, g = i * len(categories) + c",
    "world": "p_world = (p_voxel - 16) / 32, axes (a0 up, a1, a2), grid spans [-0.5, 0.5]^3",
    "extrinsics_cv": "world -> OpenCV camera (x right, y down, z forward): x_cam = R x_world + t",
    "pose_gl": "camera -> world, OpenGL camera axes (x right, y up, z toward viewer)",
    "K": "OpenCV pinhole, pixel (u=column, v=row) centre at (u, v), row 0 at the top",
    "depth": "png * depth_scale = linear camera z in world units (grid side = 1); 0 = background",
    "normal": "png / 127.5 - 1 = unit normal in the OpenGL camera frame; background (128,128,128)",
    "mask": "255 where depth > 0",
    "voxels": "(32,32,32) bool, canonical program frame, index [a0, a1, a2], a0 up",
    "view_voxels": "(V,32,32,32) bool: voxels rotated about the grid centre into the view frame "
                   "(b0, b1, b2) = (camera up, toward camera, camera right), nearest resampling; "
                   "meta view_rotation maps world to view axes",
}


def _index_entry(cfg: RenderSetConfig, g: int, category: str, index: int, view: int, meta: dict) -> dict:
    entry = {"id": g * cfg.views + view, "category": category, "index": index, "view": view,
             "template": meta.get("template")}
    entry.update(sample_files(category, index, view, program=cfg.pix3d is None))
    if cfg.pix3d is not None:
        entry["pix3d_model"] = meta["pix3d"]["model"]
    return entry


def _write_index(out: Path, cfg: RenderSetConfig, shard: int, shards: int) -> Path:
    entries = []
    for g, cat, i in shard_units(cfg, shard, shards):
        meta = _unit_done(out, cfg, cat, i)
        if meta is None:
            raise InputError(f"{out / program_dir(cat, i)}: incomplete after rendering; run again to resume")
        entries += [_index_entry(cfg, g, cat, i, v, meta) for v in range(cfg.views)]
    text = "".join(json.dumps(e, sort_keys=True) + "\n" for e in entries)
    if shards == 1:
        path = out / INDEX_FILE
        atomic_write_text(path, text)
        return path
    path = out / f"index-{shard}-of-{shards}.jsonl"
    atomic_write_text(path, text)
    parts = [out / f"index-{k}-of-{shards}.jsonl" for k in range(shards)]
    if all(p.is_file() for p in parts):  # every shard done: merge into one index
        lines = [ln for p in parts for ln in p.read_text().splitlines() if ln.strip()]
        lines.sort(key=lambda ln: json.loads(ln)["id"])
        atomic_write_text(out / INDEX_FILE, "".join(ln + "\n" for ln in lines))
        return out / INDEX_FILE
    return path


def write_render_set(out: str | os.PathLike, cfg: RenderSetConfig, *, shard: tuple[int, int] = (0, 1),
                     workers: int = 1, progress: bool = True,
                     on_sample: Callable[[int, float], None] | None = None) -> dict:
    """Render (this shard of) a set into ``out``, resuming what a killed run left.

    Args:
        out: the set folder (made if missing).
        cfg: what to render.
        shard: ``(I, K)``: render programs ``g`` with ``g % K == I``.
        workers: processes (``spawn``), one renderer each; 1 renders here.
        progress: a tqdm progress bar on stderr.
        on_sample: called as ``on_sample(samples, cpu_seconds)`` each time a program is
            done (its views, and the CPU time its worker spent on it).

    Returns:
        ``{"out", "index", "programs", "samples", "rendered", "skipped", "seconds"}`` for this shard.

    Raises:
        InputError: ``out`` cannot be made or written, or holds a different set.
        RenderUnavailableError: no OpenGL context (the message names the fix).
    """
    t0 = time.perf_counter()
    i_shard, k_shards = shard
    parse_shard(f"{i_shard}/{k_shards}")
    if isinstance(workers, bool) or not isinstance(workers, (int, np.integer)) or workers < 1:
        raise Img2ProgError(f"workers: expected an integer >= 1, got {workers!r}")
    root = Path(out)
    _prepare_out(root, cfg)
    units = shard_units(cfg, i_shard, k_shards)
    todo = [u for u in units if _unit_done(root, cfg, u[1], u[2]) is None]
    for _, cat, i in todo:
        _clean_partial(root, cat, i)
    done_samples = (len(units) - len(todo)) * cfg.views
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=len(units) * cfg.views, initial=done_samples, unit="sample", file=sys.stderr,
                   desc=f"render {i_shard}/{k_shards}" if k_shards > 1 else "render", dynamic_ncols=True)

    def tick(n: int, cpu: float) -> None:
        if bar is not None:
            bar.update(n)
        if on_sample is not None:
            on_sample(n, cpu)

    try:
        if todo and (workers == 1 or len(todo) == 1):
            from img2prog.render.scene import ShapeRenderer

            renderer = ShapeRenderer(cfg.size)
            try:
                for _, cat, i in todo:
                    c0 = time.process_time()
                    _render_unit(renderer, cfg, root, cat, i)
                    tick(cfg.views, time.process_time() - c0)
            finally:
                renderer.close()
        elif todo:
            import multiprocessing as mp

            ctx = mp.get_context("spawn")
            with ctx.Pool(min(int(workers), len(todo)), initializer=_init_worker) as pool:
                _probe_rendering()  # while the workers start: a clean error before any task fails
                tasks = [(cfg, str(root), cat, i) for _, cat, i in todo]
                for n, cpu in pool.imap_unordered(_worker_task, tasks, chunksize=1):
                    tick(n, cpu)
    finally:
        if bar is not None:
            bar.close()
    index = _write_index(root, cfg, i_shard, k_shards)
    return {"out": str(root), "index": str(index), "programs": len(units), "samples": len(units) * cfg.views,
            "rendered": len(todo) * cfg.views, "skipped": done_samples,
            "seconds": round(time.perf_counter() - t0, 3)}


# ----------------------------------------------------------------- one program
def render_program_views(program, out: str | os.PathLike, *, views: int = 8, size: int = 256, seed: int = 0,
                         backgrounds: Sequence[str] = ("plain", "gradient", "photo", "texture"),
                         jitter: bool = False, style: str = "flat") -> dict:
    """Render ``views`` random views of one program into ``out`` for a person to look at:
    the same files as a set's program folder plus ``sheet.png`` (one row per view:
    RGB | depth | normals | mask).  View ``v`` uses ``default_rng([seed, 2, v])``."""
    from img2prog.render.scene import ShapeRenderer
    from img2prog.vis.voxels import render_grid, save_png

    cfg = RenderSetConfig(("chair",), 1, views, size, seed, jitter, tuple(backgrounds), style=style)  # validates
    root = _out_folder(Path(out))
    renderer = ShapeRenderer(cfg.size)
    try:
        meta, canonical, rendered = _render_views(
            renderer, program, np.random.default_rng([cfg.seed, 1]),
            [np.random.default_rng([cfg.seed, 2, v]) for v in range(cfg.views)],
            size=cfg.size, backgrounds=cfg.backgrounds, jitter=cfg.jitter, style=cfg.style)
    finally:
        renderer.close()
    meta.update(seed=cfg.seed, depth_scale=C.RENDER_DEPTH_SCALE, size=cfg.size)
    _write_program(root, ".", program, _jsonable(meta), canonical, rendered)
    tiles, titles = [], []
    for v, view in enumerate(rendered):
        tiles += _sheet_row(view["rgb"], view["depth"], view["normal"], view["mask"])
        titles += [f"view {v}", "depth", "normals", "mask"]
    sheet = root / "sheet.png"
    save_png(sheet, render_grid(tiles, titles=titles, cols=4))
    return {"out": str(root), "views": cfg.views, "sheet": str(sheet)}


# ----------------------------------------------------------------- reading back
def read_index(root: str | os.PathLike) -> list[dict]:
    """The samples of a set: ``index.jsonl``, or, while shards are still missing, the
    union of the ``index-I-of-K.jsonl`` written so far (sorted by id)."""
    root = Path(root)
    if not (root / DATASET_FILE).is_file():
        raise InputError(f"{root}: not a rendered set (no {DATASET_FILE}); make one with img2prog render-dataset")
    paths = [root / INDEX_FILE] if (root / INDEX_FILE).is_file() else sorted(root.glob("index-*-of-*.jsonl"))
    if not paths:
        raise InputError(f"{root}: no index yet (the render did not finish); run render-dataset again to resume")
    entries = []
    for p in paths:
        try:
            entries += [json.loads(ln) for ln in p.read_text().splitlines() if ln.strip()]
        except (OSError, ValueError) as e:
            raise InputError(f"{p}: unreadable index ({e.__class__.__name__})") from None
    entries.sort(key=lambda e: e["id"])
    return entries


def depth_to_rgb(depth_png: np.ndarray) -> np.ndarray:
    """A picture of a depth map (near = bright, viridis), background (0) black."""
    from img2prog.vis.maps import depth_picture

    d = np.asarray(depth_png).astype(np.float32)
    return depth_picture(d, d > 0)


def _sheet_row(rgb, depth, normal, mask) -> list[np.ndarray]:
    return [rgb, depth_to_rgb(depth), normal, np.repeat(np.asarray(mask)[..., None], 3, axis=2)]


def contact_sheet(root: str | os.PathLike, *, samples: int = 8, seed: int = 0, tile: int | None = None) -> np.ndarray:
    """A picture of ``samples`` samples of a set, one row each: RGB | depth | normals | mask
    (samples drawn without replacement by ``default_rng(seed)``, shown in id order)."""
    import cv2

    root = Path(root)
    entries = read_index(root)
    if isinstance(samples, bool) or not isinstance(samples, int) or samples < 1:
        raise Img2ProgError(f"samples: expected an integer >= 1, got {samples!r}")
    pick = np.sort(np.random.default_rng(seed).choice(len(entries), size=min(samples, len(entries)), replace=False))
    from img2prog.vis.voxels import render_grid

    tiles, titles = [], []
    for k in pick:
        e = entries[int(k)]
        maps = {}
        for m in MAPS:
            path = root / e[m]
            img = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
            if img is None:
                raise InputError(f"{path}: missing or unreadable")
            maps[m] = img[..., ::-1] if img.ndim == 3 else img
        row = _sheet_row(maps["rgb"], maps["depth"], maps["normal"], maps["mask"])
        if tile:
            row = [cv2.resize(np.ascontiguousarray(t), (tile, tile), interpolation=cv2.INTER_NEAREST) for t in row]
        tiles += row
        titles += [f"{e['category']}/{e['index']:06d} v{e['view']}", "depth", "normals", "mask"]
    return render_grid(tiles, titles=titles, cols=4)
