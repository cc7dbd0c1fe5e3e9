"""The reference's integer encodings: flat label rows (N, 20, 8) and blocks (10, 3, 8).

A statement row is ``[ID, arg1, ..., arg7]`` (unused arguments 0).  Loops are
``[19, n, dh, d1, d2, 0, 0, 0]`` (Translate), ``[20, n, dk, 0, ...]`` (Rotate) and
``[21, 0, ...]`` (End).

* Flat form: rows in bracket style (``Translate, body, End``), padded with ID 0 rows.
* Block form: 10 blocks of 3 steps; a block is ``[T, T, P]``, ``[T, P, 0]``,
  ``[R, P, 0]`` (P a Base Line or Leg Line) or ``[P, 0, 0]``; a vacant block is all
  0.  End rows are implicit.  Blocks that fit none of these are dropped on decoding
  (``strict=True`` raises instead), as the reference does with predictions.
"""
from __future__ import annotations

import numpy as np

from img2prog.core import constants as C
from img2prog.core.check import check_shape
from img2prog.core.errors import ProgramError, ShapeError
from img2prog.dsl.program import Draw, For, Program, validate

_DRAW_RANGE = range(1, C.ID_LINE + 2)  # 1..18
_ARG_MASK = np.array([[1] * n + [0] * (C.MAX_ARGS - n) for n in C.ARG_COUNTS], dtype=bool)
"""(22, 7): which argument slots each statement ID uses."""


def arg_mask(tokens):
    """(...,) int tensor of statement IDs -> (..., 7) bool tensor of their used argument slots."""
    import torch

    return torch.from_numpy(_ARG_MASK).to(tokens.device)[tokens.clamp(0, C.VOCAB_SIZE - 1)]


def statement_row(s) -> list[int]:
    """The 8-int row of a Draw, or the header row of a For."""
    if isinstance(s, Draw):
        args = [int(v) for v in s.args]
        return [s.statement_id] + args + [0] * (C.MAX_ARGS - len(args))
    if s.kind == "Translation":
        return [C.ID_TRANSLATE, int(s.times)] + [int(v) for v in s.u] + [0, 0, 0]
    return [C.ID_ROTATE, int(s.times), int(s.k), 0, 0, 0, 0, 0]


def row_to_draw(row) -> Draw:
    """A Draw from an 8-value row (unused trailing arguments are ignored)."""
    sid = int(row[0])
    if sid not in C.DRAW_NAMES:
        raise ProgramError(f"statement ID {sid} is not a draw (expected 1..18)")
    sem, shape = C.DRAW_NAMES[sid]
    n = C.ARG_COUNTS[sid]
    args = [int(v) for v in row[1:1 + n]]
    return Draw(sem, shape, tuple(args[:3]), tuple(args[3:]))


# ---------------------------------------------------------------- flat labels
def to_labels(program: Program, *, rows: int = C.MAX_ROWS) -> np.ndarray:
    """Encode a program as the flat label array ``(rows, 8)`` int64.

    Raises :class:`ProgramError` if the program needs more than ``rows`` rows.
    """
    validate(program)
    out: list[list[int]] = []

    def emit(body):
        for s in body:
            out.append(statement_row(s))
            if isinstance(s, For):
                emit(s.body)
                out.append([C.ID_END] + [0] * C.MAX_ARGS)

    emit(program)
    if len(out) > rows:
        raise ProgramError(f"program needs {len(out)} label rows, expected at most {rows}")
    arr = np.zeros((rows, C.ROW_WIDTH), dtype=np.int64)
    if out:
        arr[: len(out)] = out
    return arr


def from_labels(labels) -> Program:
    """Decode one flat label array ``(R, 8)`` (rows of ID 0 are padding)."""
    labels = np.asarray(labels)
    check_shape(labels, ["R", str(C.ROW_WIDTH)], name="labels")
    if not np.all(np.isfinite(labels)):
        raise ProgramError("labels hold NaN or infinite values")
    stack: list[tuple[list, np.ndarray, int]] = []
    body: list = []
    for r, row in enumerate(np.rint(labels).astype(np.int64)):
        sid = int(row[0])
        if sid == C.ID_VACANT:
            continue
        if sid in (C.ID_TRANSLATE, C.ID_ROTATE):
            stack.append((body, row, r))
            body = []
        elif sid == C.ID_END:
            if not stack:
                raise ProgramError(f"label row {r}: End without an open loop")
            outer, head, _ = stack.pop()
            if int(head[0]) == C.ID_TRANSLATE:
                loop = For(int(head[1]), "Translation", tuple(body), u=tuple(int(v) for v in head[2:5]))
            else:
                loop = For(int(head[1]), "Rotation", tuple(body), k=int(head[2]))
            outer.append(loop)
            body = outer
        elif 0 < sid < C.ID_TRANSLATE:
            body.append(row_to_draw(row))
        else:
            raise ProgramError(f"label row {r}: unknown statement ID {sid} (expected 0..21)")
    if stack:
        raise ProgramError(f"label row {stack[-1][2]}: loop without End")
    return validate(tuple(body))


