"""The symbolic executor: programs -> voxel occupancy, batched and vectorised in torch.

Semantics are the published encoding's (see the README and ``shape2prog-format.md``):
every argument is an offset from voxel 16 on the reference 32^3 grid, a0 is up,
bounds are clamped to the grid.  On an ``N^3`` grid coordinates are scaled by
``N / 32``: a voxel is on when its centre, in reference units ``(i + 0.5) * 32 / N``,
lies in the part (on ``N = 32`` this is exactly the reference's integer slicing).

How it is fast: every part except the free segment is a union of terms
``mask(a0, a1) x interval(a2)`` (boxes, arms, sideboards and the per-layer shifted
tilted back) or ``interval(a0) x mask(a1, a2)`` (discs), so a whole batch is two
batched matrix products in bf16 (0/1 values and small counts are exact) followed by
one conversion to bool.  Segments are drawn on a small window around each one and
scattered in.
"""
from __future__ import annotations

import math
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


# ------------------------------------------------------------------ unrolling
def _translate(row: list[int], off) -> list[int]:
    row = list(row)
    for a in range(3):
        row[1 + a] += off[a]
    return row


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
        for copy in range(int(s.times)):
            if s.kind == "Translation":
                off = [copy * int(v) for v in s.u]
                rows += [_translate(r, off) for r in inner]
            else:
                rows += [_rotate(r, copy, int(s.times), int(s.k)) for r in inner]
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


def unroll_blocks(blocks: torch.Tensor) -> torch.Tensor:
    """Vectorised unrolling of block programs.

    Args:
        blocks: (B, K, 3, 8) block form (float values are rounded).

    Returns:
        (B, P, 8) int64 primitive rows, padded with ID 0; invalid blocks draw nothing.
    """
    if blocks.dim() != 4 or tuple(blocks.shape[2:]) != (C.NUM_STEPS, C.ROW_WIDTH):
        raise ShapeError(f"blocks: expected shape (B, K, {C.NUM_STEPS}, {C.ROW_WIDTH}), got {tuple(blocks.shape)}")
    if blocks.is_floating_point():
        if not torch.isfinite(blocks).all():
            raise ShapeError("blocks: expected finite values, got NaN or inf")
        blocks = blocks.round()
    blocks = blocks.long()
    B, K = blocks.shape[:2]
    dev = blocks.device
    kind = block_kinds(blocks[..., 0])  # (B, K)
    n1 = blocks[..., 0, 1].clamp(0, C.MAX_FOR_TIMES)
    n2 = blocks[..., 1, 1].clamp(0, C.MAX_FOR_TIMES)
    one = torch.ones_like(n1)
    outer = torch.where(kind >= 2, n1, one)
    inner = torch.where(kind == 3, n2, one)
    count = torch.where(kind == 0, torch.zeros_like(n1), outer * inner)  # (B, K)
    cmax = int(count.max()) if count.numel() else 0
    if cmax == 0:
        return torch.zeros(B, 1, C.ROW_WIDTH, dtype=torch.long, device=dev)
    q = torch.arange(cmax, device=dev)  # copy index
    inner_safe = inner.clamp(min=1).unsqueeze(-1)
    i = q // inner_safe  # (B, K, Cm)
    j = q % inner_safe
    # the primitive sits at step 0, 1 or 2
    step = torch.where(kind == 3, 2, torch.where(kind >= 2, 1, 0))
    prim = torch.gather(blocks, 2, step[..., None, None].expand(B, K, 1, C.ROW_WIDTH)).squeeze(2)  # (B, K, 8)
    rows = prim.unsqueeze(2).repeat(1, 1, cmax, 1)  # (B, K, Cm, 8)
    u = torch.where((kind >= 2) & (kind <= 3), 1, 0)[..., None] * blocks[..., 0, 2:5]  # (B, K, 3)
    v = torch.where(kind == 3, 1, 0)[..., None] * blocks[..., 1, 2:5]
    shift = i.unsqueeze(-1) * u.unsqueeze(2) + j.unsqueeze(-1) * v.unsqueeze(2)  # (B, K, Cm, 3)
    rows[..., 1:4] += shift
    # rotations
    rot = (kind == 4).unsqueeze(-1)  # (B, K, 1)
    arm = rot & (prim[..., 0] == C.ID_BASE_LINE).unsqueeze(-1)
    dk = blocks[..., 0, 2].unsqueeze(-1)
    rows[..., 6] += torch.where(arm, q * dk, 0)
    seg = rot & (prim[..., 0] == C.ID_LINE).unsqueeze(-1)
    if bool(seg.any()):
        period = n1.clamp(3, 6).double().unsqueeze(-1)
        theta = q.double() * (2 * math.pi) / period  # (B, K, Cm)
        dy = (prim[..., 5] - prim[..., 2]).double().unsqueeze(-1)
        dz = (prim[..., 6] - prim[..., 3]).double().unsqueeze(-1)
        ny = prim[..., 2].unsqueeze(-1) + torch.round(dy * torch.cos(theta) - dz * torch.sin(theta)).long()
        nz = prim[..., 3].unsqueeze(-1) + torch.round(dy * torch.sin(theta) + dz * torch.cos(theta)).long()
        rows[..., 5] = torch.where(seg, ny, rows[..., 5])
        rows[..., 6] = torch.where(seg, nz, rows[..., 6])
    valid = (q < count.unsqueeze(-1)).reshape(B, K * cmax)
    return _compact(rows.reshape(B, K * cmax, C.ROW_WIDTH), valid)


