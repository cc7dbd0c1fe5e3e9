import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from img2prog.core.errors import ProgramError, ProgramSyntaxError
from img2prog.dsl import Draw, For, format_program, parse_program, validate
from img2prog.dsl.jsonio import program_from_json, program_to_json, read_jsonl, write_jsonl
from img2prog.testing import programs

TABLE = """\
Draw(Top, Rectangle, P=(7, 0, 0), G=(2, 10, 12))
For(2, Translation, u=(0, 0, 20))
  For(2, Translation, u=(0, 16, 0))
    Draw(Leg, Cuboid, P=(-16, -9, -11), G=(23, 2, 2))
  EndFor
EndFor"""


def test_parse_table():
    p = parse_program(TABLE)
    assert p[0] == Draw("Top", "Rectangle", (7, 0, 0), (2, 10, 12))
    assert p[1].kind == "Translation" and p[1].u == (0, 0, 20) and p[1].body[0].times == 2
    assert format_program(p) == TABLE


def test_comments_blank_lines_and_free_spacing():
    text = "# a table\n\n  Draw( Top ,Square,P=( 7,0, -0 ),G=(+2,11) )   # top\n"
    assert parse_program(text) == (Draw("Top", "Square", (7, 0, 0), (2, 11)),)


def test_rotation_axis_optional():
    a = parse_program("For(4, Rotation, k=1)\nDraw(Base, Line, P=(-16, 0, 0), G=(1, 8, 0))\nEndFor")
    b = parse_program(format_program(a))
    assert a == b and "axis=a0" in format_program(a)


@settings(max_examples=300, deadline=None)
@given(programs())
def test_text_round_trip(p):
    text = format_program(p)
    assert parse_program(text) == p
    assert format_program(parse_program(text)) == text


@settings(max_examples=300, deadline=None)
@given(programs())
def test_json_round_trip(p):
    assert program_from_json(program_to_json(p)) == p


@settings(max_examples=500, deadline=None)
@given(programs(), st.integers(0, 10_000), st.sampled_from(["del", "dup", "swap", "char"]),
       st.characters(codec="ascii"))
def test_mangled_text_raises_only_our_error(p, pos, op, ch):
    text = format_program(p) or "Draw(Top, Square, P=(7, 0, 0), G=(2, 11))"
    i = pos % len(text)
    mangled = {"del": text[:i] + text[i + 1:], "dup": text[:i] + text[i:] + text[i:],
               "swap": text[i:] + text[:i], "char": text[:i] + ch + text[i + 1:]}[op]
    try:
        parse_program(mangled)
    except ProgramSyntaxError as e:
        assert ":" in str(e) and "\n" not in str(e)


@settings(max_examples=300, deadline=None)
@given(st.text(max_size=200))
def test_random_text_raises_only_our_error(text):
    try:
        parse_program(text)
    except ProgramSyntaxError:
        pass


@pytest.mark.parametrize("text, where, message", [
    ("Draw(Top, Squar, P=(7, 0, 0), G=(2, 11))", "1:1", "unknown shape 'Squar'"),
    ("Draw(Tip, Square, P=(7, 0, 0), G=(2, 11))", "1:1", "unknown part 'Tip'"),
    ("Draw(Top, Cuboid, P=(7, 0, 0), G=(2, 11))", "1:1", "a Top cannot be a Cuboid"),
    ("Draw(Top, Square, P=(7, 0, 0), G=(2, 11, 3))", "1:1", "G of Top Square takes 2 values, got 3"),
    ("Draw(Top, Square, P=(7, 0), G=(2, 11))", "1:1", "P of Top Square takes 3 values, got 2"),
    ("Draw(Top, Square, P=(7, 0, 0), G=(2, 1100))", "1:1", "far outside the grid"),
    ("Draw(Top, Square, P=(7, 0, 0), G=(2, 1.5))", "1:38", "expected an integer, got '1.5'"),
    ("Draw(Top, Square, P=(7, 0, nan), G=(2, 1))", "1:28", "expected an integer, got 'nan'"),
    ("  EndFor", "1:3", "EndFor without an open For"),
    ("\nFor(2, Translation, u=(0, 0, 1))\nDraw(Top, Square, P=(7, 0, 0), G=(2, 11))", "2:1",
     "For without a closing EndFor"),
    ("For(0, Translation, u=(0, 0, 1))\nDraw(Top, Square, P=(7, 0, 0), G=(2, 11))\nEndFor", "1:1",
     "loop count must be in [1, 32], got 0"),
    ("For(2, Spiral, u=(0, 0, 1))", "1:8", "unknown loop kind 'Spiral'"),
    ("For(2, Rotation, k=1)\n  Draw(Top, Square, P=(7, 0, 0), G=(2, 11))\nEndFor", "2:3",
     "a Rotation can only turn Base Line or Leg Line"),
    ("For(2, Rotation, k=1, axis=a1)\nDraw(Base, Line, P=(0, 0, 0), G=(1, 8, 0))\nEndFor", "1:1",
     "rotation axis must be a0"),
    ("For(2, Translation, u=(0, 0, 1))\nEndFor", "1:1", "empty loop body"),
    ("Draw(Top, Square, P=(7, 0, 0), G=(2, 11)) Draw", "1:43", "expected end of statement"),
    ("Draw(Top, Square, P=(7, 0, 0), G=(2, 11)", "1:41", "expected ')', got end of line"),
    ("draw(Top, Square, P=(7, 0, 0), G=(2, 11))", "1:1", "expected Draw, For or EndFor, got 'draw'"),
    ("Draw(Top, Square, P=(7, 0, 0), G=(2, 11)) $", "1:43", "unexpected character '$'"),
])
def test_exception_messages(text, where, message):
    with pytest.raises(ProgramSyntaxError) as e:
        parse_program(text, source="t.prog")
    assert str(e.value).startswith(f"t.prog:{where}: "), str(e.value)
    assert message in str(e.value)


def test_validate_objects_names_statement_path():
    bad = (Draw("Top", "Square", (0, 0, 0), (1, 2)),
           For(2, "Translation", (Draw("Leg", "Cuboid", (0, 0, 0), (float("nan"), 1, 1)),), u=(0, 0, 1)))
    with pytest.raises(ProgramError, match=r"statement 2\.1: G must be finite, got nan"):
        validate(bad)
    with pytest.raises(ProgramError, match="must hold integers"):
        validate((Draw("Top", "Square", (0, 0, 0.5), (1, 2)),))
    with pytest.raises(ProgramError, match="expected Draw or For"):
        validate(("Draw",))


def test_jsonl_file_round_trip_and_errors(tmp_path):
    rng = np.random.default_rng(0)
    from img2prog.testing import random_program
    items = [(random_program(rng), {"id": i}) for i in range(5)]
    path = tmp_path / "p.jsonl"
    write_jsonl(path, items)
    back = read_jsonl(path)
    assert [p for p, _ in back] == [p for p, _ in items]
    assert [m["id"] for _, m in back] == list(range(5))
    path.write_text(path.read_text() + '{"program": [ {"draw": ["Top"\n')
    with pytest.raises(Exception) as e:
        read_jsonl(path)
    assert f"{path}:6:" in str(e.value)
    path.write_text('{"program": [{"draw": ["Top", "Square"], "P": [0, 0, 0], "G": [1]}]}\n')
    with pytest.raises(Exception, match=r"p\.jsonl:1:1: statement 1: G of Top Square takes 2 values"):
        read_jsonl(path)
