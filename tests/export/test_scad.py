"""The OpenSCAD export: the script reads like the program, and rendered by the real
openscad and voxelised it draws what the symbolic executor draws (issue 36, item 1).

The acceptance check renders 100 template programs of every category; the normal
suite renders 15 of each (about 20 s on two cores).  IMG2PROG_SCAD_COUNT=100 runs the
full check here, as does ``python -m img2prog.export.check --count 100``.
"""
import os

import numpy as np
import pytest

import img2prog
from img2prog.core import constants as C
from img2prog.data.sampling import CATEGORIES
from img2prog.dsl import Draw
from img2prog.executor.mesh import primitives_to_mesh, voxels_to_mesh
from img2prog.executor.symbolic import unroll
from img2prog.export import to_scad
from img2prog.export.check import openscad_path, scad_ious, scad_voxels, voxelise_triangles

COUNT = int(os.environ.get("IMG2PROG_SCAD_COUNT", "15"))

needs_openscad = pytest.mark.skipif(openscad_path() is None,
                                    reason="openscad is absent (apt-get install openscad): scripts not rendered")

from shared_programs import TABLE  # noqa: E402

STAR = """\
Draw(Top, Circle, P=(-2, 0, 0), G=(3, 9))
Draw(Support, Cylinder, P=(-10, -1, -1), G=(9, 1))
For(5, Rotation, k=1, axis=a0)
  Draw(Leg, Line, P=(-10, -1, -1), G=(-11, -8, 7, 1))
EndFor
"""

# Programs beyond the templates, each at a rule the executor is exact about.
CASES = {
    "cross arms, rotated and not": "For(4, Rotation, k=1, axis=a0)\n  Draw(Base, Line, P=(-16, 0, 0), G=(2, 9, 0))\n"
                                   "EndFor\nDraw(Base, Line, P=(-12, 3, 3), G=(2, 9, -3))",
    "backs with half shifts, moved by a loop": "Draw(Back, Cuboid, P=(-3, 1, -4), G=(4, 2, 8, 2))\n"
                                              "Draw(Back, Cuboid, P=(-3, -6, -4), G=(4, 2, 8, 6))\n"
                                              "For(3, Translation, u=(1, 1, 0))\n"
                                              "  Draw(Back, Cuboid, P=(2, -8, 5), G=(6, 2, 3, 3))\nEndFor",
    "a back below the grid": "Draw(Back, Cuboid, P=(-20, 0, -4), G=(10, 2, 8, 5))",
    "a loop moving a segment's first end only": "For(3, Translation, u=(0, 4, 2))\n"
                                                "  Draw(Leg, Line, P=(-16, -8, -8), G=(-2, 0, 0, 1))\nEndFor",
    "a rotation around a loop": "For(3, Rotation, k=1, axis=a0)\n  For(2, Translation, u=(0, 2, 0))\n"
                                "    Draw(Leg, Line, P=(-10, 0, 0), G=(-14, 0, 9, 1))\n  EndFor\nEndFor",
    "clipped and empty parts": "Draw(Top, Circle, P=(10, 4, 2), G=(10, 16))\n"
                               "Draw(Leg, Cuboid, P=(-20, -20, -20), G=(30, 3, 3))\n"
                               "Draw(Leg, Cuboid, P=(0, 0, 0), G=(0, 3, 3))\n"
                               "Draw(Layer, Rectangle, P=(0, 0, 0), G=(2, -3, 3))\n"
                               "Draw(Sideboard, Cuboid, P=(-5, 3, -14), G=(8, 2, 3))",
    "discs": "Draw(Top, Circle, P=(10, 0, 0), G=(2, 14))\nDraw(Base, Circle, P=(-16, 0, 0), G=(2, 5))\n"
             "Draw(Support, Cylinder, P=(-14, 0, 0), G=(20, 7))\nDraw(Base, Circle, P=(4, 0, 0), G=(2, 10))",
    "segments": "Draw(Leg, Line, P=(-16, -8, -8), G=(10, 8, 6, 0))\nDraw(Leg, Line, P=(0, -10, 0), G=(0, 10, 0, 1))\n"
                "Draw(Leg, Line, P=(-16, 5, 5), G=(-16, 5, 5, 2))",
}