# ---------------------------------------------------------------- blocks
def _block_of(s, i: int) -> np.ndarray:
    blk = np.zeros((C.NUM_STEPS, C.ROW_WIDTH), dtype=np.int64)
    bad = ProgramError(
        f"statement {i + 1} does not fit a block (expected Draw, For(Draw), For(For(Draw)) "
        "or Rotation(Base Line | Leg Line))")
    chain = [s]
    while isinstance(chain[-1], For):
        if len(chain[-1].body) != 1:
            raise bad
        chain.append(chain[-1].body[0])
    kinds = tuple(c.kind if isinstance(c, For) else "D" for c in chain)
    if kinds not in {("D",), ("Translation", "D"), ("Translation", "Translation", "D"), ("Rotation", "D")}:
        raise bad
    for j, c in enumerate(chain):
        blk[j] = statement_row(c)
    return blk


def to_blocks(program: Program, *, blocks: int = C.NUM_BLOCKS) -> np.ndarray:
    """Encode a program in block form ``(blocks, 3, 8)`` int64 (vacant blocks are 0)."""
    validate(program)
    if len(program) > blocks:
        raise ProgramError(f"program has {len(program)} top-level statements, expected at most {blocks} blocks")
    out = np.zeros((blocks, C.NUM_STEPS, C.ROW_WIDTH), dtype=np.int64)
    for i, s in enumerate(program):
        out[i] = _block_of(s, i)
    return out


def block_kinds(ids: np.ndarray) -> np.ndarray:
    """Kind of each block from its step IDs ``(..., 3)``: 0 invalid/vacant, 1 ``[P,0,0]``,
    2 ``[T,P,0]``, 3 ``[T,T,P]``, 4 ``[R,P,0]``.  Works on numpy and torch alike."""
    s0, s1, s2 = ids[..., 0], ids[..., 1], ids[..., 2]

    def draw(x):
        return (x >= 1) & (x <= C.ID_BACK_SUPPORT)

    T, R = C.ID_TRANSLATE, C.ID_ROTATE
    k1 = draw(s0) & (s1 == 0) & (s2 == 0)
    k2 = (s0 == T) & draw(s1) & (s2 == 0)
    k3 = (s0 == T) & (s1 == T) & draw(s2)
    k4 = (s0 == R) & ((s1 == C.ID_BASE_LINE) | (s1 == C.ID_LINE)) & (s2 == 0)
    return k1 * 1 + k2 * 2 + k3 * 3 + k4 * 4


def from_blocks(blocks, *, strict: bool = False) -> Program:
    """Decode one block array ``(K, 3, 8)``.  Vacant blocks are skipped; other blocks
    that break the block rules are dropped, or raise when ``strict``."""
    blocks = np.asarray(blocks)
    check_shape(blocks, ["K", str(C.NUM_STEPS), str(C.ROW_WIDTH)], name="blocks")
    if not np.all(np.isfinite(blocks)):
        raise ProgramError("blocks hold NaN or infinite values")
    blocks = np.rint(blocks).astype(np.int64)
    kinds = block_kinds(blocks[..., 0])
    out: list = []
    for i, (blk, kind) in enumerate(zip(blocks, kinds)):
        if kind == 0:
            if strict and blk[:, 0].any():
                raise ProgramError(f"block {i}: steps {blk[:, 0].tolist()} are not a valid block")
            continue
        head = blk[0]
        times = int(np.clip(head[1], 1, C.MAX_FOR_TIMES))
        if kind == 1:
            out.append(row_to_draw(head))
        elif kind == 2:
            out.append(For(times, "Translation", (row_to_draw(blk[1]),), u=tuple(int(v) for v in head[2:5])))
        elif kind == 3:
            inner = blk[1]
            out.append(For(times, "Translation", (
                For(int(np.clip(inner[1], 1, C.MAX_FOR_TIMES)), "Translation", (row_to_draw(blk[2]),),
                    u=tuple(int(v) for v in inner[2:5])),), u=tuple(int(v) for v in head[2:5])))
        else:
            out.append(For(times, "Rotation", (row_to_draw(blk[1]),), k=int(head[2])))
    program = tuple(out)
    if strict:
        validate(program)
    return program


def labels_to_blocks(labels) -> np.ndarray:
    """Flat labels ``(R, 8)`` -> blocks ``(10, 3, 8)``."""
    return to_blocks(from_labels(labels))


def blocks_to_labels(blocks) -> np.ndarray:
    """Blocks ``(K, 3, 8)`` -> flat labels ``(20, 8)``."""
    return to_labels(from_blocks(blocks, strict=True))


def check_rows(x, name: str) -> None:
    if x.shape[-1] != C.ROW_WIDTH:
        raise ShapeError(f"{name}: expected rows of {C.ROW_WIDTH} values, got shape {tuple(x.shape)}")


def mask_unused(blocks):
    """(..., 3, 8) blocks with the argument slots their statements do not use set to 0
    (a network writes a value in every slot)."""
    blocks = blocks.clone()
    blocks[..., 1:] *= arg_mask(blocks[..., 0]).long()
    return blocks
