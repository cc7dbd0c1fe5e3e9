"""Cameras of the rendered sets: sampling, intrinsics, extrinsics, unprojection.

Frames (all right-handed):

* **Voxel frame**: continuous grid coordinates ``(a0, a1, a2)`` of the 32^3 program
  grid, a0 up; voxel ``i`` spans ``[i, i + 1)``.  This is the frame of
  :func:`img2prog.executor.mesh.primitives_to_mesh`.
* **World frame** (what the renderer sees): the voxel frame centred and scaled,
  ``p_world = (p_voxel - 16) / 32``.  Axes stay ``(a0, a1, a2)`` with **a0 up**; the
  grid spans ``[-0.5, 0.5]^3``; one unit is the grid's side.
* **OpenCV camera frame**: x right, y down, z forward (into the picture).  The
  stored ``extrinsics`` map world to this frame: ``x_cam = R @ x_world + t``.
* **OpenGL camera frame** (pyrender's): x right, y up, z toward the viewer (the
  camera looks down -z).  ``pose_gl`` is the camera-to-world 4x4 of this frame;
  :func:`opengl_to_opencv` / :func:`opencv_to_opengl` convert.  Stored normal
  maps use this frame (a surface facing the camera has n_z > 0).

Pixels: ``u`` = column, ``v`` = row, row 0 at the top; ``K`` follows the OpenCV
convention that pixel ``(u, v)``'s centre has coordinates ``(u, v)``, so for a
W x H picture ``cx = (W - 1) / 2``, ``cy = (H - 1) / 2`` and
``fx = fy = (W / 2) / tan(fov_x / 2)``.

Camera placement: looking at ``target`` from ``distance`` along the unit vector
``(sin el, cos el cos az, cos el sin az)`` (world axes a0, a1, a2), up = +a0.  At
azimuth 0, elevation 0 the camera sits on the +a1 side looking toward -a1, its
right is +a2; azimuth turns it right-handedly about a0 (from +a1 toward +a2);
elevation raises it.  ``roll`` then turns the camera about its optical axis:
``pose_gl = look_at(...) @ Rz(roll)`` (positive: the camera turns counter-clockwise
as seen from behind it, so the picture's content turns clockwise).  Every stored
matrix (``pose_gl``, ``extrinsics_cv``, ``view_rotation``) includes the roll.
"""
from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property, lru_cache
from typing import Any

import numpy as np

from img2prog.core import constants as C
from img2prog.core.check import check_shape
from img2prog.core.errors import Img2ProgError, ShapeError

__all__ = [
    "Camera", "sample_camera", "intrinsics", "look_at", "opengl_to_opencv", "opencv_to_opengl",
    "voxel_to_world", "world_to_voxel", "unproject", "project", "view_rotation", "rotate_voxels",
    "CV_FROM_GL", "sample_photo_camera", "fov_from_focal", "focal_from_fov",
]

CV_FROM_GL = np.diag([1.0, -1.0, -1.0, 1.0])
"""Flips the y and z axes: OpenGL camera frame <-> OpenCV camera frame (its own inverse)."""


def voxel_to_world(points: Any, grid_size: int = C.GRID_SIZE) -> np.ndarray:
    """Continuous voxel coordinates (``[0, N]`` per axis) -> world coordinates."""
    return (np.asarray(points, np.float64) - grid_size / 2) / grid_size


def world_to_voxel(points: Any, grid_size: int = C.GRID_SIZE) -> np.ndarray:
    """World coordinates -> continuous voxel coordinates (``floor`` gives the voxel index)."""
    return np.asarray(points, np.float64) * grid_size + grid_size / 2


def intrinsics(fov_deg: float, width: int, height: int | None = None) -> np.ndarray:
    """The 3x3 OpenCV intrinsics of a pinhole camera with horizontal FOV ``fov_deg``
    and square pixels (pixel centres at integer coordinates)."""
    height = width if height is None else height
    if not 0 < fov_deg < 180:
        raise Img2ProgError(f"fov_deg: expected a field of view in (0, 180) degrees, got {fov_deg!r}")
    f = (width / 2.0) / np.tan(np.radians(fov_deg) / 2.0)
    return np.array([[f, 0.0, (width - 1) / 2.0], [0.0, f, (height - 1) / 2.0], [0.0, 0.0, 1.0]])