# ------------------------------------------------------------------ the script's text
def test_script_names_values_loops_and_parts():
    text = to_scad(img2prog.parse(TABLE), title="table")
    assert text.startswith("// table, as OpenSCAD")
    for decl in ("top_h = 7; top_c1 = 0; top_c2 = 0; top_t = 2; top_r1 = 10; top_r2 = 12;",
                 "leg_h = -16; leg_s1 = -9; leg_s2 = -11; leg_t = 23; leg_r1 = 2; leg_r2 = 2;",
                 "loop_1_n = 2; loop_1_u = [0, 0, 20];", "loop_2_n = 2; loop_2_u = [0, 16, 0];"):
        assert decl in text
    assert "for (i1 = [0 : loop_1_n - 1]) translate(i1 * loop_1_u) {" in text
    assert "for (i2 = [0 : loop_2_n - 1]) translate(i2 * loop_2_u) {" in text
    assert "// Leg (Cuboid)" in text and "// Top (Rectangle)" in text
    assert "cuboid([leg_h, leg_s1, leg_s2], leg_t, leg_r1, leg_r2);" in text
    assert "intersection() {" in text and "cube([grid, grid, grid]);" in text  # clipped to the grid
    assert text.index("top_h = 7") < text.index("intersection() {")  # the values first


def test_parts_of_one_kind_are_numbered():
    text = to_scad(img2prog.parse("Draw(Leg, Cuboid, P=(0, 0, 0), G=(1, 1, 1))\n"
                                  "Draw(Leg, Line, P=(0, 0, 0), G=(3, 3, 3, 1))"))
    assert "leg_1_h = 0;" in text and "leg_2_P = [0, 0, 0]; leg_2_Q = [3, 3, 3]; leg_2_r = 1;" in text
    assert "// Leg (Line)" in text


def test_rotation_of_segments_lists_the_executors_rounded_end_points():
    prog = img2prog.parse(STAR)
    text = to_scad(prog)
    rows = unroll(prog)
    ends = ", ".join("[" + ", ".join(str(v) for v in r[4:7]) + "]" for r in rows if r[0] == C.ID_LINE)
    assert f"leg_Q_turned = [{ends}];" in text
    assert "for (i1 = [0 : loop_1_n - 1]) {" in text
    assert "segment(leg_P, leg_Q_turned[i1], leg_r);" in text


def test_a_loop_moving_a_segment_passes_its_offset():
    text = to_scad(img2prog.parse(CASES["a loop moving a segment's first end only"]))
    assert "segment(leg_P + i1 * loop_1_u, leg_Q, leg_r);" in text and "translate(i1" not in text


def test_bad_program_is_refused():
    from img2prog.core.errors import ProgramError

    with pytest.raises(ProgramError):
        to_scad((Draw("Leg", "Cuboid", (0, 0, 0), (1, 1)),))


# ------------------------------------------------------------------ the voxeliser
@pytest.mark.parametrize("seed", range(3))
def test_voxeliser_is_exact_on_voxel_surfaces(seed):
    """Marching-cubes surfaces pass midway between voxel centres, and their faces meet
    at edges and vertices through centres: the voxeliser gives the grid back exactly."""
    rng = np.random.default_rng(seed)
    grid = rng.random((C.GRID_SIZE,) * 3) < 0.3
    assert np.array_equal(voxelise_triangles(voxels_to_mesh(grid).triangles), grid)


def test_voxeliser_takes_the_union_of_overlapping_parts():
    prog = img2prog.parse(TABLE + "Draw(Leg, Cuboid, P=(-16, -9, -11), G=(10, 4, 4))\n")
    grid = img2prog.execute(prog)[0].numpy()
    assert np.array_equal(voxelise_triangles(primitives_to_mesh(unroll(prog)).triangles), grid)


# ------------------------------------------------------------------ rendered by openscad
@needs_openscad
@pytest.mark.parametrize("category", CATEGORIES)
def test_templates_render_to_the_executors_voxels(category):
    progs = img2prog.sample(category, COUNT, seed=0)
    ious = scad_ious(progs, workers=2)
    assert min(ious) >= C.SCAD_MIN_IOU, f"{category}: IoU {min(ious):.4f} at program {int(np.argmin(ious))}"


@needs_openscad
@pytest.mark.parametrize("name", sorted(CASES))
def test_rules_render_exactly(name, tmp_path):
    prog = img2prog.parse(CASES[name])
    got = scad_voxels(prog, folder=tmp_path)
    want = img2prog.execute(prog)[0].numpy()
    assert np.array_equal(got, want), f"{name}: {int((got != want).sum())} voxels differ"


@needs_openscad
def test_star_base_renders_exactly(tmp_path):
    prog = img2prog.parse(STAR)
    assert np.array_equal(scad_voxels(prog, folder=tmp_path), img2prog.execute(prog)[0].numpy())
