"""Sharded, resumable writing of sampled template programs and their voxels.

Layout of an output folder::

    index.json                 what the set is (category, seed, count, shard size, grid)
    programs-00000.jsonl       one program a line: {"id", "category", "template", "seed", "program"}
    voxels-00000.npz           key ``voxels`` (n, N, N, N) bool, key ``ids`` (n,) int64

Sample ``i`` is drawn from its own stream ``numpy.random.default_rng([seed, i])``, so
any shard can be made again alone and a killed run resumes where it stopped: a
shard's two files are each written to a temporary file and renamed, voxels first,
and a shard counts as done only when its ``.jsonl`` holds the expected ids.
"""
from __future__ import annotations

import io
import json
import os
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from img2prog.core import constants as C
from img2prog.core.errors import InputError

INDEX = "index.json"


@dataclass(frozen=True)
class SampleSetConfig:
    """What a sample folder holds; a resumed run must ask for the same set."""

    category: str
    seed: int
    count: int
    shard_size: int = 1000
    size: int = C.GRID_SIZE


def shard_names(k: int) -> tuple[str, str]:
    return f"programs-{k:05d}.jsonl", f"voxels-{k:05d}.npz"


def _shard_done(out: Path, k: int, ids: range) -> bool:
    progs, vox = (out / n for n in shard_names(k))
    if not (progs.is_file() and vox.is_file()):
        return False
    try:
        got = [json.loads(line)["id"] for line in progs.read_text().splitlines() if line.strip()]
    except (ValueError, KeyError, OSError):
        return False
    return got == list(ids)


def _check_index(out: Path, cfg: SampleSetConfig) -> None:
    path = out / INDEX
    if not path.exists():
        return
    try:
        old = json.loads(path.read_text())
    except ValueError as e:
        raise InputError(f"{path}: corrupt index ({e}); remove the folder or choose another --out") from None
    mine = {k: v for k, v in asdict(cfg).items() if k != "count"}
    theirs = {k: old.get(k) for k in mine}
    if mine != theirs:
        diff = ", ".join(f"{k} {theirs[k]!r} (asked {mine[k]!r})" for k in mine if mine[k] != theirs[k])
        raise InputError(f"{out}: holds a different sample set: {diff}; choose another --out")


def write_sample_set(out: str | os.PathLike, cfg: SampleSetConfig, *, progress: bool = True,
                     device=None) -> dict:
    """Sample, execute and write ``cfg.count`` programs to ``out`` (resumable).

    Returns:
        The index written to ``index.json`` (with ``shards`` and ``done`` counts).
    """
    from tqdm import tqdm

    from img2prog.data.sampling import CATEGORIES, sample_program
    from img2prog.dsl.jsonio import dumps
    from img2prog.executor.symbolic import execute
    from img2prog.io.atomic import atomic_write_bytes, atomic_write_text, ensure_folder

    if cfg.category not in CATEGORIES:
        raise InputError(f"unknown category {cfg.category!r}: expected one of {', '.join(CATEGORIES)}")
    if cfg.count < 1:
        raise InputError(f"count must be at least 1, got {cfg.count}")
    if cfg.shard_size < 1:
        raise InputError(f"shard size must be at least 1, got {cfg.shard_size}")
    out = ensure_folder(out)
    _check_index(out, cfg)
    n_shards = -(-cfg.count // cfg.shard_size)
    index = {**asdict(cfg), "shards": n_shards, "format": "img2prog-samples-1"}
    atomic_write_text(out / INDEX, json.dumps(index, indent=1) + "\n")

    bar = tqdm(total=cfg.count, desc=f"sample {cfg.category}", unit="shape", disable=not progress)
    for k in range(n_shards):
        ids = range(k * cfg.shard_size, min((k + 1) * cfg.shard_size, cfg.count))
        if _shard_done(out, k, ids):
            bar.update(len(ids))
            continue
        lines, progs = [], []
        for i in ids:
            prog, meta = sample_program(cfg.category, np.random.default_rng([cfg.seed, i]))
            progs.append(prog)
            lines.append(dumps(prog, id=i, seed=cfg.seed, **meta))
        vox = execute(progs, size=cfg.size, device=device).cpu().numpy()
        buf = io.BytesIO()
        np.savez_compressed(buf, voxels=vox, ids=np.asarray(list(ids), dtype=np.int64))
        pname, vname = shard_names(k)
        atomic_write_bytes(out / vname, buf.getvalue())
        atomic_write_text(out / pname, "\n".join(lines) + "\n")
        bar.update(len(ids))
    bar.close()
    return index


def read_sample_set(folder: str | os.PathLike):
    """Yield ``(program, metadata, voxels)`` of every sample of a folder, in id order."""
    from img2prog.dsl.jsonio import read_jsonl

    folder = Path(folder)
    try:
        index = json.loads((folder / INDEX).read_text())
    except (OSError, ValueError) as e:
        raise InputError(f"{folder}: not a sample folder ({INDEX}: {e})") from None
    for k in range(index["shards"]):
        pname, vname = shard_names(k)
        items = read_jsonl(folder / pname)
        with np.load(folder / vname) as z:
            vox = z["voxels"]
        for (prog, meta), v in zip(items, vox):
            yield prog, meta, v
