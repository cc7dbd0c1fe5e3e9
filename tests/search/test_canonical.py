"""The canonical form's rewrites, one by one: each moves a reading of its own kind to the
form it makes canonical, keeps the drawing voxel for voxel, and leaves settled programs
alone.  Every rewrite of :data:`img2prog.search.REWRITES` has its case here (the readings
come from template streams and from the search's outputs)."""
import pytest
import torch

from img2prog.dsl import parse_program, to_blocks
from img2prog.executor.symbolic import execute
from img2prog.search import REWRITES, settle_programs

# rewrite -> (a reading it moves, what it writes instead)
CASES = {
    "drop_hidden_blocks": (
        """\
Draw(Top, Square, P=(-4, 0, 0), G=(2, 8))
Draw(Support, Cuboid, P=(-12, 0, 0), G=(8, 3))
Draw(Support, Cuboid, P=(-10, 0, 0), G=(2, 2))
""",
        """\
Draw(Top, Square, P=(-4, 0, 0), G=(2, 8))
Draw(Support, Cuboid, P=(-12, 0, 0), G=(8, 3))
"""),
    "straighten_steps": (
        """\
Draw(Top, Rectangle, P=(-8, -2, 0), G=(3, 7, 8))
For(2, Translation, u=(0, 12, 0))
  For(2, Translation, u=(0, 0, 13))
    Draw(Leg, Cuboid, P=(-13, -9, -7), G=(5, 2, 1))
  EndFor
EndFor
For(2, Translation, u=(0, 2, 13))
  Draw(HorizontalBar, Cuboid, P=(-12, -9, -7), G=(1, 12, 1))
EndFor
Draw(Back, Cuboid, P=(-5, 4, -8), G=(18, 2, 16, 4))
""",
        """\
Draw(Top, Rectangle, P=(-8, -2, 0), G=(3, 7, 8))
For(2, Translation, u=(0, 12, 0))
  For(2, Translation, u=(0, 0, 13))
    Draw(Leg, Cuboid, P=(-13, -9, -7), G=(5, 2, 1))
  EndFor
EndFor
For(2, Translation, u=(0, 0, 13))
  Draw(HorizontalBar, Cuboid, P=(-12, -9, -7), G=(1, 12, 1))
EndFor
Draw(Back, Cuboid, P=(-5, 4, -8), G=(18, 2, 16, 4))
"""),
    "grid_diagonal_copies": (
        """\
Draw(Top, Square, P=(0, 0, 0), G=(2, 6))
For(2, Translation, u=(0, 11, 11))
  Draw(Leg, Cuboid, P=(-11, -6, -6), G=(11, 1, 1))
EndFor
Draw(ChairBeam, Cuboid, P=(-11, -6, 5), G=(11, 1, 1))
Draw(ChairBeam, Cuboid, P=(-11, 5, -6), G=(11, 1, 1))
""",
        """\
Draw(Top, Square, P=(0, 0, 0), G=(2, 6))
For(2, Translation, u=(0, 11, 0))
  For(2, Translation, u=(0, 0, 11))
    Draw(Leg, Cuboid, P=(-11, -6, -6), G=(11, 1, 1))
  EndFor
EndFor
"""),
    "lower_hidden_tops": (
        """\
Draw(Top, Rectangle, P=(-2, -1, 0), G=(2, 12, 11))
Draw(Layer, Rectangle, P=(-6, -1, 0), G=(4, 12, 11))
Draw(VerticalBoard, Cuboid, P=(-6, -14, -11), G=(6, 1, 22))
Draw(Back, Cuboid, P=(-6, 11, -11), G=(12, 2, 22, 1))
""",
        """\
Draw(Top, Rectangle, P=(-2, -1, 0), G=(2, 13, 11))
Draw(Layer, Rectangle, P=(-6, -1, 0), G=(4, 12, 11))
Draw(VerticalBoard, Cuboid, P=(-6, -14, -11), G=(4, 1, 22))
Draw(Back, Cuboid, P=(-6, 11, -11), G=(12, 2, 22, 1))
"""),
    "raise_hidden_bottoms": (
        """\
Draw(Top, Circle, P=(-4, 0, 0), G=(3, 10))
Draw(Support, Cylinder, P=(-11, 0, 0), G=(7, 1))
For(4, Rotation, k=1, axis=a0)
  Draw(Leg, Line, P=(-11, 0, 0), G=(-11, -5, -5, 1))
EndFor
Draw(Back, Cuboid, P=(-1, 7, -7), G=(13, 1, 14, 0))
""",
        """\
Draw(Top, Circle, P=(-4, 0, 0), G=(3, 10))
Draw(Support, Cylinder, P=(-10, 0, 0), G=(6, 1))
For(4, Rotation, k=1, axis=a0)
  Draw(Leg, Line, P=(-11, 0, 0), G=(-11, -5, -5, 1))
EndFor
Draw(Back, Cuboid, P=(-1, 7, -7), G=(13, 1, 14, 0))
"""),
    "raise_tilted_bottoms": (
        """\
Draw(Top, Square, P=(-2, -1, 0), G=(4, 11))
Draw(Back, Cuboid, P=(-1, 7, -11), G=(12, 2, 22, 4))
""",
        """\
Draw(Top, Square, P=(-2, -1, 0), G=(4, 11))
Draw(Back, Cuboid, P=(2, 8, -11), G=(9, 2, 22, 3))
"""),
    "square_hidden_rectangles": (
        """\
Draw(Top, Rectangle, P=(-4, 0, 0), G=(3, 10, 11))
Draw(Support, Cuboid, P=(-9, 0, 0), G=(5, 9))
Draw(Base, Square, P=(-11, 0, 0), G=(2, 10))
For(2, Translation, u=(0, 0, 19))
  Draw(Sideboard, Cuboid, P=(-11, 0, -11), G=(17, 10, 3))
EndFor
Draw(Back, Cuboid, P=(-1, 7, -11), G=(12, 3, 22, 0))
""",
        """\
Draw(Top, Square, P=(-4, 0, 0), G=(3, 10))
Draw(Support, Cuboid, P=(-9, 0, 0), G=(5, 9))
Draw(Base, Square, P=(-11, 0, 0), G=(2, 10))
For(2, Translation, u=(0, 0, 19))
  Draw(Sideboard, Cuboid, P=(-11, 0, -11), G=(17, 10, 3))
EndFor
Draw(Back, Cuboid, P=(-1, 7, -11), G=(12, 3, 22, 0))
"""),
    "widen_tops_on_supports": (
        """\
Draw(Top, Square, P=(-2, -1, 0), G=(1, 6))
Draw(Support, Cuboid, P=(-12, 0, 0), G=(10, 7))
For(2, Translation, u=(0, 0, 10))
  Draw(Sideboard, Cuboid, P=(-2, -1, -7), G=(9, 6, 4))
EndFor
Draw(Back, Cuboid, P=(-2, 3, -7), G=(14, 4, 14, 1))
""",
        """\
Draw(Top, Square, P=(-2, 0, 0), G=(1, 7))
Draw(Support, Cuboid, P=(-12, 0, 0), G=(10, 7))
For(2, Translation, u=(0, 0, 10))
  Draw(Sideboard, Cuboid, P=(-2, -1, -7), G=(9, 6, 4))
EndFor
Draw(Back, Cuboid, P=(-2, 3, -7), G=(14, 4, 14, 1))
"""),
    "seats_beside_arm_panels": (
        """\
Draw(Support, Cuboid, P=(-10, 0, 0), G=(6, 6))
Draw(Base, Circle, P=(-12, 0, 0), G=(2, 6))
For(2, Translation, u=(0, 0, 10))
  Draw(Sideboard, Cuboid, P=(-8, 0, -7), G=(10, 6, 4))
EndFor
Draw(Back, Cuboid, P=(-4, 3, -7), G=(16, 3, 14, 0))
""",
        """\
Draw(Support, Cuboid, P=(-10, 0, 0), G=(2, 6))
Draw(Base, Circle, P=(-12, 0, 0), G=(2, 6))
For(2, Translation, u=(0, 0, 10))
  Draw(Sideboard, Cuboid, P=(-4, 0, -7), G=(6, 6, 4))
EndFor
Draw(Back, Cuboid, P=(-4, 3, -7), G=(16, 3, 14, 0))
Draw(Top, Rectangle, P=(-8, 0, 0), G=(4, 6, 7))
"""),
    "retract_hidden_ends": (
        """\
Draw(Top, Rectangle, P=(-1, 0, 0), G=(2, 9, 10))
For(2, Translation, u=(0, 0, 18))
  Draw(Leg, Cuboid, P=(-11, -9, -10), G=(10, 1, 2))
EndFor
For(2, Translation, u=(0, 0, 18))
  Draw(Leg, Cuboid, P=(-11, 8, -10), G=(23, 1, 2))
EndFor
For(2, Translation, u=(0, 0, 18))
  Draw(HorizontalBar, Cuboid, P=(-7, -9, -10), G=(1, 18, 2))
EndFor
Draw(Back, Cuboid, P=(1, 8, -8), G=(11, 1, 16, 0))
""",
        """\
Draw(Top, Rectangle, P=(-1, 0, 0), G=(2, 9, 10))
For(2, Translation, u=(0, 0, 18))
  Draw(Leg, Cuboid, P=(-11, -9, -10), G=(10, 1, 2))
EndFor
For(2, Translation, u=(0, 0, 18))
  Draw(Leg, Cuboid, P=(-11, 8, -10), G=(23, 1, 2))
EndFor
For(2, Translation, u=(0, 0, 18))
  Draw(HorizontalBar, Cuboid, P=(-7, -8, -10), G=(1, 16, 2))
EndFor
Draw(Back, Cuboid, P=(1, 8, -8), G=(11, 1, 16, 0))
"""),
    "retract_hidden_pair_ends": (
        """\
Draw(Top, Square, P=(-4, 0, 0), G=(2, 10))
For(2, Translation, u=(0, 0, 1))
  Draw(Back, Cuboid, P=(0, 7, -10), G=(11, 3, 19, 0))
EndFor
""",
        """\
Draw(Top, Square, P=(-4, 0, 0), G=(2, 10))
For(2, Translation, u=(0, 0, 10))
  Draw(Back, Cuboid, P=(0, 7, -10), G=(11, 3, 10, 0))
EndFor
"""),
    "shrink_hidden_centred": (
        """\
Draw(Top, Rectangle, P=(10, 0, 0), G=(1, 4, 10))
Draw(Layer, Rectangle, P=(-5, 0, 0), G=(1, 4, 7))
For(2, Translation, u=(0, 0, 15))
  Draw(Sideboard, Cuboid, P=(-11, 0, -9), G=(21, 4, 3))
EndFor
""",
        """\
Draw(Top, Rectangle, P=(10, 0, 0), G=(1, 4, 10))
Draw(Layer, Rectangle, P=(-5, 0, 0), G=(1, 4, 6))
For(2, Translation, u=(0, 0, 15))
  Draw(Sideboard, Cuboid, P=(-11, 0, -9), G=(21, 4, 3))
EndFor
"""),
    "lower_shared_faces": (
        """\
Draw(Top, Square, P=(-9, 0, 0), G=(5, 8))
Draw(Support, Cuboid, P=(-11, 0, 0), G=(2, 8))
Draw(Base, Square, P=(-12, 0, 0), G=(1, 8))
For(2, Translation, u=(0, 0, 13))
  Draw(Sideboard, Cuboid, P=(-4, -1, -8), G=(7, 7, 3))
EndFor
Draw(Back, Cuboid, P=(-4, 5, -8), G=(17, 3, 16, 0))
""",
        """\
Draw(Top, Square, P=(-10, 0, 0), G=(6, 8))
Draw(Support, Cuboid, P=(-11, 0, 0), G=(1, 8))
Draw(Base, Square, P=(-12, 0, 0), G=(1, 8))
For(2, Translation, u=(0, 0, 13))
  Draw(Sideboard, Cuboid, P=(-4, -1, -8), G=(7, 7, 3))
EndFor
Draw(Back, Cuboid, P=(-4, 5, -8), G=(17, 3, 16, 0))
"""),
    "merge_stacked_parts": (
        """\
Draw(Top, Square, P=(-10, 0, 0), G=(6, 8))
Draw(Support, Cuboid, P=(-11, 0, 0), G=(1, 8))
Draw(Base, Square, P=(-12, 0, 0), G=(1, 8))
For(2, Translation, u=(0, 0, 13))
  Draw(Sideboard, Cuboid, P=(-4, -1, -8), G=(7, 7, 3))
EndFor
Draw(Back, Cuboid, P=(-4, 5, -8), G=(17, 3, 16, 0))
""",
        """\
Draw(Top, Square, P=(-12, 0, 0), G=(8, 8))
For(2, Translation, u=(0, 0, 13))
  Draw(Sideboard, Cuboid, P=(-4, -1, -8), G=(7, 7, 3))
EndFor
Draw(Back, Cuboid, P=(-4, 5, -8), G=(17, 3, 16, 0))
"""),
    "merge_side_by_side_parts": (
        """\
Draw(Back, Cuboid, P=(0, 3, -5), G=(11, 2, 10, 1))
Draw(Back, Cuboid, P=(0, 5, -5), G=(11, 1, 10, 1))
""",
        """\
Draw(Back, Cuboid, P=(0, 3, -5), G=(11, 3, 10, 1))
"""),
    "backs_between_posts_as_one": (
        """\
Draw(Top, Rectangle, P=(-5, 0, 0), G=(3, 6, 7))
For(2, Translation, u=(0, 0, 11))
  Draw(Leg, Cuboid, P=(-2, 5, -7), G=(15, 1, 2))
EndFor
For(2, Translation, u=(0, 10, 0))
  For(2, Translation, u=(0, 0, 12))
    Draw(Leg, Cuboid, P=(-12, -6, -7), G=(7, 2, 2))
  EndFor
EndFor
For(2, Translation, u=(0, 0, 12))
  Draw(HorizontalBar, Cuboid, P=(-10, -4, -7), G=(1, 8, 2))
EndFor
Draw(Back, Cuboid, P=(-2, 5, -5), G=(15, 1, 9, 0))
""",
        """\
Draw(Top, Rectangle, P=(-5, 0, 0), G=(3, 6, 7))
For(2, Translation, u=(0, 10, 0))
  For(2, Translation, u=(0, 0, 12))
    Draw(Leg, Cuboid, P=(-12, -6, -7), G=(7, 2, 2))
  EndFor
EndFor
For(2, Translation, u=(0, 0, 12))
  Draw(HorizontalBar, Cuboid, P=(-10, -4, -7), G=(1, 8, 2))
EndFor
Draw(Back, Cuboid, P=(-2, 5, -7), G=(15, 1, 13, 0))
"""),
    "rear_legs_up_as_posts": (
        """\
Draw(Top, Square, P=(-2, 0, 0), G=(1, 10))
For(2, Translation, u=(0, 18, 0))
  For(2, Translation, u=(0, 0, 19))
    Draw(Leg, Cuboid, P=(-12, -10, -10), G=(10, 2, 1))
  EndFor
EndFor
For(2, Translation, u=(0, 0, 19))
  Draw(ChairBeam, Cuboid, P=(12, 8, -10), G=(1, 2, 1))
EndFor
Draw(Back, Cuboid, P=(-1, 8, -10), G=(13, 2, 20, 0))
""",
        """\
Draw(Top, Square, P=(-2, 0, 0), G=(1, 10))
For(2, Translation, u=(0, 0, 19))
  Draw(Leg, Cuboid, P=(-12, -10, -10), G=(10, 2, 1))
EndFor
For(2, Translation, u=(0, 0, 19))
  Draw(Leg, Cuboid, P=(-12, 8, -10), G=(25, 2, 1))
EndFor
Draw(Back, Cuboid, P=(-1, 8, -9), G=(13, 2, 18, 0))
"""),
    "tops_between_flanks_as_one": (
        """\
Draw(Top, Square, P=(-1, 0, 0), G=(1, 7))
For(2, Translation, u=(0, 11, 0))
  For(2, Translation, u=(0, 0, 17))
    Draw(Leg, Cuboid, P=(-12, -6, -9), G=(11, 1, 1))
  EndFor
EndFor
For(2, Translation, u=(0, 0, 16))
  Draw(HorizontalBar, Cuboid, P=(-1, -7, -9), G=(1, 13, 2))
EndFor
Draw(Back, Cuboid, P=(-1, 6, -9), G=(14, 1, 18, 0))
""",
        """\
Draw(Top, Rectangle, P=(-1, 0, 0), G=(1, 7, 9))
For(2, Translation, u=(0, 11, 0))
  For(2, Translation, u=(0, 0, 17))
    Draw(Leg, Cuboid, P=(-12, -6, -9), G=(11, 1, 1))
  EndFor
EndFor
Draw(Back, Cuboid, P=(-1, 6, -9), G=(14, 1, 18, 0))
"""),
    "bars_between_beams_as_one": (
        """\
Draw(Top, Circle, P=(-5, 0, 0), G=(3, 7))
For(2, Translation, u=(0, 0, 6))
  Draw(HorizontalBar, Cuboid, P=(-1, -5, -4), G=(2, 8, 2))
EndFor
For(2, Translation, u=(0, 6, 0))
  For(2, Translation, u=(0, 0, 6))
    Draw(ChairBeam, Cuboid, P=(-1, -3, -4), G=(2, 1, 2))
  EndFor
EndFor
""",
        """\
Draw(Top, Circle, P=(-5, 0, 0), G=(3, 7))
For(2, Translation, u=(0, 0, 6))
  Draw(HorizontalBar, Cuboid, P=(-1, -5, -4), G=(2, 9, 2))
EndFor
"""),
    "seats_under_backs": (
        """\
Draw(Top, Rectangle, P=(-1, 0, 0), G=(1, 4, 7))
Draw(Support, Cuboid, P=(-10, 1, 0), G=(9, 1))
Draw(Back, Cuboid, P=(-1, 4, -7), G=(14, 2, 14, 1))
""",
        """\
Draw(Top, Rectangle, P=(-1, 1, 0), G=(1, 5, 7))
Draw(Support, Cuboid, P=(-10, 1, 0), G=(9, 1))
Draw(Back, Cuboid, P=(0, 4, -7), G=(13, 2, 14, 1))
"""),
    "merge_looped_boxes": (
        """\
For(2, Translation, u=(0, 0, 17))
  Draw(Sideboard, Cuboid, P=(-5, 0, -9), G=(6, 9, 1))
EndFor
For(2, Translation, u=(0, 0, 20))
  Draw(Sideboard, Cuboid, P=(-5, 0, -11), G=(6, 9, 2))
EndFor
""",
        """\
For(2, Translation, u=(0, 0, 19))
  Draw(Sideboard, Cuboid, P=(-5, 0, -11), G=(6, 9, 3))
EndFor
"""),
    "merge_touching_copies": (
        """\
Draw(Top, Rectangle, P=(-7, 0, 0), G=(16, 6, 12))
For(2, Translation, u=(0, 0, 23))
  Draw(Sideboard, Cuboid, P=(-7, 0, -12), G=(1, 6, 1))
EndFor
For(3, Translation, u=(4, 0, 0))
  Draw(Locker, Cuboid, P=(-6, -6, -11), G=(4, 11, 22))
EndFor
Draw(VerticalBoard, Cuboid, P=(-6, 5, -11), G=(12, 1, 22))
""",
        """\
Draw(Top, Rectangle, P=(-7, 0, 0), G=(16, 6, 12))
For(2, Translation, u=(0, 0, 23))
  Draw(Sideboard, Cuboid, P=(-7, 0, -12), G=(1, 6, 1))
EndFor
Draw(Locker, Cuboid, P=(-6, -6, -11), G=(12, 11, 22))
Draw(VerticalBoard, Cuboid, P=(-6, 5, -11), G=(12, 1, 22))
"""),
    "nest_shifted_copies": (
        """\
Draw(Top, Rectangle, P=(6, 0, 0), G=(1, 6, 9))
Draw(Layer, Rectangle, P=(-6, 0, 0), G=(1, 6, 7))
For(2, Translation, u=(0, 0, 16))
  Draw(Sideboard, Cuboid, P=(-6, 0, -9), G=(12, 6, 2))
EndFor
Draw(VerticalBoard, Cuboid, P=(-5, -6, -7), G=(11, 1, 14))
Draw(VerticalBoard, Cuboid, P=(-5, 5, -7), G=(11, 1, 14))
""",
        """\
Draw(Top, Rectangle, P=(6, 0, 0), G=(1, 6, 9))
Draw(Layer, Rectangle, P=(-6, 0, 0), G=(1, 6, 7))
For(2, Translation, u=(0, 0, 16))
  Draw(Sideboard, Cuboid, P=(-6, 0, -9), G=(12, 6, 2))
EndFor
For(2, Translation, u=(0, 11, 0))
  Draw(VerticalBoard, Cuboid, P=(-5, -6, -7), G=(11, 1, 14))
EndFor
"""),
    "give_corners_to_a2_bars": (
        """\
For(2, Translation, u=(0, 0, 9))
  Draw(HorizontalBar, Cuboid, P=(9, -8, -6), G=(1, 16, 3))
EndFor
For(2, Translation, u=(0, 15, 0))
  Draw(HorizontalBar, Cuboid, P=(9, -8, -3), G=(1, 1, 6))
EndFor
""",
        """\
For(2, Translation, u=(0, 0, 9))
  Draw(HorizontalBar, Cuboid, P=(9, -7, -6), G=(1, 14, 3))
EndFor
For(2, Translation, u=(0, 15, 0))
  Draw(HorizontalBar, Cuboid, P=(9, -8, -6), G=(1, 1, 12))
EndFor
"""),
    "split_bar_chains_at_legs": (
        """\
Draw(Top, Rectangle, P=(8, 0, 0), G=(1, 4, 10))
For(2, Translation, u=(0, 4, 0))
  For(2, Translation, u=(0, 0, 14))
    Draw(Leg, Cuboid, P=(-9, -3, -8), G=(17, 2, 2))
  EndFor
EndFor
Draw(HorizontalBar, Cuboid, P=(-3, -1, -7), G=(2, 2, 14))
For(2, Translation, u=(0, 0, 15))
  Draw(HorizontalBar, Cuboid, P=(-3, -1, -8), G=(2, 2, 1))
EndFor
""",
        """\
Draw(Top, Rectangle, P=(8, 0, 0), G=(1, 4, 10))
For(2, Translation, u=(0, 4, 0))
  For(2, Translation, u=(0, 0, 14))
    Draw(Leg, Cuboid, P=(-9, -3, -8), G=(17, 2, 2))
  EndFor
EndFor
Draw(HorizontalBar, Cuboid, P=(-3, -1, -6), G=(2, 2, 12))
For(2, Translation, u=(0, 0, 14))
  Draw(HorizontalBar, Cuboid, P=(-3, -1, -8), G=(2, 2, 2))
EndFor
"""),
    "stand_legs_on_bars": (
        """\
For(2, Translation, u=(0, 0, 6))
  Draw(Leg, Cuboid, P=(-12, -7, -4), G=(9, 1, 2))
EndFor
For(2, Translation, u=(0, 0, 6))
  Draw(HorizontalBar, Cuboid, P=(-12, -6, -4), G=(1, 8, 2))
EndFor
""",
        """\
For(2, Translation, u=(0, 0, 6))
  Draw(Leg, Cuboid, P=(-11, -7, -4), G=(8, 1, 2))
EndFor
For(2, Translation, u=(0, 0, 6))
  Draw(HorizontalBar, Cuboid, P=(-12, -7, -4), G=(1, 9, 2))
EndFor
"""),
    "grid_rear_posts": (
        """\
Draw(Top, Rectangle, P=(-3, 0, 0), G=(2, 9, 10))
For(2, Translation, u=(0, 0, 18))
  Draw(Leg, Cuboid, P=(-12, -8, -10), G=(9, 1, 2))
EndFor
For(2, Translation, u=(0, 0, 18))
  Draw(Leg, Cuboid, P=(-12, 7, -10), G=(25, 1, 2))
EndFor
Draw(Back, Cuboid, P=(-1, 7, -8), G=(14, 1, 16, 0))
""",
        """\
Draw(Top, Rectangle, P=(-3, 0, 0), G=(2, 9, 10))
For(2, Translation, u=(0, 15, 0))
  For(2, Translation, u=(0, 0, 18))
    Draw(Leg, Cuboid, P=(-12, -8, -10), G=(9, 1, 2))
  EndFor
EndFor
Draw(Back, Cuboid, P=(-1, 7, -10), G=(14, 1, 20, 0))
"""),
    "square_discs": (
        """\
Draw(Top, Circle, P=(-4, 0, 0), G=(3, 10))
Draw(Support, Cylinder, P=(-10, 0, 0), G=(6, 1))
For(4, Rotation, k=1, axis=a0)
  Draw(Leg, Line, P=(-11, 0, 0), G=(-11, -5, -5, 1))
EndFor
Draw(Back, Cuboid, P=(-1, 7, -7), G=(13, 1, 14, 0))
""",
        """\
Draw(Top, Circle, P=(-4, 0, 0), G=(3, 10))
Draw(Support, Cuboid, P=(-10, 0, 0), G=(6, 1))
For(4, Rotation, k=1, axis=a0)
  Draw(Leg, Line, P=(-11, 0, 0), G=(-11, -5, -5, 1))
EndFor
Draw(Back, Cuboid, P=(-1, 7, -7), G=(13, 1, 14, 0))
"""),
    "order_column_roles": (
        """\
Draw(Top, Square, P=(-12, 0, 0), G=(2, 5))
Draw(Support, Cuboid, P=(-10, 0, 0), G=(5, 6))
Draw(Base, Circle, P=(-13, 0, 0), G=(1, 6))
""",
        """\
Draw(Support, Cuboid, P=(-12, 0, 0), G=(2, 5))
Draw(Top, Square, P=(-10, 0, 0), G=(5, 6))
Draw(Base, Circle, P=(-13, 0, 0), G=(1, 6))
"""),
    "thin_supports_as_bases": (
        """\
Draw(Top, Square, P=(-10, 0, 0), G=(7, 10))
Draw(Support, Cylinder, P=(-11, 0, 0), G=(1, 10))
For(2, Translation, u=(0, 0, 16))
  Draw(Sideboard, Cuboid, P=(-11, 0, -10), G=(16, 10, 4))
EndFor
""",
        """\
Draw(Top, Square, P=(-10, 0, 0), G=(7, 10))
Draw(Base, Circle, P=(-11, 0, 0), G=(1, 10))
For(2, Translation, u=(0, 0, 16))
  Draw(Sideboard, Cuboid, P=(-11, 0, -10), G=(16, 10, 4))
EndFor
"""),
    "seats_under_backs_as_tops": (
        """\
Draw(Support, Cylinder, P=(-11, 0, 0), G=(10, 10))
For(2, Translation, u=(0, 0, 20))
  Draw(Sideboard, Cuboid, P=(-11, 0, -11), G=(17, 10, 2))
EndFor
Draw(Back, Cuboid, P=(-1, 7, -11), G=(13, 3, 22, 0))
""",
        """\
Draw(Top, Circle, P=(-11, 0, 0), G=(10, 10))
For(2, Translation, u=(0, 0, 20))
  Draw(Sideboard, Cuboid, P=(-11, 0, -11), G=(17, 10, 2))
EndFor
Draw(Back, Cuboid, P=(-1, 7, -11), G=(13, 3, 22, 0))
"""),
    "long_beams_as_bars": (
        """\
Draw(Top, Square, P=(-2, 1, 0), G=(2, 11))
Draw(ChairBeam, Cuboid, P=(-11, 11, -11), G=(2, 1, 22))
""",
        """\
Draw(Top, Square, P=(-2, 1, 0), G=(2, 11))
Draw(HorizontalBar, Cuboid, P=(-11, 11, -11), G=(2, 1, 22))
"""),
    "thick_bars_as_sideboards": (
        """\
Draw(Top, Circle, P=(5, 0, 0), G=(4, 10))
For(2, Translation, u=(0, 12, 0))
  For(2, Translation, u=(0, 0, 11))
    Draw(Leg, Cuboid, P=(-5, -7, -6), G=(10, 2, 1))
  EndFor
EndFor
For(2, Translation, u=(0, 0, 11))
  Draw(HorizontalBar, Cuboid, P=(-8, -7, -6), G=(3, 14, 1))
EndFor
""",
        """\
Draw(Top, Circle, P=(5, 0, 0), G=(4, 10))
For(2, Translation, u=(0, 12, 0))
  For(2, Translation, u=(0, 0, 11))
    Draw(Leg, Cuboid, P=(-5, -7, -6), G=(10, 2, 1))
  EndFor
EndFor
For(2, Translation, u=(0, 0, 11))
  Draw(Sideboard, Cuboid, P=(-8, 0, -6), G=(3, 7, 1))
EndFor
"""),
    "trim_hidden_copies": (
        """\
For(3, Translation, u=(0, 0, 12))
  Draw(Leg, Cuboid, P=(-11, -7, -7), G=(5, 1, 2))
EndFor
""",
        """\
For(2, Translation, u=(0, 0, 12))
  Draw(Leg, Cuboid, P=(-11, -7, -7), G=(5, 1, 2))
EndFor
"""),
    "unwrap_single_loops": (
        """\
Draw(Top, Rectangle, P=(-7, 0, 0), G=(16, 6, 12))
For(1, Translation, u=(0, 0, 23))
  Draw(Sideboard, Cuboid, P=(-7, 0, -12), G=(1, 6, 1))
EndFor
Draw(Locker, Cuboid, P=(-6, -6, -11), G=(12, 11, 22))
Draw(VerticalBoard, Cuboid, P=(-6, 5, -11), G=(12, 1, 22))
""",
        """\
Draw(Top, Rectangle, P=(-7, 0, 0), G=(16, 6, 12))
Draw(Sideboard, Cuboid, P=(-7, 0, -12), G=(1, 6, 1))
Draw(Locker, Cuboid, P=(-6, -6, -11), G=(12, 11, 22))
Draw(VerticalBoard, Cuboid, P=(-6, 5, -11), G=(12, 1, 22))
"""),
    "order_nested_steps": (
        """\
For(2, Translation, u=(0, 0, 13))
  For(2, Translation, u=(0, 15, 0))
    Draw(Leg, Cuboid, P=(-12, -8, -7), G=(8, 1, 1))
  EndFor
EndFor
""",
        """\
For(2, Translation, u=(0, 15, 0))
  For(2, Translation, u=(0, 0, 13))
    Draw(Leg, Cuboid, P=(-12, -8, -7), G=(8, 1, 1))
  EndFor
EndFor
"""),
    "stack_ids_upward": (
        """\
Draw(Support, Cuboid, P=(-10, 0, 0), G=(5, 6))
Draw(Top, Square, P=(-12, 0, 0), G=(2, 5))
Draw(Base, Circle, P=(-13, 0, 0), G=(1, 6))
""",
        """\
Draw(Top, Square, P=(-10, 0, 0), G=(5, 6))
Draw(Support, Cuboid, P=(-12, 0, 0), G=(2, 5))
Draw(Base, Circle, P=(-13, 0, 0), G=(1, 6))
"""),
    "start_rotations_first": (
        """\
Draw(Top, Square, P=(3, 0, 0), G=(2, 12))
Draw(Support, Cuboid, P=(-3, 0, 0), G=(6, 2))
For(4, Rotation, k=1, axis=a0)
  Draw(Leg, Line, P=(-3, 0, 0), G=(-5, -10, 0, 1))
EndFor
""",
        """\
Draw(Top, Square, P=(3, 0, 0), G=(2, 12))
Draw(Support, Cuboid, P=(-3, 0, 0), G=(6, 2))
For(4, Rotation, k=1, axis=a0)
  Draw(Leg, Line, P=(-3, 0, 0), G=(-5, 0, 10, 1))
EndFor
"""),
}


def _blocks(src: str) -> torch.Tensor:
    return torch.from_numpy(to_blocks(parse_program(src)))[None]


def _apply(rewrite, blocks: torch.Tensor) -> torch.Tensor:
    return rewrite(blocks, size=32, drawn=execute(blocks, size=32, packed=True))


def test_every_rewrite_has_a_case_and_says_what_it_makes_canonical():
    names = [r.name for r in REWRITES]
    assert len(set(names)) == len(names)
    assert set(CASES) == set(names)
    for r in REWRITES:
        assert r.fn.__doc__ and len(r.fn.__doc__.split()) >= 8, r.name


@pytest.mark.parametrize("rewrite", REWRITES, ids=lambda r: r.name)
def test_rewrite_writes_its_reading_canonically(rewrite):
    read, want = (_blocks(s) for s in CASES[rewrite.name])
    got = _apply(rewrite, read)
    assert torch.equal(got, want)
    assert torch.equal(execute(got), execute(read))  # the drawing never changes
    settled = settle_programs(read)
    assert torch.equal(_apply(rewrite, settled), settled)  # and the canonical form is left alone
