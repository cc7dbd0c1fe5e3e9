"""The symbolic executor: programs -> voxel occupancy, batched and vectorised in torch.

Semantics are the published encoding's (see the README and ``shape2prog-format.md``):
every argument is an offset from voxel 16 on the reference 32^3 grid, a0 is up,
bounds are clamped to the grid.  On an ``N^3`` grid coordinates are scaled by
``N / 32``: a voxel is on when its centre, in reference units ``(i + 0.5) * 32 / N``,
lies in the part (on ``N = 32`` this is exactly the reference's integer slicing).

How it is fast: a batch is one flat list of primitive rows (no padding to the
longest program).  Every part except the free segment is a union of terms
``interval(a0) x words(a1)`` (boxes, arms, sideboards: an a2 interval on an a1
interval; discs: an a2 interval per a1 row) or ``mask(a0, a1) x interval(a2)`` (the
per-layer shifted tilted back), and the grid is built bit-packed along a2: each
(a0, a1) holds its a2 row as N bits, so a part costs one AND and one OR over N^3 / 8
bytes, and the bits become bools once, through a byte -> 8 bools table.  Segments
are drawn on a small window around each one and scattered in.
"""
from __future__ import annotations

import itertools
import math
import sys
from collections.abc import Sequence

import numpy as np
import torch

from img2prog.core import constants as C
from img2prog.core.errors import ProgramError, ShapeError
from img2prog.dsl.encoding import block_kinds, statement_row
from img2prog.dsl.program import Draw, For, Program, validate

Device = str | torch.device

_BOX_LIKE = sorted(C.CORNER_CUBOIDS | C.CENTRED_RECTANGLES | C.CENTRED_SQUARES
                   | {C.ID_BASE_LINE, C.ID_SIDEBOARD, C.ID_BACK})


# ------------------------------------------------------------------ lookup tables
# Block kind by its three step IDs, each clamped to [-1, 22] and shifted by 1 (so 0 and
# 23 stand for every out-of-range ID); taken from block_kinds, so the rules live there.
_IDS = np.arange(-1, C.VOCAB_SIZE + 1)
_KIND = np.asarray(block_kinds(np.stack(np.meshgrid(_IDS, _IDS, _IDS, indexing="ij"), -1))).reshape(-1)

# cos and sin of copy q of a rotated segment, by period clamp(n, 3, 6), computed as the
# program path does (math.radians of q * 360 / period) so blocks and programs round alike
_TURN = [[(math.cos(a), math.sin(a)) for a in (math.radians(q * 360.0 / max(period, 3))
                                               for q in range(C.MAX_FOR_TIMES + 1))]
         for period in range(7)]


def _bound_coefficients() -> np.ndarray:
    """Bounds of box-like rows, [lo0, lo1, lo2, hi0, hi1, hi2] in reference units, are
    (h, p1, p2, h + t, p1, p2) + r1 * coef[e, 0] + r2 * coef[e, 1] + coef[e, 2] for an
    effective ID e: the statement ID, or 19 + direction (k mod 4) for a cross arm."""
    coef = np.zeros((23, 3, 6), dtype=np.int64)
    for e in range(23):
        if e in C.CORNER_CUBOIDS or e == C.ID_BACK:  # corner in a1 and a2
            r1, r2, off = [0, 0, 0, 0, 1, 0], [0, 0, 0, 0, 0, 1], [0] * 6
        elif e in C.CENTRED_RECTANGLES or e in C.DISCS:  # centred (a disc's row uses only a0)
            r1, r2, off = [0, -1, 0, 0, 1, 0], [0, 0, -1, 0, 0, 1], [0] * 6
        elif e in C.CENTRED_SQUARES:  # centred, r2 = r1
            r1, r2, off = [0, -1, -1, 0, 1, 1], [0] * 6, [0] * 6
        elif e == C.ID_SIDEBOARD:  # centred in a1, corner in a2
            r1, r2, off = [0, -1, 0, 0, 1, 0], [0, 0, 0, 0, 0, 1], [0] * 6
        elif e >= 19:  # cross arm of length r1, 2 wide, toward -a2, +a1, +a2, -a1
            r1 = [[0, 0, -1, 0, 0, 0], [0, 0, 0, 0, 1, 0], [0, 0, 0, 0, 0, 1], [0, -1, 0, 0, 0, 0]][e - 19]
            off = [[0, -1, 0, 0, 1, 0], [0, 0, -1, 0, 0, 1], [0, -1, 0, 0, 1, 0], [0, 0, -1, 0, 0, 1]][e - 19]
            r2 = [0] * 6
        else:  # drawn otherwise
            continue
        coef[e] = [r1, r2, [v + C.CENTER for v in off]]
    return coef