def _compact(rows: torch.Tensor, keep: torch.Tensor) -> torch.Tensor:
    """Move the kept rows of each batch item to the front: (B, P, 8) -> (B, P', 8)."""
    B = rows.shape[0]
    n = keep.sum(1)
    pmax = max(int(n.max()) if B else 0, 1)
    out = rows.new_zeros(B, pmax, rows.shape[-1])
    b, p = keep.nonzero(as_tuple=True)
    rank = keep.long().cumsum(1)[b, p] - 1
    out[b, rank] = rows[b, p]
    return out


# ------------------------------------------------------------------ drawing
def _bounds(rows: torch.Tensor):
    """Per-axis [lo, hi) bounds, in reference units, of box-like rows: (..., 3) each."""
    sid = rows[..., 0]
    a = rows[..., 1:8] + torch.tensor([C.CENTER, C.CENTER, C.CENTER, 0, 0, 0, 0], device=rows.device)
    h, p1, p2, t, r1, r2, k = a.unbind(-1)
    lo0, hi0 = h, h + t
    corner = torch.zeros_like(sid, dtype=torch.bool)
    for i in C.CORNER_CUBOIDS | {C.ID_BACK}:
        corner |= sid == i
    square = torch.zeros_like(corner)
    for i in C.CENTRED_SQUARES:
        square |= sid == i
    r2 = torch.where(square, r1, r2)
    # default: centred in a1 and a2 (rectangles, squares)
    lo1, hi1, lo2, hi2 = p1 - r1, p1 + r1, p2 - r2, p2 + r2
    lo1 = torch.where(corner, p1, lo1)
    hi1 = torch.where(corner, p1 + r1, hi1)
    side = corner | (sid == C.ID_SIDEBOARD)  # sideboards: centred in a1, corner in a2
    lo2 = torch.where(side, p2, lo2)
    hi2 = torch.where(side, p2 + r2, hi2)
    # cross arms: 2 wide, length r (G = t, r, k), direction k mod 4
    arm = sid == C.ID_BASE_LINE
    r, d = r1, torch.remainder(rows[..., 6], 4)  # an arm's G is (t, r, k)
    arm_lo1 = torch.stack([p1 - 1, p1, p1 - 1, p1 - r], -1).gather(-1, d[..., None]).squeeze(-1)
    arm_hi1 = torch.stack([p1 + 1, p1 + r, p1 + 1, p1], -1).gather(-1, d[..., None]).squeeze(-1)
    arm_lo2 = torch.stack([p2 - r, p2 - 1, p2, p2 - 1], -1).gather(-1, d[..., None]).squeeze(-1)
    arm_hi2 = torch.stack([p2, p2 + 1, p2 + r, p2 + 1], -1).gather(-1, d[..., None]).squeeze(-1)
    lo1, hi1 = torch.where(arm, arm_lo1, lo1), torch.where(arm, arm_hi1, hi1)
    lo2, hi2 = torch.where(arm, arm_lo2, lo2), torch.where(arm, arm_hi2, hi2)
    return torch.stack([lo0, lo1, lo2], -1), torch.stack([hi0, hi1, hi2], -1)


def _interval(lo: torch.Tensor, hi: torch.Tensor, x: torch.Tensor) -> torch.Tensor:
    """(...,) bounds and (N,) centres -> (..., N) bool: lo <= x < hi."""
    return (x >= lo.unsqueeze(-1)) & (x < hi.unsqueeze(-1))


