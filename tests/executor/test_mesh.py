"""Tests of img2prog.executor.mesh: marching cubes, program meshes and export."""
from __future__ import annotations

import numpy as np
import pytest

from img2prog.core.constants import ID_BACK, ID_LEG_CUBOID, ID_LINE, ID_SUPPORT_CYLINDER, ID_TOP_RECTANGLE
from img2prog.core.errors import InputError, ShapeError
from img2prog.executor.mesh import export_mesh, primitives_to_mesh, voxels_to_mesh


def _rows(*rows: list[int]) -> np.ndarray:
    return np.array([list(r) + [0] * (8 - len(r)) for r in rows], dtype=np.int64)


def test_voxels_to_mesh_solid_box():
    v = np.zeros((16, 16, 16), bool)
    v[2:6, 3:8, 4:10] = True  # 4 x 5 x 6 = 120 voxels
    mesh = voxels_to_mesh(v)
    assert mesh.is_watertight
    assert 90 < mesh.volume < 125
    np.testing.assert_allclose(mesh.bounds, [[2, 3, 4], [6, 8, 10]], atol=0.5)


def test_voxels_to_mesh_touching_border_is_closed_and_scaled():
    v = np.ones((4, 4, 4), bool)
    mesh = voxels_to_mesh(v, voxel_size=0.5)
    assert mesh.is_watertight
    np.testing.assert_allclose(mesh.bounds, [[0, 0, 0], [2, 2, 2]], atol=0.25)


def test_voxels_to_mesh_empty():
    with pytest.raises(ShapeError, match="empty"):
        voxels_to_mesh(np.zeros((8, 8, 8), bool))
    with pytest.raises(ShapeError):
        voxels_to_mesh(np.zeros((8, 8), bool))


def test_corner_cuboid_bounds_exact():
    # Leg: a0 [16-5, 16-5+4), a1 [16+2, 16+2+5), a2 [16+3, 16+3+6).
    mesh = primitives_to_mesh(_rows([ID_LEG_CUBOID, -5, 2, 3, 4, 5, 6]))
    np.testing.assert_array_equal(mesh.bounds, [[11, 18, 19], [15, 23, 25]])
    assert mesh.is_watertight and mesh.volume == pytest.approx(120)
    np.testing.assert_array_equal(mesh.metadata["part_ids"], [ID_LEG_CUBOID] * len(mesh.faces))


def test_boxes_are_clamped_and_scaled():
    # Top rectangle centred at a1 = 16 + 10 with half width 10 leaves the grid: clamp to 32.
    mesh = primitives_to_mesh(_rows([ID_TOP_RECTANGLE, 0, 10, 0, 2, 10, 4]))
    np.testing.assert_array_equal(mesh.bounds, [[16, 16, 12], [18, 32, 20]])
    big = primitives_to_mesh(_rows([ID_TOP_RECTANGLE, 0, 10, 0, 2, 10, 4]), grid_size=64)
    np.testing.assert_allclose(big.bounds, [[32, 32, 24], [36, 64, 40]])
    assert len(primitives_to_mesh(_rows([ID_LEG_CUBOID, 20, 0, 0, 4, 2, 2])).faces) == 0  # outside


def test_disc_radius():
    # Support cylinder: a0 [16, 19), centre (16+1, 16+2), radius 5.
    mesh = primitives_to_mesh(_rows([ID_SUPPORT_CYLINDER, 0, 1, 2, 3, 5]))
    v = mesh.vertices
    radial = np.hypot(v[:, 1] - 17, v[:, 2] - 18)
    np.testing.assert_allclose(radial[radial > 1e-6], 5.0, atol=1e-6)
    np.testing.assert_allclose(mesh.bounds[:, 0], [16, 19])
    assert mesh.is_watertight


def test_disc_clipped_to_grid():
    mesh = primitives_to_mesh(_rows([ID_SUPPORT_CYLINDER, -16, 0, 0, 2, 20]))
    assert mesh.bounds.min() >= -1e-6 and mesh.bounds.max() <= 32 + 1e-6
    assert mesh.is_watertight


def test_line_and_back():
    line = primitives_to_mesh(_rows([ID_LINE, -10, 0, 0, 5, 0, 0, 1]))
    np.testing.assert_allclose(line.bounds[:, 0], [6.5, 21.5])
    back = primitives_to_mesh(_rows([ID_BACK, 0, 4, -8, 10, 2, 16, 3]))
    np.testing.assert_allclose(back.bounds, [[16, 20, 8], [26, 25, 24]])
    assert back.volume == pytest.approx(10 * 2 * 16)


def test_union_of_overlapping_boxes():
    rows = _rows([ID_LEG_CUBOID, 0, 0, 0, 4, 4, 4], [0], [ID_LEG_CUBOID, 2, 2, 2, 4, 4, 4])
    cat = primitives_to_mesh(rows)
    assert cat.volume == pytest.approx(128)
    uni = primitives_to_mesh(rows, union=True)
    assert uni.is_watertight
    assert uni.volume == pytest.approx(128 - 8)
    assert set(uni.metadata["part_rows"].tolist()) == {0, 2}
    assert len(uni.metadata["part_ids"]) == len(uni.faces)


def test_rows_validation():
    with pytest.raises(ShapeError, match="loop"):
        primitives_to_mesh(_rows([19, 2, 0, 0]))
    with pytest.raises(ShapeError):
        primitives_to_mesh(np.zeros((3, 7), int))
    empty = primitives_to_mesh(np.zeros((0, 8), int))
    assert len(empty.faces) == 0 and len(empty.metadata["part_ids"]) == 0


@pytest.mark.parametrize("ext", [".obj", ".glb", ".ply", ".stl"])
def test_export_round_trip(tmp_path, ext):
    import trimesh

    mesh = primitives_to_mesh(_rows([ID_LEG_CUBOID, 0, 0, 0, 4, 5, 6]))
    path = export_mesh(mesh, tmp_path / f"part{ext}")
    back = trimesh.load(path, force="mesh")
    assert back.volume == pytest.approx(120)
    np.testing.assert_allclose(back.bounds, mesh.bounds)
    assert [p.name for p in tmp_path.iterdir()] == [f"part{ext}"]


def test_export_errors(tmp_path):
    mesh = primitives_to_mesh(_rows([ID_LEG_CUBOID, 0, 0, 0, 4, 5, 6]))
    with pytest.raises(InputError, match=r"\.obj"):
        export_mesh(mesh, tmp_path / "part.xyz")
    (tmp_path / "file").write_text("not a folder")
    with pytest.raises(InputError, match="cannot create folder"):
        export_mesh(mesh, tmp_path / "file" / "part.obj")