# Rows by how they are drawn: outer-product terms (boxes, arms, sideboards, discs),
# tilted backs, free segments; anything else (ID 0) draws nothing.
_TERM, _BACK, _SEG, _NONE = 0, 1, 2, 3
_CLASS = [_NONE] * (C.ID_BACK_SUPPORT + 1)
for _i in _BOX_LIKE:
    _CLASS[_i] = _TERM
for _i in C.DISCS:
    _CLASS[_i] = _TERM
_CLASS[C.ID_BACK], _CLASS[C.ID_LINE] = _BACK, _SEG
_DISC = [i in C.DISCS for i in range(C.ID_BACK_SUPPORT + 1)]
_TABLES: dict = {}  # device -> the tables above as tensors
_GRIDS: dict = {}  # (device, N) -> per-grid constants


def _tables(device: torch.device) -> dict:
    """The lookup tables above as tensors on ``device`` (built once per device)."""
    t = _TABLES.get(device)
    if t is None:
        v = torch.arange(256, device=device)
        bits = ((v[:, None] >> torch.arange(8, device=device)) & 1).to(torch.uint8)
        t = {"kind": torch.from_numpy(_KIND).to(device),
             "turn": torch.tensor(_TURN, dtype=torch.float64, device=device).view(-1, 2),
             "coef": torch.from_numpy(_bound_coefficients()).view(-1, 18).to(device),
             "hp": torch.tensor([1, 2, 3, 1, 2, 3], device=device),  # columns h, p1, p2, h, p1, p2
             "lohi01": torch.tensor([0, 1, 3, 4], device=device),  # lo0, lo1, hi0, hi1 of a bound row
             "class": torch.tensor(_CLASS, device=device), "disc": torch.tensor(_DISC, device=device),
             "unpack": bits.view(torch.int64).view(256)}  # byte v -> 8 bytes, the k-th is bit k of v
        _TABLES[device] = t
    return t


def _word_dtype(nbytes: int) -> torch.dtype:
    """The widest integer type whose size divides a packed a2 row of ``nbytes`` bytes."""
    for size, dt in ((8, torch.int64), (4, torch.int32), (2, torch.int16)):
        if nbytes % size == 0:
            return dt
    return torch.uint8