def _back_mask(rows: torch.Tensor, x: torch.Tensor) -> torch.Tensor:
    """(L, 8) tilted backs -> (L, N, N) bool (a0, a1) masks; a1 shifts per layer."""
    h, s1, t, r1, g = (rows[:, i].double() for i in (1, 2, 4, 5, 7))
    lo0 = C.CENTER + h
    on0 = _interval(lo0, lo0 + t, x)  # (L, N)
    layer = torch.floor(x - lo0.unsqueeze(-1))  # k of each voxel layer
    tsafe = torch.where(t == 0, torch.ones_like(t), t).unsqueeze(-1)
    shift = torch.where(t.unsqueeze(-1) == 0, g.unsqueeze(-1), torch.round(g.unsqueeze(-1) * layer / tsafe))
    start = C.CENTER + s1.unsqueeze(-1) + shift  # (L, N) per a0 layer
    on1 = (x >= start.unsqueeze(-1)) & (x < (start + r1.unsqueeze(-1)).unsqueeze(-1))  # (L, N0, N1)
    return on0.unsqueeze(-1) & on1


def _disc_mask(rows: torch.Tensor, x: torch.Tensor) -> torch.Tensor:
    """(L, 8) discs -> (L, N, N) bool (a1, a2) masks."""
    c1 = (C.CENTER + rows[:, 2]).double()
    c2 = (C.CENTER + rows[:, 3]).double()
    rad = C.DISC_RADIUS_SCALE * rows[:, 5].double()
    d1 = (x - c1[:, None]) ** 2
    d2 = (x - c2[:, None]) ** 2
    return (d1.unsqueeze(-1) + d2.unsqueeze(-2)) <= (rad * rad)[:, None, None]


def _draw_segments(occ: torch.Tensor, b: torch.Tensor, rows: torch.Tensor, scale: float) -> None:
    """Set the voxels of free segments (ID 17) in ``occ`` (B, N, N, N) in place.

    A voxel is on when its centre lies within r of the line through the two end
    points (voxel centres) and projects between them: a cylinder, not a capsule.
    Each segment is evaluated on the window of its bounding box grown by r.
    """
    N = occ.shape[-1]
    a = (C.CENTER + rows[:, 1:4]).double() + 0.5  # (L, 3) reference units
    e = (C.CENTER + rows[:, 4:7]).double() + 0.5
    r = rows[:, 7].double().abs()
    lo = torch.minimum(a, e) - r[:, None]
    hi = torch.maximum(a, e) + r[:, None]
    ilo = torch.floor(lo / scale - 0.5).long().clamp(0, N)  # voxel index windows
    ihi = torch.ceil(hi / scale - 0.5).long().clamp(-1, N - 1) + 1
    ext = (ihi - ilo).clamp(min=0)
    w = [max(int(ext[:, i].max()), 1) for i in range(3)]
    grids = [ilo[:, i, None] + torch.arange(w[i], device=occ.device) for i in range(3)]  # (L, w_i)
    inside = [(g < ihi[:, i, None]) for i, g in enumerate(grids)]
    cen = [(g.double() + 0.5) * scale for g in grids]
    d = e - a
    dd = (d * d).sum(-1)
    p = [cen[i] - a[:, i, None] for i in range(3)]  # (L, w_i) offsets from the first end point
    P0 = p[0][:, :, None, None]
    P1 = p[1][:, None, :, None]
    P2 = p[2][:, None, None, :]
    dx, dy, dz = (d[:, i, None, None, None] for i in range(3))
    proj = P0 * dx + P1 * dy + P2 * dz
    cross2 = (P1 * dz - P2 * dy) ** 2 + (P2 * dx - P0 * dz) ** 2 + (P0 * dy - P1 * dx) ** 2
    rr = (r * r)[:, None, None, None]
    ddv = dd[:, None, None, None]
    degenerate = ddv == 0
    on = torch.where(degenerate, P0 ** 2 + P1 ** 2 + P2 ** 2 <= rr,
                     (cross2 <= rr * ddv + C.GEOMETRY_EPS) & (proj >= -C.GEOMETRY_EPS) & (proj <= ddv + C.GEOMETRY_EPS))
    on &= inside[0][:, :, None, None] & inside[1][:, None, :, None] & inside[2][:, None, None, :]
    l, i0, i1, i2 = on.nonzero(as_tuple=True)
    occ[b[l], grids[0][l, i0], grids[1][l, i1], grids[2][l, i2]] = True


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
    B, N, dev = rows.shape[0], size, rows.device
    scale = C.GRID_SIZE / N
    x = (torch.arange(N, device=dev, dtype=torch.float64) + 0.5) * scale  # voxel centres, reference units
    mm = torch.bfloat16 if dev.type == "cpu" else torch.float16  # exact for 0/1 and counts <= 256

    # term 1: mask(a0, a1) x interval(a2) for boxes, arms, sideboards, backs
    box = torch.zeros_like(sid, dtype=torch.bool)
    for i in _BOX_LIKE:
        box |= sid == i
    brows = _compact(rows, box)  # (B, P1, 8)
    lo, hi = _bounds(brows)
    lo, hi = lo.double(), hi.double()
    m0 = _interval(lo[..., 0], hi[..., 0], x)
    m1 = _interval(lo[..., 1], hi[..., 1], x)
    m2 = _interval(lo[..., 2], hi[..., 2], x)  # (B, P1, N)
    # the outer product straight in the GEMM's dtype: measured 1.75x faster than a bool
    # AND followed by a conversion
    m01 = m0.to(mm).unsqueeze(-1) * m1.to(mm).unsqueeze(-2)  # (B, P1, N, N)
    backs = brows[..., 0] == C.ID_BACK
    if bool(backs.any()):
        m01[backs] = _back_mask(brows[backs], x).to(mm)
    P1 = brows.shape[1]
    # (N*N, P1) x (P1, N) per shape; the transposed operand is what the GEMM wants
    occ = torch.bmm(m01.view(B, P1, N * N).transpose(1, 2), m2.to(mm))
    occ = occ.view(B, N, N, N).to(torch.bool)

    # term 2: interval(a0) x disc(a1, a2), only for the shapes that have discs
    disc = torch.zeros_like(box)
    for i in C.DISCS:
        disc |= sid == i
    if bool(disc.any()):
        has = disc.any(1).nonzero(as_tuple=True)[0]
        drows = _compact(rows[has], disc[has])  # (Bd, P2, 8)
        Bd, P2 = drows.shape[:2]
        flat = drows.view(-1, C.ROW_WIDTH)
        live = flat[:, 0] != 0
        d12 = torch.zeros(flat.shape[0], N, N, dtype=torch.bool, device=dev)
        d12[live] = _disc_mask(flat[live], x)
        h = (C.CENTER + drows[..., 1]).double()
        d0 = _interval(h, h + drows[..., 4].double(), x).transpose(1, 2)  # (Bd, N, P2)
        t2 = torch.bmm(d0.to(mm), d12.to(mm).view(Bd, P2, N * N)).view(Bd, N, N, N).to(torch.bool)
        occ[has] |= t2

    # term 3: free segments
    seg = sid == C.ID_LINE
    if bool(seg.any()):
        b, p = seg.nonzero(as_tuple=True)
        _draw_segments(occ, b, rows[b, p], scale)
    return occ


