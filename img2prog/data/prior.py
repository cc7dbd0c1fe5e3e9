"""The template prior: which programs templates write.

Several programs can draw the same voxels: a seat and the support under it as one
thick seat, a back support as the lower end of a back, a square base's corners as
bars beside a round support.  No drawing tells them apart; templates do.  The prior
holds, for each category's canonical labels
(:func:`img2prog.data.programs.sample_blocks`):

* for each kind of block (its three statement IDs: a draw, or a loop and its body),
  the range of every argument;
* the multisets of block kinds whole programs are made of.

A program is *plausible* when, for one category, every block lies in its kind's ranges
and its multiset is one that category's templates write.  Inference uses it to choose among programs that draw their
input exactly (``ProgramGenerator.infer``); it never changes a drawing.

The shipped prior, ``template_prior.json`` next to this module, is made by
``python pipelines/build_template_prior.py`` (the command and its seed are stored in
the file).
"""
from __future__ import annotations

import json
from dataclasses import dataclass
from functools import lru_cache
from collections import Counter
from pathlib import Path

import numpy as np

from img2prog.core import constants as C

PRIOR_PATH = Path(__file__).with_name("template_prior.json")
_ARGS = C.NUM_STEPS * C.MAX_ARGS  # a block's arguments, row after row


def block_codes(blocks: np.ndarray) -> np.ndarray:
    """(..., 3, 8) blocks -> (...) int64 kind codes ``(t0 * V + t1) * V + t2`` of their
    three statement IDs (0: a vacant block)."""
    t = np.asarray(blocks)[..., 0].astype(np.int64)
    V = C.VOCAB_SIZE
    return (t[..., 0] * V + t[..., 1]) * V + t[..., 2]


@dataclass(frozen=True)
class KindRanges:
    """Argument ranges per block kind and the block-kind multisets of one category's
    labels: ``codes`` (S,) the block kinds (:func:`block_codes`, sorted), ``lo``/``hi``
    (S, 21) the least and greatest value of each argument (the block's rows, 7
    arguments each), ``programs`` how many labels have each multiset of kinds (as a
    sorted kind-code tuple)."""

    codes: np.ndarray
    lo: np.ndarray
    hi: np.ndarray
    programs: dict

    @classmethod
    def from_labels(cls, labels: np.ndarray) -> "KindRanges":
        """The ranges of canonical labels (P, K, 3, 8)."""
        labels = np.asarray(labels)
        code = block_codes(labels)  # (P, K)
        args = labels[..., 1:].reshape(*code.shape, _ARGS)
        kinds = np.unique(code[code != 0])
        lo = np.stack([args[code == k].min(0) for k in kinds] or [np.zeros(_ARGS, np.int64)])[:len(kinds)]
        hi = np.stack([args[code == k].max(0) for k in kinds] or [np.zeros(_ARGS, np.int64)])[:len(kinds)]
        progs = Counter(tuple(sorted(c[c != 0].tolist())) for c in code)
        return cls(kinds.astype(np.int64), lo.astype(np.int64), hi.astype(np.int64), dict(progs))

    def merged(self, other: "KindRanges") -> "KindRanges":
        """The ranges of both sets of labels."""
        codes = np.union1d(self.codes, other.codes)
        lo = np.full((len(codes), _ARGS), np.iinfo(np.int64).max)
        hi = np.full((len(codes), _ARGS), np.iinfo(np.int64).min)
        for p in (self, other):
            i = np.searchsorted(codes, p.codes)
            lo[i], hi[i] = np.minimum(lo[i], p.lo), np.maximum(hi[i], p.hi)
        return KindRanges(codes, lo, hi, dict(Counter(self.programs) + Counter(other.programs)))

    def share(self, blocks: np.ndarray) -> np.ndarray:
        """(B, K, 3, 8) -> (B,) float: the share of labels with the program's multiset of
        kinds, where every block is of a known kind and within its ranges; else 0."""
        code = block_codes(blocks)  # (B, K)
        total = max(sum(self.programs.values()), 1)
        count = np.array([self.programs.get(tuple(sorted(c[c != 0].tolist())), 0) for c in code], dtype=float)
        return np.where(self.in_range(blocks), count / total, 0.0)

    def in_range(self, blocks: np.ndarray) -> np.ndarray:
        """(B, K, 3, 8) -> (B,) bool: every block of a known kind and within its ranges
        (the multiset not looked at)."""
        return self.blocks_in_range(blocks).all(1)

    def blocks_in_range(self, blocks: np.ndarray) -> np.ndarray:
        """(B, K, 3, 8) -> (B, K) bool: each block vacant, or of a known kind and
        within its ranges."""
        code = block_codes(blocks)
        args = blocks[..., 1:].reshape(*code.shape, _ARGS)
        if not len(self.codes):
            return code == 0
        i = np.searchsorted(self.codes, code).clip(0, len(self.codes) - 1)
        inside = (self.codes[i] == code) & (args >= self.lo[i]).all(-1) & (args <= self.hi[i]).all(-1)
        return inside | (code == 0)

    def to_json(self) -> dict:
        return {"codes": self.codes.tolist(), "lo": self.lo.tolist(), "hi": self.hi.tolist(),
                "programs": sorted([n, list(p)] for p, n in self.programs.items())}

    @classmethod
    def from_json(cls, d: dict) -> "KindRanges":
        return cls(np.asarray(d["codes"], dtype=np.int64).reshape(-1),
                   np.asarray(d["lo"], dtype=np.int64).reshape(-1, _ARGS),
                   np.asarray(d["hi"], dtype=np.int64).reshape(-1, _ARGS),
                   {tuple(p): int(n) for n, p in d["programs"]})