def look_at(eye: Any, target: Any, up: Any = (1.0, 0.0, 0.0)) -> np.ndarray:
    """Camera-to-world 4x4 pose in the OpenGL convention (camera looks down its -z)."""
    eye, target, up = (np.asarray(v, np.float64) for v in (eye, target, up))
    z = eye - target
    n = np.linalg.norm(z)
    if n < 1e-12:
        raise Img2ProgError("look_at: eye and target coincide")
    z = z / n
    x = np.cross(up, z)
    if np.linalg.norm(x) < 1e-9:
        raise Img2ProgError("look_at: the view direction is parallel to up (elevation 90 degrees)")
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    pose = np.eye(4)
    pose[:3, 0], pose[:3, 1], pose[:3, 2], pose[:3, 3] = x, y, z, eye
    return pose


def opengl_to_opencv(pose_gl: Any) -> np.ndarray:
    """Camera-to-world pose (OpenGL axes) -> world-to-camera extrinsics (OpenCV axes)."""
    pose = np.asarray(pose_gl, np.float64)
    check_shape(pose, ["4", "4"], name="pose_gl")
    return CV_FROM_GL @ np.linalg.inv(pose)


def opencv_to_opengl(extrinsics: Any) -> np.ndarray:
    """World-to-camera extrinsics (OpenCV axes) -> camera-to-world pose (OpenGL axes)."""
    ext = np.asarray(extrinsics, np.float64)
    check_shape(ext, ["4", "4"], name="extrinsics")
    return np.linalg.inv(CV_FROM_GL @ ext)


@dataclass(frozen=True)
class Camera:
    """One view: where the camera is and what it sees (see the module doc for frames).

    Attributes:
        azimuth: degrees, about the up axis a0 (0 = on the +a1 side).
        elevation: degrees above the horizontal plane.
        distance: from ``target``, in world units (grid side = 1).
        target: (3,) world point the camera looks at.
        fov: horizontal field of view, degrees.
        width, height: picture size in pixels.
        roll: degrees about the optical axis (module doc); 0 = the horizon level.
    """

    azimuth: float
    elevation: float
    distance: float
    target: tuple[float, float, float] = (0.0, 0.0, 0.0)
    fov: float = C.RENDER_FOV_DEG
    width: int = C.RENDER_SIZE
    height: int = C.RENDER_SIZE
    roll: float = 0.0

    def direction(self) -> np.ndarray:
        """Unit vector from the target toward the camera (world axes)."""
        az, el = np.radians(self.azimuth), np.radians(self.elevation)
        return np.array([np.sin(el), np.cos(el) * np.cos(az), np.cos(el) * np.sin(az)])

    def eye(self) -> np.ndarray:
        return np.asarray(self.target, np.float64) + self.distance * self.direction()

    @cached_property
    def _pose(self) -> np.ndarray:
        pose = look_at(self.eye(), self.target)
        if self.roll:
            c, s = np.cos(np.radians(self.roll)), np.sin(np.radians(self.roll))
            pose[:3, :2] = pose[:3, :2] @ np.array([[c, -s], [s, c]])
        return pose

    def pose_gl(self) -> np.ndarray:
        """Camera-to-world 4x4, OpenGL axes (what pyrender takes)."""
        return self._pose.copy()

    def extrinsics(self) -> np.ndarray:
        """World-to-camera 4x4, OpenCV axes: ``x_cam = E[:3, :3] @ x_world + E[:3, 3]``."""
        return opengl_to_opencv(self.pose_gl())

    def K(self) -> np.ndarray:  # noqa: N802 - the usual name
        """3x3 OpenCV intrinsics."""
        return intrinsics(self.fov, self.width, self.height)

    def yfov(self) -> float:
        """Vertical field of view in radians (pyrender's ``PerspectiveCamera.yfov``)."""
        return 2.0 * np.arctan((self.height / 2.0) / self.K()[0, 0])

    def to_dict(self) -> dict:
        """Everything a reader needs, as plain JSON-able lists (``roll_deg`` only when
        the camera is rolled)."""
        d = {
            "azimuth_deg": float(self.azimuth), "elevation_deg": float(self.elevation),
            "distance": float(self.distance), "target": [float(v) for v in self.target],
            "fov_deg": float(self.fov), "width": int(self.width), "height": int(self.height),
            "K": self.K().tolist(), "extrinsics_cv": self.extrinsics().tolist(),
            "pose_gl": self.pose_gl().tolist(), "view_rotation": view_rotation(self).tolist(),
        }
        if self.roll:
            d["roll_deg"] = float(self.roll)
        return d