# ------------------------------------------------------------------ front door
def _rows_of(programs: Sequence[Program], device) -> torch.Tensor:
    unrolled = [unroll(p) for p in programs]
    pmax = max([len(u) for u in unrolled] + [1])
    out = np.zeros((len(unrolled), pmax, C.ROW_WIDTH), dtype=np.int64)
    for i, u in enumerate(unrolled):
        out[i, : len(u)] = u
    return torch.from_numpy(out).to(device)


@torch.no_grad()
def execute(programs, *, size: int = C.GRID_SIZE, device: Device | None = None) -> torch.Tensor:
    """Execute programs to occupancy grids.

    Args:
        programs: one program (a tuple of statements), a list of them, or a tensor /
            array of blocks ``(B, K, 3, 8)`` or ``(K, 3, 8)``.
        size: N, the side of the grid (coordinates scale by N / 32).
        device: where to compute; defaults to the tensor's device, else CPU.

    Returns:
        (B, N, N, N) bool occupancy indexed [a0, a1, a2] (B = 1 for one program).

    Example:
        >>> from img2prog.dsl.text import parse_program
        >>> p = parse_program("Draw(Top, Square, P=(0, 0, 0), G=(1, 2))")
        >>> int(execute(p).sum())
        16
    """
    if isinstance(programs, np.ndarray):
        programs = torch.from_numpy(programs)
    if isinstance(programs, torch.Tensor):
        t = programs.to(device) if device is not None else programs
        if t.dim() == 3 and tuple(t.shape[1:]) == (C.NUM_STEPS, C.ROW_WIDTH):
            t = t.unsqueeze(0)  # one program
        return draw_primitives(unroll_blocks(t), size=size)
    if isinstance(programs, tuple) and (not programs or isinstance(programs[0], (Draw, For))):
        programs = [programs]
    if not isinstance(programs, (list, tuple)):
        raise ProgramError(f"execute: expected programs or a blocks tensor, got {type(programs).__name__}")
    dev = torch.device(device) if device is not None else torch.device("cpu")
    return draw_primitives(_rows_of(programs, dev), size=size)
