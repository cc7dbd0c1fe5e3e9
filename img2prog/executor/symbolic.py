"""The symbolic executor: programs -> voxel occupancy, batched and vectorised.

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
are drawn on a small window around each one (in torch, and kept) and their bits set.
The grids are built on the host in numpy and moved to the device packed: a search
executes many small batches, where numpy's per-call cost wins.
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
# Drawing runs on the host, in numpy, whatever the device the grids go to: a search
# executes hundreds of small batches a second, and a numpy call costs a fraction of a
# torch one (measured: the executor's 881 calls of `bench infer` 37% cheaper than the
# same algorithm in torch); the grids move to the device once, at the end.
# Block kind by its three step IDs, each clamped to [-1, 22] and shifted by 1 (so 0 and
# 23 stand for every out-of-range ID); taken from block_kinds, so the rules live there.
_IDS = np.arange(-1, C.VOCAB_SIZE + 1)
_KIND = np.asarray(block_kinds(np.stack(np.meshgrid(_IDS, _IDS, _IDS, indexing="ij"), -1)),
                   dtype=np.int64).reshape(-1)

# cos and sin of copy q of a rotated segment, by period clamp(n, 3, 6), computed as the
# program path does (math.radians of q * 360 / period) so blocks and programs round alike
_TURN = np.asarray([[(math.cos(a), math.sin(a)) for a in (math.radians(q * 360.0 / max(period, 3))
                                                          for q in range(C.MAX_FOR_TIMES + 1))]
                    for period in range(7)], dtype=np.float64).reshape(-1, 2)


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


_COEF = _bound_coefficients().reshape(-1, 3, 6)
_HP = np.array([1, 2, 3, 1, 2, 3])  # the columns h, p1, p2, h, p1, p2 of a row

# Rows by how they are drawn: outer-product terms (boxes, arms, sideboards, discs),
# tilted backs, free segments; anything else (ID 0) draws nothing.
_TERM, _BACK, _SEG, _NONE = 0, 1, 2, 3
_CLASS = np.full(C.ID_BACK_SUPPORT + 1, _NONE, dtype=np.int64)
_CLASS[_BOX_LIKE] = _TERM
_CLASS[sorted(C.DISCS)] = _TERM
_CLASS[C.ID_BACK], _CLASS[C.ID_LINE] = _BACK, _SEG
_DISC = np.zeros(C.ID_BACK_SUPPORT + 1, dtype=bool)
_DISC[sorted(C.DISCS)] = True
_ON_DEVICE: dict = {}  # device -> the tables torch code reads there
_GRIDS: dict = {}  # N -> per-grid constants


def _device_tables(device: torch.device) -> dict:
    """The tables torch code uses on ``device`` (built once per device): ``kind``
    (:data:`_KIND`), ``turn`` (:data:`_TURN`) and ``unpack``, byte v -> 8 bytes (as one
    int64), the k-th bit k of v."""
    t = _ON_DEVICE.get(device)
    if t is None:
        v = torch.arange(256, device=device)
        bits = ((v[:, None] >> torch.arange(8, device=device)) & 1).to(torch.uint8)
        t = {"kind": torch.from_numpy(_KIND).to(device), "turn": torch.from_numpy(_TURN).to(device),
             "unpack": bits.view(torch.int64).view(256)}
        _ON_DEVICE[device] = t
    return t


def _word_dtype(nbytes: int) -> np.dtype:
    """The widest integer type whose size divides a packed a2 row of ``nbytes`` bytes."""
    for size, dt in ((8, np.int64), (4, np.int32), (2, np.int16)):
        if nbytes % size == 0:
            return np.dtype(dt)
    return np.dtype(np.uint8)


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


def _pack_np(mask: np.ndarray, dtype: np.dtype) -> np.ndarray:
    """:func:`_pack` in numpy: (..., N) bool -> (..., words) of ``dtype``."""
    return np.ascontiguousarray(np.packbits(mask, axis=-1, bitorder="little")).view(dtype)


def _grid(N: int) -> dict:
    """Per-N constants: voxel centres ``x`` in reference units, the packed word type,
    and suffix tables over voxel index k in [0, N]: ``from[k]`` is a word of all ones
    at the voxels >= k (and 0 below), ``bits[k]`` the packed a2 row of the voxels >= k;
    so voxels [lo, hi) are ``table[lo] ^ table[hi]`` for lo <= hi."""
    g = _GRIDS.get(N)
    if g is None:
        word = _word_dtype(-(-N // 8))
        x = (np.arange(N, dtype=np.float64) + 0.5) * (C.GRID_SIZE / N)  # reference units
        suffix = np.arange(N)[None, :] >= np.arange(N + 1)[:, None]
        g = {"x": x, "word": word, "from": -suffix.astype(word), "bits": _pack_np(suffix, word)}
        _GRIDS[N] = g
    return g


def _clip(a: np.ndarray, lo: int, hi: int) -> np.ndarray:
    return np.minimum(np.maximum(a, lo), hi)  # (np.clip costs several times more on small arrays)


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
    cs = _device_tables(period.device)["turn"].index_select(0, period.long() * (C.MAX_FOR_TIMES + 1) + copy.long())
    return cs[:, 0], cs[:, 1]


def block_kind_codes(ids: torch.Tensor) -> torch.Tensor:
    """(M, 3) int step IDs -> (M,) int64 block kind: 0 vacant or invalid, 1 ``[P, 0, 0]``,
    2 ``[T, P, 0]``, 3 ``[T, T, P]``, 4 ``[R, P, 0]`` (the rules of
    :func:`img2prog.dsl.encoding.block_kinds`, as one table lookup; the neural
    executor's unrolling, on its device)."""
    V = C.VOCAB_SIZE + 2
    ids = ids.long().clamp(-1, C.VOCAB_SIZE) + 1
    return _device_tables(ids.device)["kind"].index_select(0, (ids[:, 0] * V + ids[:, 1]) * V + ids[:, 2])


def _host_blocks(blocks: torch.Tensor) -> np.ndarray:
    """(B, K, 3, 8) blocks (float values are rounded) -> int64 numpy on the host,
    checked (a view of the tensor where it is one already)."""
    if blocks.dim() != 4 or tuple(blocks.shape[2:]) != (C.NUM_STEPS, C.ROW_WIDTH):
        raise ShapeError(f"blocks: expected shape (B, K, {C.NUM_STEPS}, {C.ROW_WIDTH}), got {tuple(blocks.shape)}")
    if blocks.is_floating_point():
        if not torch.isfinite(blocks).all():
            raise ShapeError("blocks: expected finite values, got NaN or inf")
        blocks = blocks.round()
    return blocks.detach().long().cpu().numpy()


def _unroll_flat(blocks: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Vectorised unrolling of block programs into one flat list of primitive rows.

    Args:
        blocks: (B, K, 3, 8) int64 block form (:func:`_host_blocks`; not written to).

    Returns:
        (R, 8) int64 rows and (R,) their shape index, shape-major (then block, then
        copy order); invalid blocks draw nothing.
    """
    B, K = blocks.shape[:2]
    blocks = blocks.reshape(B * K, C.NUM_STEPS * C.ROW_WIDTH)
    ids = _clip(blocks[:, ::C.ROW_WIDTH], -1, C.VOCAB_SIZE) + 1
    V = C.VOCAB_SIZE + 2
    kind = _KIND[(ids[:, 0] * V + ids[:, 1]) * V + ids[:, 2]]  # 0 none, 1 [P], 2 [T, P], 3 [T, T, P], 4 [R, P]
    n1 = _clip(blocks[:, 1], 0, C.MAX_FOR_TIMES)
    inner = np.where(kind == 3, _clip(blocks[:, C.ROW_WIDTH + 1], 0, C.MAX_FOR_TIMES), 1)
    count = np.where(kind >= 2, n1, 1) * inner * (kind != 0)
    blk, q = _ragged(count)  # the block of each copy (only real rows are built), its index there
    kind, inner, n1 = kind[blk], inner[blk], n1[blk]
    blocks = blocks[blk]  # (R, 24)
    step = (kind >= 2).astype(np.int64) + (kind == 3)  # the primitive sits at step 0, 1 or 2
    rows = blocks.reshape(-1, C.ROW_WIDTH)[np.arange(len(blk)) * C.NUM_STEPS + step]
    # translations: copy (i, j) adds i * u + j * v, u and v the offsets of steps 0 and 1
    # (j is 0 unless [T, T, P]); rotations move no P
    i, j = np.where(kind == 4, 0, q // inner), q % inner
    rows[:, 1:4] += i[:, None] * blocks[:, 2:5] + j[:, None] * blocks[:, C.ROW_WIDTH + 2:C.ROW_WIDTH + 5]
    rot = kind == 4
    arm = np.flatnonzero(rot & (rows[:, 0] == C.ID_BASE_LINE))
    rows[arm, 6] += q[arm] * blocks[arm, 2]  # an arm's direction
    seg = np.flatnonzero(rot & (rows[:, 0] == C.ID_LINE))
    if seg.size:
        cs = _TURN[_clip(n1[seg], 3, 6) * (C.MAX_FOR_TIMES + 1) + q[seg]]
        r = rows[seg]
        dy = (r[:, 5] - r[:, 2]).astype(np.float64)
        dz = (r[:, 6] - r[:, 3]).astype(np.float64)
        r[:, 5] = r[:, 2] + np.rint(dy * cs[:, 0] - dz * cs[:, 1]).astype(np.int64)
        r[:, 6] = r[:, 3] + np.rint(dy * cs[:, 1] + dz * cs[:, 0]).astype(np.int64)
        rows[seg] = r
    return rows, blk // K


def _ragged(count: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(n,) counts -> (sum,) owner ``repeat(arange(n), count)`` and (sum,) each entry's
    index within its owner."""
    owner = np.repeat(np.arange(len(count)), count)
    return owner, np.arange(len(owner)) - (np.cumsum(count) - count)[owner]


def _starts(shape: np.ndarray, B: int) -> tuple[np.ndarray, np.ndarray]:
    """Rows per shape (B,) and each row's rank within its shape, for shape-major rows."""
    n = np.bincount(shape, minlength=B)
    return n, np.arange(len(shape)) - (np.cumsum(n) - n)[shape]


def unroll_blocks(blocks: torch.Tensor) -> torch.Tensor:
    """Vectorised unrolling of block programs.

    Args:
        blocks: (B, K, 3, 8) block form (float values are rounded).

    Returns:
        (B, P, 8) int64 primitive rows, padded with ID 0, on ``blocks.device``; invalid
        blocks draw nothing.
    """
    rows, shape = _unroll_flat(_host_blocks(blocks))
    B = blocks.shape[0]
    n, rank = _starts(shape, B)
    out = np.zeros((B, max(int(n.max()) if B else 0, 1), C.ROW_WIDTH), dtype=np.int64)
    out[shape, rank] = rows
    return torch.from_numpy(out).to(blocks.device)


# ------------------------------------------------------------------ drawing
def _bounds(rows: np.ndarray) -> np.ndarray:
    """[lo0, lo1, lo2, hi0, hi1, hi2] bounds, in reference units, of box-like rows (R, 8): (R, 6)."""
    sid = rows[:, 0]
    e = np.where(sid == C.ID_BASE_LINE, 19 + np.remainder(rows[:, 6], 4), sid)  # arms: by direction
    c = _COEF[e]
    b = rows[:, _HP]
    b[:, 3] += rows[:, 4]
    return b + rows[:, 5, None] * c[:, 0] + rows[:, 6, None] * c[:, 1] + c[:, 2]


def row_bounds(rows: torch.Tensor) -> torch.Tensor:
    """(R, 8) rows -> (R, 6) int64 ``[lo0, lo1, lo2, hi0, hi1, hi2]`` in reference units:
    the box of a box-like row, a disc's enclosing square, an untilted back's box.  Only
    meaningful for those rows (a tilted back's a1 shifts per layer; segments are not boxes)."""
    return torch.from_numpy(_bounds(rows.detach().long().cpu().numpy())).to(rows.device)


def _voxel_bounds(bounds: np.ndarray, x: np.ndarray) -> np.ndarray:
    """Reference-unit bounds (..., 2k) as [lo..., hi...] -> voxel index bounds in [0, N]:
    voxel i is in [lo, hi) exactly when lo <= x[i] < hi; hi is raised to lo when below."""
    i = np.searchsorted(x, bounds.astype(np.float64))  # number of centres below each bound
    k = i.shape[-1] // 2
    i[..., k:] = np.maximum(i[..., k:], i[..., :k])
    return i


def _back_words(rows: np.ndarray, g: dict) -> np.ndarray:
    """(L, 8) tilted backs -> (L, N, N, words) their packed drawings (:func:`_draw_backs`),
    each distinct row's kept (:data:`_KEPT_ROWS` per grid: a search's candidates share
    their backs, and a back costs several times a box)."""
    return np.stack(_kept(("back", len(g["x"])), rows, lambda r: list(_draw_backs(r, g))))


def _kept(kind: tuple, rows: np.ndarray, draw) -> list:
    """Each row's drawing (``draw(rows)``: one per row, in order), the distinct rows'
    kept between calls in ``_KEPT[kind]`` (up to :data:`_KEPT_ROWS`; cleared when full)."""
    cache = _KEPT.setdefault(kind, {})
    keys = [r.tobytes() for r in rows]
    new: dict = {}
    for i, k in enumerate(keys):
        if k not in cache and k not in new:
            new[k] = i
    if new:
        new = dict(zip(new, draw(rows[list(new.values())])))
    out = [new[k] if k in new else cache[k] for k in keys]
    if len(cache) + len(new) > _KEPT_ROWS:
        cache.clear()
    if len(new) <= _KEPT_ROWS:
        cache.update(new)
    return out


def _draw_backs(rows: np.ndarray, g: dict) -> np.ndarray:
    """(L, 8) tilted backs -> (L, N, N, words) their packed drawings: per a0 layer, the
    a1 interval shifted by that layer's share of the tilt, by a2 interval.

    Exactly the reference's ``draw_tilt_back``: layer k of t (a0 = 16 + h + k) starts
    its a1 interval at ``16 + rint(g / t * k + s1)``, in float64 and in that order, so
    an exact half rounds to the even start (``s1`` is inside the rounding: with s1 odd a
    half shift rounds up, with s1 even down); and a layer below the grid is not cut off
    but drawn on a0 = 0 (the reference clamps the layer index), so a0 = 0 holds the
    union of every layer at or below it."""
    x = g["x"]
    h, s1, t, r1, tilt = (rows[:, c].astype(np.float64) for c in (1, 2, 4, 5, 7))
    lo0 = C.CENTER + h
    layer = np.floor(x - lo0[:, None])  # k of each voxel layer
    amount = np.divide(tilt, t, out=tilt.copy(), where=t != 0)  # g / t (g when t = 0: no layers then)
    start = C.CENTER + np.rint(amount[:, None] * layer + s1[:, None])  # (L, N)
    i1 = _voxel_bounds(np.stack([start, start + r1[:, None]], -1), x)  # (L, N, 2)
    i1[(x < lo0[:, None]) | (x >= (lo0 + t)[:, None])] = 0  # layers outside the back: empty
    m1 = g["from"][i1[..., 0]] ^ g["from"][i1[..., 1]]  # (L, N, N) the a1 interval per a0 layer
    below = np.flatnonzero((lo0 < 0) & (t > 0))
    if below.size:  # layers k with a0 = 16 + h + k <= 0 all land on a0 = 0
        first = x < 1  # the voxel layers of reference layer 0
        for l in below.tolist():
            k = np.arange(min(int(t[l]), 1 - int(lo0[l])), dtype=np.float64)
            sk = C.CENTER + np.rint(amount[l] * k + s1[l])
            ik = _voxel_bounds(np.stack([sk, sk + r1[l]], -1), x)  # (K, 2)
            m1[l, first] |= np.bitwise_or.reduce(g["from"][ik[:, 0]] ^ g["from"][ik[:, 1]], axis=0)
    lo2 = C.CENTER + rows[:, 3]
    i2 = _voxel_bounds(np.stack([lo2, lo2 + rows[:, 6]], 1), x)
    bits2 = g["bits"][i2[:, 0]] ^ g["bits"][i2[:, 1]]  # (L, words)
    return m1[..., None] & bits2[:, None, None, :]


def _disc_mask(rows: np.ndarray, x: np.ndarray) -> np.ndarray:
    """(L, 8) discs -> (L, N, N) bool (a1, a2) masks."""
    c1 = (C.CENTER + rows[:, 2]).astype(np.float64)
    c2 = (C.CENTER + rows[:, 3]).astype(np.float64)
    rad = C.DISC_RADIUS_SCALE * rows[:, 5].astype(np.float64)
    d1 = (x - c1[:, None]) ** 2
    d2 = (x - c2[:, None]) ** 2
    return (d1[:, :, None] + d2[:, None, :]) <= (rad * rad)[:, None, None]


def _segment_voxel_lists(rows: np.ndarray, N: int) -> list[np.ndarray]:
    """The voxels of segment rows (L, 8) on an N^3 grid: per row, (V,) int64 flat
    indices in one grid.

    Each distinct row's voxels are kept (:data:`_KEPT_ROWS` rows per grid): a search's
    candidates share their segments (a star base's spokes in every candidate), and a
    segment costs a few dozen tensor operations where a box costs a few.
    """
    def draw(new: np.ndarray) -> list[np.ndarray]:
        seg, flat = _segment_voxels(torch.from_numpy(new), N, C.GRID_SIZE / N)
        return np.split(flat.numpy(), np.cumsum(np.bincount(seg.numpy(), minlength=len(new)))[:-1])

    return _kept(("segment", N), rows, draw)


_KEPT: dict = {}
_KEPT_ROWS = 4096
"""Segments and backs whose drawings :func:`_segment_voxel_lists` and
:func:`_back_words` keep, per kind and N (a few MB each)."""


def forget_kept_drawings() -> None:
    """Drop the segment and back drawings kept between calls (memory back; what a
    benchmark of the cold path clears before each call)."""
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


def _draw(rows: np.ndarray, shape: np.ndarray, B: int, N: int, packed: bool = False,
          device: torch.device | None = None) -> torch.Tensor:
    """Draw flat primitive rows (R, 8) int64 (IDs 0..18) of shapes ``shape`` (R,),
    shape-major (non-decreasing), into (B, N, N, N) bool occupancy, or with ``packed``
    (B, N, N, ceil(N / 8)) uint8 bits (:func:`_pack`), on ``device`` (default CPU)."""
    g = _grid(N)
    x, word = g["x"], g["word"]
    nb = -(-N // 8)  # bytes of a packed a2 row
    nw = g["bits"].shape[-1]

    # rows grouped by class (stable, so each group stays shape-major)
    cls = _CLASS[rows[:, 0]]
    by_cls = np.argsort(cls, kind="stable")
    rows, shape = rows[by_cls], shape[by_cls]
    n_term, n_back, n_seg, _ = np.bincount(cls, minlength=4).tolist()
    tr, ts = rows[:n_term], shape[:n_term]
    br, bs = rows[n_term:n_term + n_back], shape[n_term:n_term + n_back]

    # Shapes are ordered by their number of term rows, most first, and the term rows
    # by (rank within their shape, shape): then the p-th rows of all shapes are one
    # contiguous slice and land on the prefix acc[:n_p] (no work on padding).
    n, rank = _starts(ts, B)
    order = np.argsort(-n, kind="stable")
    slot = np.empty_like(order)
    slot[order] = np.arange(B)  # shape -> row of acc
    sizes = np.bincount(rank).tolist() if n_term else [0]  # n_p: shapes with a p-th term row
    acc = np.empty((B, N, N, nw), dtype=word)
    acc[0 if n_back else sizes[0]:] = 0  # the first term rows overwrite acc[:n_0] when there are no backs

    # the tilted backs, written first into the empty acc
    if n_back:
        words = _back_words(br, g)
        bslot = slot[bs]
        if not (bs[1:] == bs[:-1]).any():
            acc[bslot] = words
        else:  # a shape's backs go in by rank (an index assignment keeps one of repeated indices)
            _, brank = _starts(bs, B)
            for r in range(int(brank.max()) + 1):
                sel = np.flatnonzero(brank == r)
                acc[bslot[sel]] |= words[sel]

    # the terms interval(a0) x words(a1): m0 all bits on or off per a0 layer, w the
    # packed a2 row per a1 (the a2 interval on the a1 interval, or a disc's rows)
    if n_term:
        tr = tr[np.argsort(rank * B + slot[ts])]
        i = _voxel_bounds(_bounds(tr), x)  # (T, 6) voxel bounds [lo0, lo1, lo2, hi0, hi1, hi2]
        m0 = g["from"][i[:, 0]] ^ g["from"][i[:, 3]]  # (T, N): all ones on the a0 interval
        m1 = g["from"][i[:, 1]] ^ g["from"][i[:, 4]]  # and on the a1 interval
        w = m1[:, :, None] & (g["bits"][i[:, 2]] ^ g["bits"][i[:, 5]])[:, None, :]  # (T, N, nw)
        disc = np.flatnonzero(_DISC[tr[:, 0]])
        if disc.size:  # a disc's a2 row depends on a1
            w[disc] = _pack_np(_disc_mask(tr[disc], x), word)
        # row p of every shape: acc[:k] |= m0 (x) w, through one reused buffer; (a1,
        # word) is one axis, so that numpy's inner loop runs along it (nw is often 1)
        m0, w, flat = m0[:, :, None], w.reshape(len(w), 1, N * nw), acc.reshape(B, N, N * nw)
        tmp = np.empty_like(flat[:sizes[0]]) if n_back or len(sizes) > 1 else None
        start = 0
        for p, k in enumerate(sizes):
            if p == 0 and not n_back:  # nothing to OR with yet
                np.bitwise_and(m0[:k], w[:k], out=flat[:k])
            else:
                t = tmp[:k]
                np.bitwise_and(m0[start:start + k], w[start:start + k], out=t)
                np.bitwise_or(flat[:k], t, out=flat[:k])
            start += k

    by = acc.view(np.uint8)[slot]  # (B, N, N, nb), back in batch order
    # free segments: their voxels' bits set in the packed grids
    if n_seg:
        lo = n_term + n_back
        lists = _segment_voxel_lists(rows[lo:lo + n_seg], N)
        flat = np.concatenate(lists)
        k = flat % N
        byte = np.repeat(shape[lo:lo + n_seg], [len(v) for v in lists]) * (N * N * nb) + flat // N * nb + k // 8
        np.bitwise_or.at(by.reshape(-1), byte, np.left_shift(1, k % 8).astype(np.uint8))
    out = torch.from_numpy(by)
    if device is not None and torch.device(device) != out.device:
        out = out.to(device)
    if packed:
        return out
    # each byte to 8 bools through the table (on the device: the grids cross packed)
    occ = _device_tables(out.device)["unpack"].index_select(0, out.reshape(-1).int())
    occ = occ.view(torch.bool).view(B, N, N, nb * 8)
    return occ[..., :N].contiguous() if nb * 8 != N else occ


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
    r = rows.detach().long().cpu().numpy()
    sid = r[..., 0]
    if ((sid < 0) | (sid > C.ID_BACK_SUPPORT)).any():
        bad = int(sid[(sid < 0) | (sid > C.ID_BACK_SUPPORT)][0])
        raise ShapeError(f"rows: expected draw IDs 0..18 (loops unrolled), got ID {bad}")
    b, p = np.nonzero(sid != 0)
    return _draw(r[b, p], b, rows.shape[0], size, device=rows.device)


# ------------------------------------------------------------------ front door
def _rows_of(programs: Sequence[Program]) -> tuple[np.ndarray, np.ndarray]:
    """Programs -> flat unrolled rows (R, 8) and their shape index (R,)."""
    rows: list[list[int]] = []
    counts = []
    for p in programs:
        validate(p)
        r = _unroll(p)
        rows += r
        counts.append(len(r))
    flat = np.fromiter(itertools.chain.from_iterable(rows), dtype=np.int64, count=C.ROW_WIDTH * len(rows))
    return flat.reshape(-1, C.ROW_WIDTH), np.repeat(np.arange(len(counts)), counts)


@torch.no_grad()
def execute(programs, *, size: int = C.GRID_SIZE, device: Device | None = None,
            packed: bool = False) -> torch.Tensor:
    """Execute programs to occupancy grids.

    Args:
        programs: one program (a tuple of statements), a list of them, or a tensor /
            array of blocks ``(B, K, 3, 8)`` or ``(K, 3, 8)``.
        size: N, the side of the grid (coordinates scale by N / 32).
        device: where the grids go; defaults to the tensor's device, else CPU (they
            are drawn on the host either way).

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
        t = programs
        if t.dim() == 3 and tuple(t.shape[1:]) == (C.NUM_STEPS, C.ROW_WIDTH):
            t = t.unsqueeze(0)  # one program
        rows, shape = _unroll_flat(_host_blocks(t))
        return _draw(rows, shape, t.shape[0], size, packed, device if device is not None else t.device)
    if isinstance(programs, tuple) and (not programs or isinstance(programs[0], (Draw, For))):
        programs = [programs]
    if not isinstance(programs, (list, tuple)):
        raise ProgramError(f"execute: expected programs or a blocks tensor, got {type(programs).__name__}")
    rows, shape = _rows_of(programs)
    return _draw(rows, shape, len(programs), size, packed, device)