def _pack(mask: torch.Tensor, dtype: torch.dtype) -> torch.Tensor:
    """(..., N) bool -> (..., words) of ``dtype``: voxel i is bit i % 8 of byte i // 8.

    The result does not depend on the machine's endianness: on little-endian machines
    the eight bool bytes of each packed byte are read as one int64 and gathered by a
    multiplication (3x faster on CPU); elsewhere through a weighted sum of bytes.
    """
    n = mask.shape[-1]
    nb = -(-n // 8)
    if nb * 8 != n:
        mask = torch.cat([mask, mask.new_zeros(*mask.shape[:-1], nb * 8 - n)], -1)
    if sys.byteorder == "little" and mask.dtype == torch.bool:
        # byte k of the word is 0 or 1; the product's top byte is sum_k b_k << k
        top = (mask.contiguous().view(torch.int64) * _GATHER_BITS).view(torch.uint8)[..., 7::8]
        return top.contiguous().view(dtype)
    weight = 1 << torch.arange(8, device=mask.device, dtype=torch.uint8)
    packed = (mask.reshape(*mask.shape[:-1], nb, 8).to(torch.uint8) * weight).sum(-1, dtype=torch.uint8)
    return packed.view(dtype)


_GATHER_BITS = 0x0102040810204080
"""Multiplier moving byte k's low bit of a little-endian int64 to bit 56 + k."""


def _grid(device: torch.device, N: int) -> dict:
    """Per-(device, N) constants: voxel centres ``x`` in reference units, the packed word
    type, and suffix tables over voxel index k in [0, N]: ``from[k]`` is a word of all
    ones at the voxels >= k (and 0 below), ``bits[k]`` the packed a2 row of the voxels
    >= k; so voxels [lo, hi) are ``table[lo] ^ table[hi]`` for lo <= hi."""
    g = _GRIDS.get((device, N))
    if g is None:
        word = _word_dtype(-(-N // 8))
        x = (torch.arange(N, device=device, dtype=torch.float64) + 0.5) * (C.GRID_SIZE / N)  # reference units
        suffix = torch.arange(N, device=device)[None, :] >= torch.arange(N + 1, device=device)[:, None]
        g = {"x": x, "word": word, "from": suffix.to(word).neg_(), "bits": _pack(suffix, word)}
        _GRIDS[device, N] = g
    return g


# ------------------------------------------------------------------ unrolling
def _rotate(row: list[int], copy: int, times: int, k: int) -> list[int]:
    row = list(row)
    if row[0] == C.ID_BASE_LINE:
        row[6] += copy * k
    else:  # Leg Line: turn the second end point about the first, in the (a1, a2) plane
        theta = math.radians(copy * 360.0 / min(max(times, 3), 6))
        dy, dz = row[5] - row[2], row[6] - row[3]
        row[5] = row[2] + int(np.rint(dy * math.cos(theta) - dz * math.sin(theta)))
        row[6] = row[3] + int(np.rint(dy * math.sin(theta) + dz * math.cos(theta)))
    return row


def _unroll(body) -> list[list[int]]:
    rows: list[list[int]] = []
    for s in body:
        if isinstance(s, Draw):
            rows.append(statement_row(s))
            continue
        inner = _unroll(s.body)
        times = int(s.times)
        if s.kind == "Translation":
            u0, u1, u2 = (int(v) for v in s.u)
            for c in range(times):
                rows += [[r[0], r[1] + c * u0, r[2] + c * u1, r[3] + c * u2, *r[4:]] for r in inner]
        else:
            rows += [_rotate(r, c, times, int(s.k)) for c in range(times) for r in inner]
    return rows


def unroll(program: Program) -> np.ndarray:
    """The primitive rows ``(P, 8)`` int64 that a program draws, loops unrolled.

    Example:
        >>> from img2prog.dsl.text import parse_program
        >>> p = parse_program('For(2, Translation, u=(0, 0, 4))\\n'
        ...                   'Draw(Leg, Cuboid, P=(-16, 0, 0), G=(8, 1, 1))\\nEndFor')
        >>> unroll(p)[:, :4].tolist()
        [[1, -16, 0, 0], [1, -16, 0, 4]]
    """
    validate(program)
    rows = _unroll(program)
    return np.asarray(rows, dtype=np.int64).reshape(-1, C.ROW_WIDTH)


# ------------------------------------------------------------------ vectorised unrolling
def turn(period: torch.Tensor, copy: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """cos and sin (float64) of copy ``copy`` of a rotated segment whose loop has period
    ``clamp(n, 3, 6)`` = ``period`` (int tensors), exactly as the executor turns it."""
    cs = _tables(period.device)["turn"].index_select(0, period.long() * (C.MAX_FOR_TIMES + 1) + copy.long())
    return cs[:, 0], cs[:, 1]


def block_kind_codes(ids: torch.Tensor) -> torch.Tensor:
    """(M, 3) int step IDs -> (M,) int64 block kind: 0 vacant or invalid, 1 ``[P, 0, 0]``,
    2 ``[T, P, 0]``, 3 ``[T, T, P]``, 4 ``[R, P, 0]`` (the rules of
    :func:`img2prog.dsl.encoding.block_kinds`, as one table lookup)."""
    V = C.VOCAB_SIZE + 2
    ids = ids.long().clamp(-1, C.VOCAB_SIZE) + 1
    return _tables(ids.device)["kind"].index_select(0, (ids[:, 0] * V + ids[:, 1]) * V + ids[:, 2])


def _unroll_flat(blocks: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Vectorised unrolling of block programs into one flat list of primitive rows.

    Args:
        blocks: (B, K, 3, 8) block form (float values are rounded).

    Returns:
        (R, 8) int64 rows and (R,) their shape index, shape-major (then block, then
        copy order); invalid blocks draw nothing.
    """
    if blocks.dim() != 4 or tuple(blocks.shape[2:]) != (C.NUM_STEPS, C.ROW_WIDTH):
        raise ShapeError(f"blocks: expected shape (B, K, {C.NUM_STEPS}, {C.ROW_WIDTH}), got {tuple(blocks.shape)}")
    if blocks.is_floating_point():
        if not torch.isfinite(blocks).all():
            raise ShapeError("blocks: expected finite values, got NaN or inf")
        blocks = blocks.round()
    B, K = blocks.shape[:2]
    blocks = blocks.long().reshape(B * K, C.NUM_STEPS * C.ROW_WIDTH)
    dev = blocks.device
    kind = block_kind_codes(blocks[:, ::C.ROW_WIDTH])
    n1 = blocks[:, 1].clamp(0, C.MAX_FOR_TIMES)
    inner = torch.where(kind == 3, blocks[:, C.ROW_WIDTH + 1].clamp(0, C.MAX_FOR_TIMES), 1)
    count = torch.where(kind >= 2, n1, 1) * inner * (kind != 0)
    blk, q = _ragged(count)  # the block of each copy (only real rows are built), its index there
    R = len(blk)
    kind, inner, n1 = kind.index_select(0, blk), inner.index_select(0, blk), n1.index_select(0, blk)
    blocks = blocks.index_select(0, blk)  # (R, 24)
    step = (kind >= 2).long() + (kind == 3).long()  # the primitive sits at step 0, 1 or 2
    rows = blocks.view(-1, C.ROW_WIDTH).index_select(0, torch.arange(R, device=dev) * C.NUM_STEPS + step)
    # translations: copy (i, j) adds i * u + j * v, u and v the offsets of steps 0 and 1
    # (j is 0 unless [T, T, P]); rotations move no P
    i, j = torch.where(kind == 4, 0, q // inner), q % inner
    u, v = blocks[:, 2:5], blocks[:, C.ROW_WIDTH + 2:C.ROW_WIDTH + 5]
    rows[:, 1:4] += i[:, None] * u + j[:, None] * v
    rot = kind == 4
    rows[:, 6] += torch.where(rot & (rows[:, 0] == C.ID_BASE_LINE), q * blocks[:, 2], 0)  # arm direction
    seg = (rot & (rows[:, 0] == C.ID_LINE)).nonzero(as_tuple=True)[0]
    if seg.numel():
        period = n1.index_select(0, seg).clamp(3, 6)
        cos, sin = turn(period, q.index_select(0, seg))
        r = rows.index_select(0, seg)
        dy = (r[:, 5] - r[:, 2]).double()
        dz = (r[:, 6] - r[:, 3]).double()
        r[:, 5] = r[:, 2] + torch.round(dy * cos - dz * sin).long()
        r[:, 6] = r[:, 3] + torch.round(dy * sin + dz * cos).long()
        rows.index_copy_(0, seg, r)
    return rows, torch.div(blk, K, rounding_mode="floor")


def _ragged(count: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """(n,) counts -> (sum,) owner ``repeat_interleave(arange(n), count)`` and (sum,) each
    entry's index within its owner.  By searchsorted: repeat_interleave's CPU kernel
    goes multi-threaded at any size (a thread wake-up per call: milliseconds when the
    cores are busy)."""
    end = count.cumsum(0)
    total = int(end[-1]) if end.numel() else 0
    owner = torch.searchsorted(end, torch.arange(total, device=count.device), right=True)
    return owner, torch.arange(total, device=count.device) - (end - count).index_select(0, owner)


def _starts(shape: torch.Tensor, B: int) -> tuple[torch.Tensor, torch.Tensor]:
    """Rows per shape (B,) and each row's rank within its shape, for shape-major rows."""
    n = torch.bincount(shape, minlength=B)
    return n, torch.arange(shape.numel(), device=shape.device) - (n.cumsum(0) - n).index_select(0, shape)


def unroll_blocks(blocks: torch.Tensor) -> torch.Tensor:
    """Vectorised unrolling of block programs.

    Args:
        blocks: (B, K, 3, 8) block form (float values are rounded).

    Returns:
        (B, P, 8) int64 primitive rows, padded with ID 0; invalid blocks draw nothing.
    """
    rows, shape = _unroll_flat(blocks)
    B = blocks.shape[0]
    n, rank = _starts(shape, B)
    out = rows.new_zeros(B, max(int(n.max()) if B else 0, 1), C.ROW_WIDTH)
    out[shape, rank] = rows
    return out


# ------------------------------------------------------------------ drawing
def _bounds(rows: torch.Tensor, tab: dict) -> torch.Tensor:
    """[lo0, lo1, lo2, hi0, hi1, hi2] bounds, in reference units, of box-like rows (R, 8): (R, 6)."""
    sid = rows[:, 0]
    e = torch.where(sid == C.ID_BASE_LINE, 19 + torch.remainder(rows[:, 6], 4), sid)  # arms: by direction
    c = tab["coef"].index_select(0, e).view(-1, 3, 6)
    b = rows.index_select(1, tab["hp"])
    b[:, 3] += rows[:, 4]
    return b + rows[:, 5, None] * c[:, 0] + rows[:, 6, None] * c[:, 1] + c[:, 2]


def row_bounds(rows: torch.Tensor) -> torch.Tensor:
    """(R, 8) rows -> (R, 6) int64 ``[lo0, lo1, lo2, hi0, hi1, hi2]`` in reference units:
    the box of a box-like row, a disc's enclosing square, an untilted back's box.  Only
    meaningful for those rows (a tilted back's a1 shifts per layer; segments are not boxes)."""
    return _bounds(rows, _tables(rows.device))


def _voxel_bounds(bounds: torch.Tensor, x: torch.Tensor) -> torch.Tensor:
    """Reference-unit bounds (..., 2k) as [lo..., hi...] -> voxel index bounds in [0, N]:
    voxel i is in [lo, hi) exactly when lo <= x[i] < hi; hi is raised to lo when below."""
    i = torch.searchsorted(x, bounds.double().contiguous())  # number of centres below each bound
    k = i.shape[-1] // 2
    i[..., k:] = torch.maximum(i[..., k:], i[..., :k])
    return i


def _interval(lo: torch.Tensor, hi: torch.Tensor, x: torch.Tensor) -> torch.Tensor:
    """(...,) bounds and (N,) centres -> (..., N) bool: lo <= x < hi."""
    return (x >= lo.unsqueeze(-1)) & (x < hi.unsqueeze(-1))


def _back_mask(rows: torch.Tensor, x: torch.Tensor) -> torch.Tensor:
    """(L, 8) tilted backs -> (L, N, N) bool (a0, a1) masks; a1 shifts per layer."""
    h, s1, t, r1, g = rows[:, [1, 2, 4, 5, 7]].double().unbind(1)
    lo0 = C.CENTER + h
    layer = torch.floor(x - lo0[:, None])  # k of each voxel layer
    shift = torch.round(g[:, None] * layer / t.clamp(min=1)[:, None])  # t <= 0 draws nothing anyway
    start = C.CENTER + s1[:, None] + shift  # (L, N) per a0 layer
    start = torch.where(_interval(lo0, lo0 + t, x), start, math.inf)  # layers outside the back: empty
    return (x >= start[..., None]) & (x < (start + r1[:, None])[..., None])  # (L, N0, N1)


def _disc_mask(rows: torch.Tensor, x: torch.Tensor) -> torch.Tensor:
    """(L, 8) discs -> (L, N, N) bool (a1, a2) masks."""
    c1 = (C.CENTER + rows[:, 2]).double()
    c2 = (C.CENTER + rows[:, 3]).double()
    rad = C.DISC_RADIUS_SCALE * rows[:, 5].double()
    d1 = (x - c1[:, None]) ** 2
    d2 = (x - c2[:, None]) ** 2
    return (d1.unsqueeze(-1) + d2.unsqueeze(-2)) <= (rad * rad)[:, None, None]


def _segment_voxel_lists(rows: torch.Tensor, N: int) -> tuple[torch.Tensor, torch.Tensor]:
    """The voxels of segment rows (L, 8) on an N^3 grid: (V,) the row of each, in row
    order, and (V,) its flat index in one grid.

    Each distinct row's voxels are kept (:data:`_KEPT_ROWS` rows per grid and device):
    a search's candidates share their segments (a star base's spokes in every
    candidate), and a segment costs a few dozen tensor operations where a box costs a
    few.  Rows with values outside -128..127 (a segment copied far out of the grid) are
    drawn and not kept.
    """
    dev = rows.device
    v = rows[:, 1:] + 128  # the ID is 17 throughout: the other 7 values, a byte each, are the key
    if bool(((v < 0) | (v > 255)).any()):
        return _segment_voxels(rows, N, C.GRID_SIZE / N)
    key, inv = torch.unique((v * _BYTE_WEIGHTS.to(dev)).sum(1), return_inverse=True)
    keys = key.tolist()
    cache = _KEPT.setdefault((dev, N), {})
    miss = [i for i, k in enumerate(keys) if k not in cache]
    new = {}
    if miss:
        first = torch.full((len(keys),), len(rows), device=dev).scatter_reduce(
            0, inv, torch.arange(len(rows), device=dev), "amin")  # a row of each key
        seg, flat = _segment_voxels(rows.index_select(0, first[miss]), N, C.GRID_SIZE / N)
        new = dict(zip((keys[i] for i in miss), flat.split(torch.bincount(seg, minlength=len(miss)).tolist())))
    lists = [new[k] if k in new else cache[k] for k in keys]
    if len(cache) + len(new) > _KEPT_ROWS:
        cache.clear()
    if len(new) <= _KEPT_ROWS:
        cache.update(new)
    # row j's voxels: those of its key, in order
    count = torch.tensor([len(t) for t in lists], device=dev)
    j, p = _ragged(count.index_select(0, inv))
    first = (count.cumsum(0) - count).index_select(0, inv)  # where each row's key's voxels begin
    return j, torch.cat(lists).index_select(0, first.index_select(0, j) + p)


_BYTE_WEIGHTS = 1 << torch.arange(0, 56, 8)
_KEPT: dict = {}
_KEPT_ROWS = 4096
"""Segments whose voxels :func:`_segment_voxel_lists` keeps per (device, N) (a few MB)."""


def forget_kept_drawings() -> None:
    """Drop the segment drawings kept between calls (memory back; what a benchmark of
    the cold path clears before each call)."""
    _KEPT.clear()


def _segment_voxels(rows: torch.Tensor, N: int, scale: float) -> tuple[torch.Tensor, torch.Tensor]:
    """The voxels of segment rows (L, 8) on an N^3 grid: (V,) row index, sorted, and
    (V,) flat voxel index.  Each segment is evaluated on the window of its bounding box
    grown by r; segments go in groups of similar window size (sorted by volume, about
    ``_SEGMENT_BUDGET`` window voxels a group), so one long or thick segment does not
    make every other segment pay for its window."""
    ae = rows[:, 1:8].double()
    a = ae[:, :3] + (C.CENTER + 0.5)  # (L, 3) end points, reference units
    e = ae[:, 3:6] + (C.CENTER + 0.5)
    r = ae[:, 6].abs()
    lo = torch.minimum(a, e) - r[:, None]
    hi = torch.maximum(a, e) + r[:, None]
    ilo = torch.floor(lo / scale - 0.5).long().clamp(0, N)  # voxel index windows
    ihi = (torch.ceil(hi / scale - 0.5).long() + 1).clamp(0, N)
    vol = (ihi - ilo).clamp(min=1).prod(1)
    order = vol.argsort()
    sizes = vol[order].tolist()
    start = 0
    segs, flats = [], []
    while start < len(sizes):
        stop = start + 1
        while stop < len(sizes) and (stop + 1 - start) * sizes[stop] <= _SEGMENT_BUDGET:
            stop += 1
        j = order[start:stop]
        l, f = _segment_group_voxels(N, a[j], e[j], r[j], ilo[j], ihi[j], scale)
        segs.append(j.index_select(0, l))
        flats.append(f)
        start = stop
    seg, flat = torch.cat(segs), torch.cat(flats)
    by = torch.argsort(seg, stable=True)
    return seg.index_select(0, by), flat.index_select(0, by)


_SEGMENT_BUDGET = 1 << 21
"""Window voxels evaluated at once by :func:`_segment_voxels` (memory: ~50 bytes each)."""


def _segment_group_voxels(N, a, e, r, ilo, ihi, scale) -> tuple[torch.Tensor, torch.Tensor]:
    d = e - a
    dd = (d * d).sum(-1)
    w = (ihi - ilo).amax(0).clamp(min=1).tolist()
    g = ilo[:, :, None] + torch.arange(max(w), device=a.device)  # (L, 3, w) voxel indices
    # offsets from the first end point; NaN outside a segment's window fails every test below
    p = torch.where(g < ihi[:, :, None], (g.double() + 0.5) * scale, math.nan) - a[:, :, None]
    # all products of an offset and a component of d at once: p_i d_i, p_i d_(i+1), p_i d_(i+2)
    pd = p[:, None] * d[:, (0, 1, 2, 1, 2, 0, 2, 0, 1), None].view(-1, 3, 3, 1)  # (L, 3, 3, w)

    def axis(t, i):  # (L, w) values along axis i -> broadcastable (L, w0, w1, w2)
        return t[:, : w[i]].view(t.shape[0], *[w[i] if k == i else 1 for k in range(3)])

    (P0dx, P1dy, P2dz), (P0dy, P1dz, P2dx), (P0dz, P1dx, P2dy) = (
        [axis(pd[:, k, i], i) for i in range(3)] for k in range(3))
    proj = P0dx + P1dy + P2dz
    cross2 = (P1dz - P2dy) ** 2 + (P2dx - P0dz) ** 2 + (P0dy - P1dx) ** 2
    rr = (r * r)[:, None, None, None]
    ddv = dd[:, None, None, None]
    on = (cross2 <= rr * ddv + C.GEOMETRY_EPS) & (proj >= -C.GEOMETRY_EPS) & (proj <= ddv + C.GEOMETRY_EPS)
    if bool((dd == 0).any()):  # both end points equal: a ball
        P0, P1, P2 = (axis(p[:, i], i) for i in range(3))
        on = torch.where(ddv == 0, P0 ** 2 + P1 ** 2 + P2 ** 2 <= rr, on)
    l, i0, i1, i2 = on.nonzero(as_tuple=True)
    corner = (ilo[:, 0] * N + ilo[:, 1]) * N + ilo[:, 2]  # flat index of each window's corner
    return l, corner.index_select(0, l) + (i0 * N + i1) * N + i2


def _draw(rows: torch.Tensor, shape: torch.Tensor, B: int, N: int, packed: bool = False) -> torch.Tensor:
    """Draw flat primitive rows (R, 8) int64 (IDs 0..18) of shapes ``shape`` (R,),
    shape-major (non-decreasing), into (B, N, N, N) bool occupancy, or with ``packed``
    (B, N, N, ceil(N / 8)) uint8 bits (:func:`_pack`)."""
    dev = rows.device
    tab, grid = _tables(dev), _grid(dev, N)
    x, word = grid["x"], grid["word"]
    nb = -(-N // 8)  # bytes of a packed a2 row
    nw = grid["bits"].shape[-1]

    # rows grouped by class (stable, so each group stays shape-major)
    cls = tab["class"].index_select(0, rows[:, 0])
    by_cls = torch.argsort(cls, stable=True)
    rows, shape = rows.index_select(0, by_cls), shape.index_select(0, by_cls)
    n_term, n_back, n_seg, _ = torch.bincount(cls, minlength=4).tolist()
    tr, ts = rows[:n_term], shape[:n_term]
    br, bs = rows[n_term:n_term + n_back], shape[n_term:n_term + n_back]

    # Shapes are ordered by their number of term rows, most first, and the term rows
    # by (rank within their shape, shape): then the p-th rows of all shapes are one
    # contiguous slice and land on the prefix acc[:n_p] (no work on padding).
    n, rank = _starts(ts, B)
    order = torch.argsort(n, descending=True, stable=True)
    slot = torch.empty_like(order).scatter_(0, order, torch.arange(B, device=dev))  # shape -> row of acc
    sizes = torch.bincount(rank).tolist() if n_term else [0]  # n_p: shapes with a p-th term row
    acc = torch.empty(B, N, N, nw, dtype=word, device=dev)
    acc[0 if n_back else sizes[0]:].zero_()  # the first term rows overwrite acc[:n_0] when there are no backs

    # the tilted backs, mask(a0, a1) x interval(a2), written first into the empty acc
    if n_back:
        lo2 = C.CENTER + br[:, 3]
        i2 = _voxel_bounds(torch.stack([lo2, lo2 + br[:, 6]], 1), x)
        bits2 = grid["bits"].index_select(0, i2[:, 0]) ^ grid["bits"].index_select(0, i2[:, 1])  # (L, nw)
        words = torch.where(_back_mask(br, x)[..., None], bits2[:, None, None, :], 0)  # (L, N, N, nw)
        bslot = slot.index_select(0, bs)
        if not bool((bs[1:] == bs[:-1]).any()):
            acc.index_copy_(0, bslot, words)
        else:  # index_copy_ keeps one of repeated indices: a shape's backs go in by rank
            _, brank = _starts(bs, B)
            for r in range(int(brank.max()) + 1):
                sel = (brank == r).nonzero(as_tuple=True)[0]
                idx = bslot.index_select(0, sel)
                acc.index_copy_(0, idx, acc.index_select(0, idx) | words.index_select(0, sel))

    # the terms interval(a0) x words(a1): m0 all bits on or off per a0 layer, w the
    # packed a2 row per a1 (the a2 interval on the a1 interval, or a disc's rows)
    if n_term:
        tr = tr.index_select(0, torch.argsort(rank * B + slot.index_select(0, ts)))
        i = _voxel_bounds(_bounds(tr, tab), x)  # (T, 6) voxel bounds [lo0, lo1, lo2, hi0, hi1, hi2]
        m = grid["from"].index_select(0, i.index_select(1, tab["lohi01"]).view(-1)).view(-1, 2, 2, N)
        m0, m1 = (m[:, 0] ^ m[:, 1]).unbind(1)  # (T, N) each: all ones on the a0 / a1 interval
        bits2 = grid["bits"].index_select(0, i[:, 2]) ^ grid["bits"].index_select(0, i[:, 5])  # (T, nw)
        w = m1[:, :, None] & bits2[:, None, :]  # (T, N, nw)
        disc = tab["disc"].index_select(0, tr[:, 0]).nonzero(as_tuple=True)[0]
        if disc.numel():  # a disc's a2 row depends on a1
            w.index_copy_(0, disc, _pack(_disc_mask(tr.index_select(0, disc), x), word))
        # row p of every shape: acc[:k] |= m0 (x) w, through one reused buffer
        m0, w = m0[:, :, None, None], w[:, None]  # (T, N, 1, 1) and (T, 1, N, nw)
        tmp = torch.empty_like(acc[: sizes[0]]) if n_back or len(sizes) > 1 else None
        start = 0
        for p, k in enumerate(sizes):
            if p == 0 and not n_back:  # nothing to OR with yet
                torch.bitwise_and(m0[:k], w[:k], out=acc[:k])
            else:
                t = tmp[:k]
                torch.bitwise_and(m0[start:start + k], w[start:start + k], out=t)
                acc[:k].bitwise_or_(t)
            start += k

    # unpack: back to batch order, then each byte to 8 bools through the table
    by = acc.view(torch.uint8).index_select(0, slot)  # (B, N, N, nb)
    if packed and not n_seg:
        return by

    def unpack(b: torch.Tensor) -> torch.Tensor:
        occ = tab["unpack"].index_select(0, b.reshape(-1).int()).view(torch.bool).view(len(b), N, N, nb * 8)
        return occ[..., :N].contiguous() if nb * 8 != N else occ

    # free segments
    lo = n_term + n_back
    seg_shape = shape[lo:lo + n_seg]
    row, flat = _segment_voxel_lists(rows[lo:lo + n_seg], N) if n_seg else (shape[:0], shape[:0])
    if packed:  # only the shapes with segments are unpacked, drawn on and packed again
        sb, local = torch.unique_consecutive(seg_shape, return_inverse=True)  # rows are shape-major
        occ = unpack(by.index_select(0, sb))
        occ.view(-1)[flat + local.index_select(0, row) * N ** 3] = True
        return by.index_copy_(0, sb, _pack(occ, torch.uint8))
    occ = unpack(by)
    if n_seg:
        occ.view(-1)[flat + seg_shape.index_select(0, row) * N ** 3] = True
    return occ


@torch.no_grad()
def draw_primitives(rows: torch.Tensor, *, size: int = C.GRID_SIZE) -> torch.Tensor:
    """Draw unrolled primitive rows.

    Args:
        rows: (B, P, 8) statement rows without loops (ID 0 rows draw nothing;
            float values are rounded).
        size: N, the side of the output grid.

    Returns:
        (B, N, N, N) bool occupancy indexed [a0, a1, a2], on ``rows.device``.
    """
    if rows.dim() != 3 or rows.shape[-1] != C.ROW_WIDTH:
        raise ShapeError(f"rows: expected shape (B, P, {C.ROW_WIDTH}), got {tuple(rows.shape)}")
    if not isinstance(size, int) or size < 1:
        raise ShapeError(f"size: expected a positive int, got {size!r}")
    if rows.is_floating_point():
        if not torch.isfinite(rows).all():
            raise ShapeError("rows: expected finite values, got NaN or inf")
        rows = rows.round()
    rows = rows.long()
    sid = rows[..., 0]
    if bool(((sid < 0) | (sid > C.ID_BACK_SUPPORT)).any()):
        bad = int(sid[(sid < 0) | (sid > C.ID_BACK_SUPPORT)][0])
        raise ShapeError(f"rows: expected draw IDs 0..18 (loops unrolled), got ID {bad}")
    b, p = (sid != 0).nonzero(as_tuple=True)
    return _draw(rows[b, p], b, rows.shape[0], size)


# ------------------------------------------------------------------ front door
def _rows_of(programs: Sequence[Program], device) -> tuple[torch.Tensor, torch.Tensor]:
    """Programs -> flat unrolled rows (R, 8) and their shape index (R,)."""
    rows: list[list[int]] = []
    counts = []
    for p in programs:
        validate(p)
        r = _unroll(p)
        rows += r
        counts.append(len(r))
    flat = np.fromiter(itertools.chain.from_iterable(rows), dtype=np.int64, count=C.ROW_WIDTH * len(rows))
    shape = np.repeat(np.arange(len(counts)), counts)
    return (torch.from_numpy(flat).view(-1, C.ROW_WIDTH).to(device), torch.from_numpy(shape).to(device))


@torch.no_grad()
def execute(programs, *, size: int = C.GRID_SIZE, device: Device | None = None,
            packed: bool = False) -> torch.Tensor:
    """Execute programs to occupancy grids.

    Args:
        programs: one program (a tuple of statements), a list of them, or a tensor /
            array of blocks ``(B, K, 3, 8)`` or ``(K, 3, 8)``.
        size: N, the side of the grid (coordinates scale by N / 32).
        device: where to compute; defaults to the tensor's device, else CPU.

        packed: return the grids bit-packed along a2 instead, (B, N, N, ceil(N / 8))
            uint8: voxel ``[i, j, k]`` is bit ``k % 8`` of byte ``[i, j, k // 8]`` (a
            search scoring many programs moves eight times fewer bytes).

    Returns:
        (B, N, N, N) bool occupancy indexed [a0, a1, a2] (B = 1 for one program).

    Example:
        >>> from img2prog.dsl.text import parse_program
        >>> p = parse_program("Draw(Top, Square, P=(0, 0, 0), G=(1, 2))")
        >>> int(execute(p).sum())
        16
    """
    if not isinstance(size, int) or size < 1:
        raise ShapeError(f"size: expected a positive int, got {size!r}")
    if isinstance(programs, np.ndarray):
        programs = torch.from_numpy(programs)
    if isinstance(programs, torch.Tensor):
        t = programs.to(device) if device is not None else programs
        if t.dim() == 3 and tuple(t.shape[1:]) == (C.NUM_STEPS, C.ROW_WIDTH):
            t = t.unsqueeze(0)  # one program
        rows, shape = _unroll_flat(t)
        return _draw(rows, shape, t.shape[0], size, packed)
    if isinstance(programs, tuple) and (not programs or isinstance(programs[0], (Draw, For))):
        programs = [programs]
    if not isinstance(programs, (list, tuple)):
        raise ProgramError(f"execute: expected programs or a blocks tensor, got {type(programs).__name__}")
    dev = torch.device(device) if device is not None else torch.device("cpu")
    rows, shape = _rows_of(programs, dev)
    return _draw(rows, shape, len(programs), size, packed)