@dataclass(frozen=True)
class TemplatePrior:
    """:class:`KindRanges` per category.  A program is plausible when one category
    could write it whole: a chair's seat is thin even where a bed's is thick."""

    categories: dict
    meta: dict

    def share(self, blocks) -> np.ndarray:
        """(B, K, 3, 8) programs (numpy or torch, canonical form) -> (B,) float: the
        greatest share, over the categories that could write the program, of their
        labels with its multiset of kinds (0: implausible)."""
        b = np.asarray(blocks.cpu() if hasattr(blocks, "cpu") else blocks).astype(np.int64)
        out = np.zeros(len(b))
        for part in self.categories.values():
            out = np.maximum(out, part.share(b))
        return out

    def plausible(self, blocks) -> np.ndarray:
        """(B, K, 3, 8) programs (numpy or torch, canonical form) -> (B,) bool."""
        return self.share(blocks) > 0

    def in_range(self, blocks) -> np.ndarray:
        """(B, K, 3, 8) programs (numpy or torch) -> (B,) bool: one category's ranges
        hold every block (the multiset not looked at; a cheap filter before settling)."""
        b = np.asarray(blocks.cpu() if hasattr(blocks, "cpu") else blocks).astype(np.int64)
        out = np.zeros(len(b), dtype=bool)
        for part in self.categories.values():
            out |= part.in_range(b)
        return out

    def blocks_in_range(self, blocks) -> np.ndarray:
        """(B, K, 3, 8) programs (numpy or torch) -> (B, K) bool: each block within the
        ranges of its kind for some category."""
        b = np.asarray(blocks.cpu() if hasattr(blocks, "cpu") else blocks).astype(np.int64)
        out = np.zeros(b.shape[:2], dtype=bool)
        for part in self.categories.values():
            out |= part.blocks_in_range(b)
        return out

    def to_json(self) -> dict:
        return {"meta": self.meta, "categories": {c: p.to_json() for c, p in self.categories.items()}}

    @classmethod
    def from_json(cls, d: dict) -> "TemplatePrior":
        return cls({c: KindRanges.from_json(p) for c, p in d["categories"].items()}, dict(d.get("meta", {})))


def build_prior(count: int, *, seed: int, chunk: int = 2000, progress: bool = False,
                workers: int = 1) -> TemplatePrior:
    """The prior of ``count`` canonical labels of every category (drawn under ``seed``,
    in chunks: settling holds a chunk's drawings in memory).  With ``workers`` > 1 the
    categories are shared out among that many processes (``spawn``): the same prior."""
    from img2prog.data.sampling import CATEGORIES

    from tqdm import tqdm

    jobs = [(ci, cat, count, seed, chunk) for ci, cat in enumerate(CATEGORIES)]
    bar = tqdm(total=len(jobs), desc="template prior", unit="category", disable=not progress)
    parts = {}
    if workers > 1:
        import multiprocessing as mp

        # the chairs take longest: started first
        order = sorted(jobs, key=lambda j: j[1] != "chair")
        with mp.get_context("spawn").Pool(min(workers, len(jobs))) as pool:
            for cat, part in pool.imap_unordered(_category_ranges, order):
                parts[cat] = part
                bar.update(1)
    else:
        for job in jobs:
            cat, parts[cat] = _category_ranges(job)
            bar.update(1)
    bar.close()
    return TemplatePrior({cat: parts[cat] for cat in CATEGORIES}, {"count_per_category": count, "seed": seed})


def _category_ranges(job) -> tuple[str, KindRanges]:
    """One category's :class:`KindRanges` over its ``count`` labels, chunk by chunk."""
    from img2prog.data.programs import sample_blocks

    ci, cat, count, seed, chunk = job
    part = None
    for s in range(0, count, chunk):
        labels, _ = sample_blocks({cat: 1.0}, min(chunk, count - s), [seed, ci, s])
        got = KindRanges.from_labels(labels)
        part = got if part is None else part.merged(got)
    return cat, part


def save_prior(prior: TemplatePrior, path: str | Path) -> None:
    from img2prog.io.atomic import atomic_write_text

    atomic_write_text(path, json.dumps(prior.to_json(), separators=(",", ":")) + "\n")


@lru_cache(maxsize=4)
def load_prior(path: str | None = None) -> TemplatePrior:
    """The prior in ``path`` (default: the shipped one)."""
    from img2prog.core.errors import Img2ProgError

    p = Path(path) if path is not None else PRIOR_PATH
    try:
        return TemplatePrior.from_json(json.loads(p.read_text()))
    except FileNotFoundError:
        raise Img2ProgError(f"{p}: no template prior (make it: python pipelines/build_template_prior.py)") from None
    except (ValueError, KeyError, TypeError) as e:
        raise Img2ProgError(f"{p}: not a template prior ({type(e).__name__}: {e})") from None


__all__ = ["PRIOR_PATH", "KindRanges", "TemplatePrior", "block_codes", "build_prior", "load_prior", "save_prior"]