def sample_camera(rng: np.random.Generator, *, size: int = C.RENDER_SIZE, diagonal: float = 1.0,
                  target: Any = (0.0, 0.0, 0.0), fov: float = C.RENDER_FOV_DEG,
                  elevation: tuple[float, float] = C.RENDER_ELEVATION_DEG,
                  distance_ratio: tuple[float, float] = C.RENDER_DISTANCE_RATIO,
                  target_jitter: float = C.RENDER_TARGET_JITTER) -> Camera:
    """A random view of a shape whose bounding box has ``diagonal`` (world units)
    and centre ``target``: azimuth uniform on the full circle, elevation uniform in
    ``elevation`` (degrees), distance ``diagonal`` x uniform(``distance_ratio``)
    (MarrNet renders unit-diagonal ShapeNet shapes from 2.2, so the shape fills
    about half the frame), look-at point jittered by ``target_jitter`` x diagonal
    (normal, per axis).  Draws exactly 6 numbers from ``rng``.
    """
    az = float(rng.uniform(0.0, 360.0))
    el = float(rng.uniform(*elevation))
    dist = float(diagonal * rng.uniform(*distance_ratio))
    jitter = rng.normal(0.0, target_jitter * diagonal, size=3)
    tgt = tuple(float(v) for v in np.asarray(target, np.float64) + jitter)
    return Camera(az, el, dist, tgt, float(fov), int(size), int(size))


def fov_from_focal(focal_mm: float) -> float:
    """Field of view (degrees) across the picture side of a 35 mm-equivalent focal length."""
    from img2prog.render.styles import FILM_WIDTH_MM

    return float(np.degrees(2.0 * np.arctan(FILM_WIDTH_MM / 2.0 / focal_mm)))


def focal_from_fov(fov_deg: float) -> float:
    """The 35 mm-equivalent focal length (mm) of a field of view across the picture side."""
    from img2prog.render.styles import FILM_WIDTH_MM

    return float(FILM_WIDTH_MM / 2.0 / np.tan(np.radians(fov_deg) / 2.0))


def sample_photo_camera(rng: np.random.Generator, style, *, size: int, diagonal: float = 1.0,
                        target: Any = (0.0, 0.0, 0.0),
                        target_jitter: float = C.RENDER_TARGET_JITTER) -> tuple[Camera, dict]:
    """A random view drawn like a photograph (a :class:`~img2prog.render.styles.RenderStyle`
    with ``focal_mm`` set): azimuth uniform, elevation uniform in ``style.elevation``,
    roll uniform in ``[-style.roll, style.roll]``, 35 mm-equivalent focal length uniform
    in ``style.focal_mm``, distance ``diagonal`` x uniform(``style.distance_ratio``) x
    ``tan(17 deg) / tan(fov / 2)``; with probability ``style.cut_share`` the view is
    moved in its image plane by ``style.cut_shift`` x the half frame (at the target's
    distance), in a random direction, so that the frame cuts the object.  Draws exactly
    11 numbers from ``rng``.

    Returns ``(camera, info)``, ``info = {"focal_mm", "cut"}`` (for the view's meta).
    """
    u = rng.uniform(size=8)
    jitter = rng.normal(0.0, target_jitter * diagonal, size=3)
    az = 360.0 * u[0]
    el = style.elevation[0] + (style.elevation[1] - style.elevation[0]) * u[1]
    roll = style.roll * (2.0 * u[2] - 1.0)
    focal = style.focal_mm[0] + (style.focal_mm[1] - style.focal_mm[0]) * u[3]
    fov = fov_from_focal(focal)
    ratio = style.distance_ratio[0] + (style.distance_ratio[1] - style.distance_ratio[0]) * u[4]
    dist = diagonal * ratio * np.tan(np.radians(C.RENDER_FOV_DEG) / 2) / np.tan(np.radians(fov) / 2)
    tgt = np.asarray(target, np.float64) + jitter
    cut = bool(u[5] < style.cut_share)
    cam = Camera(float(az), float(el), float(dist), tuple(float(v) for v in tgt), fov, int(size), int(size),
                 float(roll))
    if cut:  # eye and target move together: the same rotation, the object off the axis
        pose = cam.pose_gl()
        phi = 2.0 * np.pi * u[6]
        shift = (style.cut_shift[0] + (style.cut_shift[1] - style.cut_shift[0]) * u[7]) * dist * np.tan(
            np.radians(fov) / 2)
        tgt = tgt + shift * (np.cos(phi) * pose[:3, 0] + np.sin(phi) * pose[:3, 1])
        cam = Camera(cam.azimuth, cam.elevation, cam.distance, tuple(float(v) for v in tgt), cam.fov,
                     cam.width, cam.height, cam.roll)
    return cam, {"focal_mm": float(focal), "cut": cut}


