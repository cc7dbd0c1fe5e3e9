import numpy as np
import pytest
from hypothesis import given, settings

from img2prog.core import constants as C
from img2prog.core.errors import ProgramError, ShapeError
from img2prog.dsl import For, from_blocks, from_labels, parse_program, to_blocks, to_labels
from img2prog.dsl.encoding import block_kinds
from img2prog.testing import programs

CHAIR = parse_program("""\
Draw(Top, Square, P=(-4, 0, 0), G=(2, 8))
For(2, Translation, u=(0, 0, 12))
  For(2, Translation, u=(0, 12, 0))
    Draw(Leg, Cuboid, P=(-16, -8, -8), G=(12, 2, 2))
  EndFor
EndFor
Draw(Back, Cuboid, P=(-2, 6, -8), G=(14, 2, 16, 3))
For(5, Rotation, k=1, axis=a0)
  Draw(Leg, Line, P=(-15, 0, 0), G=(-15, 9, 0, 1))
EndFor""")


def test_labels_are_the_published_rows():
    L = to_labels(CHAIR)
    assert L.shape == (20, 8) and L.dtype == np.int64
    assert L[0].tolist() == [3, -4, 0, 0, 2, 8, 0, 0]
    assert L[1].tolist() == [19, 2, 0, 0, 12, 0, 0, 0]
    assert L[2].tolist() == [19, 2, 0, 12, 0, 0, 0, 0]
    assert L[3].tolist() == [1, -16, -8, -8, 12, 2, 2, 0]
    assert L[4, 0] == L[5, 0] == 21
    assert L[6].tolist() == [15, -2, 6, -8, 14, 2, 16, 3]
    assert L[7].tolist() == [20, 5, 1, 0, 0, 0, 0, 0]
    assert L[8].tolist() == [17, -15, 0, 0, -15, 9, 0, 1]
    assert L[9, 0] == 21 and not L[10:].any()


def test_blocks_are_the_published_blocks():
    B = to_blocks(CHAIR)
    assert B.shape == (10, 3, 8)
    assert B[:, :, 0].tolist()[:5] == [[3, 0, 0], [19, 19, 1], [15, 0, 0], [20, 17, 0], [0, 0, 0]]
    assert block_kinds(B[..., 0]).tolist() == [1, 3, 1, 4, 0, 0, 0, 0, 0, 0]


@settings(max_examples=300, deadline=None)
@given(programs())
def test_labels_round_trip(p):
    try:
        L = to_labels(p)
    except ProgramError as e:
        assert "label rows" in str(e)
        L = to_labels(p, rows=200)
    assert from_labels(L) == p


@settings(max_examples=300, deadline=None)
@given(programs(blocks_only=True))
def test_blocks_round_trip(p):
    assert from_blocks(to_blocks(p)) == p
    assert from_blocks(to_blocks(p), strict=True) == p


def test_invalid_blocks_are_dropped_or_raise():
    B = to_blocks(CHAIR)
    B[4, 0] = [19, 2, 0, 0, 1, 0, 0, 0]  # a loop with no body
    B[5] = [[20, 4, 1, 0, 0, 0, 0, 0], [3, 0, 0, 0, 1, 2, 0, 0], [0] * 8]  # rotating a square
    assert from_blocks(B) == CHAIR
    with pytest.raises(ProgramError, match=r"block 4: steps \[19, 0, 0\] are not a valid block"):
        from_blocks(B, strict=True)


def test_encoding_errors():
    deep = (For(2, "Translation", (For(2, "Translation", (For(2, "Translation", CHAIR[:1], u=(0, 0, 1)),),
                                       u=(0, 1, 0)),), u=(1, 0, 0)),)
    with pytest.raises(ProgramError, match="statement 1 does not fit a block"):
        to_blocks(deep)
    with pytest.raises(ProgramError, match="expected at most 10 blocks"):
        to_blocks(CHAIR[:1] * 11)
    with pytest.raises(ProgramError, match="needs 22 label rows, expected at most 20"):
        to_labels(CHAIR[:1] * 22)
    L = to_labels(CHAIR)
    with pytest.raises(ProgramError, match="label row 10: End without an open loop"):
        from_labels(np.concatenate([L[:4], L[4:6], L[6:10], L[4:5]]))
    L2 = L.copy()
    L2[9] = 0
    with pytest.raises(ProgramError, match="label row 7: loop without End"):
        from_labels(L2)
    L2 = L.copy()
    L2[12, 0] = 23
    with pytest.raises(ProgramError, match="label row 12: unknown statement ID 23"):
        from_labels(L2)
    with pytest.raises(ShapeError, match=r"labels: expected shape \(R, 8\), got \(20, 7\)"):
        from_labels(L[:, :7])
    with pytest.raises(ProgramError, match="NaN or infinite"):
        from_labels(np.full((20, 8), np.nan))
    assert C.VOCAB_SIZE == 22 and len(C.ARG_COUNTS) == 22