def unproject(depth: Any, K: Any, extrinsics: Any, mask: Any | None = None) -> np.ndarray:  # noqa: N803
    """World points (M, 3) of the pixels with depth > 0 (or in ``mask``).

    ``depth`` is linear camera z (OpenCV z = distance along the optical axis),
    0 for background; pixel ``(u, v)`` (column, row) back-projects to
    ``z * K^-1 [u, v, 1]`` in the OpenCV camera frame, then
    ``R^T (x_cam - t)`` in the world frame.  Points come in row-major pixel order.
    """
    d = np.asarray(depth, np.float64)
    check_shape(d, ["H", "W"], name="depth")
    K = np.asarray(K, np.float64)  # noqa: N806
    E = np.asarray(extrinsics, np.float64)  # noqa: N806
    check_shape(K, ["3", "3"], name="K")
    check_shape(E, ["4", "4"], name="extrinsics")
    sel = d > 0 if mask is None else np.asarray(mask, bool) & (d > 0)
    v, u = np.nonzero(sel)
    z = d[v, u]
    pix = np.stack([u, v, np.ones_like(u)], axis=1).astype(np.float64)
    cam = (pix @ np.linalg.inv(K).T) * z[:, None]
    R, t = E[:3, :3], E[:3, 3]  # noqa: N806
    return (cam - t) @ R


def project(points: Any, K: Any, extrinsics: Any) -> tuple[np.ndarray, np.ndarray]:  # noqa: N803
    """World points (M, 3) -> pixel coordinates (M, 2) ``(u, v)`` and camera z (M,)."""
    p = np.asarray(points, np.float64).reshape(-1, 3)
    E = np.asarray(extrinsics, np.float64)  # noqa: N806
    cam = p @ E[:3, :3].T + E[:3, 3]
    uvw = cam @ np.asarray(K, np.float64).T
    return uvw[:, :2] / uvw[:, 2:3], cam[:, 2]


def view_rotation(camera: Camera) -> np.ndarray:
    """3x3 rotation from world axes (a0, a1, a2) to the **view frame** axes
    (b0, b1, b2) = (camera up, toward the camera, camera right), i.e. the OpenGL
    camera axes (y, z, x).  At azimuth 0, elevation 0 it is the identity."""
    pose = camera.pose_gl()
    x, y, z = pose[:3, 0], pose[:3, 1], pose[:3, 2]
    return np.stack([y, z, x])


@lru_cache(maxsize=4)
def _centred_cells(n: int) -> np.ndarray:
    """(n^3, 3) voxel centres relative to the grid centre, in C order."""
    axis = np.arange(n, dtype=np.float64) + 0.5 - n / 2.0
    cells = np.stack(np.meshgrid(axis, axis, axis, indexing="ij"), axis=-1).reshape(-1, 3)
    cells.setflags(write=False)
    return cells


def rotate_voxels(voxels: Any, rotation: Any) -> np.ndarray:
    """Resample a cubic grid under a rotation about the grid centre (nearest voxel).

    ``out[b] = voxels[round_to_voxel(c + rotation^T (b + 0.5 - c))]`` with ``c`` the
    grid centre: the grid's content turned by ``rotation`` (e.g. from
    :func:`view_rotation`, so that the result is seen in the view frame).  Voxels
    whose source lies outside the grid are off.  Rotating by ``R`` and then by
    ``R^T`` gives the input back up to resampling.
    """
    grid = np.asarray(voxels)
    check_shape(grid, ["N", "N", "N"], name="voxels")
    R = np.asarray(rotation, np.float64)  # noqa: N806
    check_shape(R, ["3", "3"], name="rotation")
    if not np.allclose(R @ R.T, np.eye(3), atol=1e-6):
        raise ShapeError("rotation: expected an orthonormal 3x3 matrix")
    n = grid.shape[0]
    src = np.floor(_centred_cells(n) @ R + n / 2.0).astype(np.int64)  # rows: c + R^T b
    ok = np.all((src >= 0) & (src < n), axis=1)
    out = np.zeros(n ** 3, dtype=grid.dtype)
    out[ok] = grid[src[ok, 0], src[ok, 1], src[ok, 2]]
    return out.reshape(grid.shape)
