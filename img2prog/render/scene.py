"""What a rendered view looks like: materials, lights, backgrounds, and the renderer.

Randomness comes only from the ``numpy.random.Generator`` passed in, so a view is
a pure function of its stream (see :mod:`img2prog.render.dataset`).

* **Materials** (:func:`sample_materials`): per shape (one material for all parts)
  or per semantic part (Leg, Top, Back, ... each its own), drawn from wood-,
  metal-, fabric- and plastic-like families: a base colour (chosen in sRGB,
  stored linear as pyrender expects), a metallic and a roughness factor.
* **Lights** (:func:`sample_lights`): ambient (0.15-0.45, slightly tinted) plus
  one key and up to two fill directional lights, placed relative to the camera so
  that the visible side is lit; or (the ``photo`` style, :func:`sample_point_lights`)
  an ambient term coloured by the background plus 1-3 point lights.
* **Backgrounds** (:func:`sample_background`): plain colour, two-colour gradient,
  a random crop of a real photograph from ``skimage.data`` (astronaut, coffee,
  chelsea, rocket, ...; flipped, tinted), or a procedural texture (fractal noise,
  wood-like grain, stripes, checkers).  The object is composited over it with
  the renderer's anti-aliased coverage (4x MSAA).
* Textured materials (``photo`` style) live in :mod:`img2prog.render.materials`, its
  blurred photographic backgrounds in :mod:`img2prog.render.backgrounds`.
* **Degradations** (:func:`degrade`, optional): mild colour jitter, Gaussian blur,
  Gaussian noise (OpenCV / numpy).

:class:`ShapeRenderer` holds one pyrender ``OffscreenRenderer`` and one scene for
the life of a process; shapes are swapped by replacing one mesh node, lights by
replacing light nodes.  Each view is two passes: a lit pass (pyrender's PBR
shader; RGBA + depth) and a normal pass (a custom shader that writes the
camera-frame normal of every fragment; see
:class:`img2prog.render.platform.NormalShaderCache`).  Normals are exact per face
up to 8-bit read-back, and re-normalised (anti-aliased edge pixels blend with a
zero-vector background, which keeps their direction).
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from img2prog.core import constants as C
from img2prog.core.errors import Img2ProgError, ShapeError
from img2prog.render.camera import Camera, look_at, voxel_to_world

__all__ = [
    "MATERIAL_FAMILIES", "BACKGROUND_KINDS", "PHOTO_NAMES", "Material", "Light", "PointLight", "Lighting",
    "sample_materials", "sample_lights", "sample_point_lights", "sample_background", "composite", "degrade",
    "shape_parts", "ShapeRenderer", "encode_normals", "decode_normals", "encode_depth",
    "decode_depth",
]

MATERIAL_FAMILIES: tuple[str, ...] = ("wood", "metal", "fabric", "plastic")
_FAMILY_WEIGHTS = np.array([0.4, 0.2, 0.2, 0.2])
BACKGROUND_KINDS: tuple[str, ...] = ("plain", "gradient", "photo", "texture")
_BACKGROUND_WEIGHTS = np.array([0.15, 0.2, 0.4, 0.25])
PHOTO_NAMES: tuple[str, ...] = ("astronaut", "coffee", "chelsea", "rocket", "immunohistochemistry",
                                "hubble_deep_field", "stereo_motorcycle", "camera", "coins", "moon",
                                "brick", "grass", "gravel")
"""Real photographs (and photographed textures) shipped with scikit-image."""

_NORMAL_BG = 128  # encoded zero vector: background of stored normal maps


# ------------------------------------------------------------------ colours
def _hsv_to_rgb(h: float, s: float, v: float) -> np.ndarray:
    """h in degrees, s and v in [0, 1] -> sRGB in [0, 1]."""
    h = (h % 360.0) / 60.0
    c = v * s
    x = c * (1 - abs(h % 2 - 1))
    r, g, b = [(c, x, 0), (x, c, 0), (0, c, x), (0, x, c), (x, 0, c), (c, 0, x)][int(h) % 6]
    return np.array([r, g, b]) + (v - c)


def _srgb_to_linear(c: np.ndarray) -> np.ndarray:
    c = np.asarray(c, np.float64)
    return np.where(c <= 0.04045, c / 12.92, ((c + 0.055) / 1.055) ** 2.4)


@dataclass(frozen=True)
class Material:
    """A PBR material: ``color`` is sRGB in [0, 1] (converted to linear for pyrender)."""

    family: str
    color: tuple[float, float, float]
    metallic: float
    roughness: float

    def to_dict(self) -> dict:
        return {"family": self.family, "color_srgb": [float(c) for c in self.color],
                "metallic": float(self.metallic), "roughness": float(self.roughness)}


def _sample_material(rng: np.random.Generator, family: str) -> Material:
    u = rng.uniform(size=4)  # always four draws, whatever the family
    if family == "wood":
        rgb = _hsv_to_rgb(18 + 22 * u[0], 0.35 + 0.4 * u[1], 0.22 + 0.58 * u[2])
        metallic, rough = 0.0, 0.45 + 0.35 * u[3]
    elif family == "metal":
        kind = int(u[0] * 3)
        if kind == 0:  # steel / aluminium
            rgb = _hsv_to_rgb(210, 0.05 * u[1], 0.5 + 0.4 * u[2])
        elif kind == 1:  # black powder coat
            rgb = _hsv_to_rgb(0, 0.0, 0.08 + 0.15 * u[2])
        else:  # brass / bronze
            rgb = _hsv_to_rgb(32 + 16 * u[1], 0.45 + 0.2 * u[2], 0.55 + 0.3 * u[2])
        metallic, rough = 0.5 + 0.4 * u[3], 0.2 + 0.25 * u[1]
    elif family == "fabric":
        rgb = _hsv_to_rgb(360 * u[0], 0.15 + 0.55 * u[1], 0.2 + 0.65 * u[2])
        metallic, rough = 0.0, 0.85 + 0.15 * u[3]
    elif family == "plastic":
        if u[1] < 0.25:  # white / light grey
            rgb = _hsv_to_rgb(0, 0.0, 0.75 + 0.2 * u[2])
        else:
            rgb = _hsv_to_rgb(360 * u[0], 0.4 + 0.5 * u[1], 0.5 + 0.45 * u[2])
        metallic, rough = 0.0, 0.3 + 0.3 * u[3]
    else:
        raise Img2ProgError(f"unknown material family {family!r}: expected one of "
                            f"{', '.join(MATERIAL_FAMILIES)}")
    return Material(family, tuple(float(c) for c in np.clip(rgb, 0, 1)), float(metallic), float(rough))


def sample_materials(rng: np.random.Generator, semantics: list[str]) -> tuple[str, dict[str, Material]]:
    """Materials for the semantic parts ``semantics`` of one shape.

    Returns ``(mode, {semantic: Material})`` where mode is ``"shape"`` (one material
    for every part, probability 0.35) or ``"part"`` (each semantic part its own).
    """
    mode = "shape" if rng.uniform() < 0.35 else "part"
    first = MATERIAL_FAMILIES[int(rng.choice(len(MATERIAL_FAMILIES), p=_FAMILY_WEIGHTS))]
    base = _sample_material(rng, first)
    out: dict[str, Material] = {}
    for name in sorted(set(semantics)):
        if mode == "shape":
            out[name] = base
            continue
        fam = MATERIAL_FAMILIES[int(rng.choice(len(MATERIAL_FAMILIES), p=_FAMILY_WEIGHTS))]
        out[name] = _sample_material(rng, fam)
    return mode, out


# ------------------------------------------------------------------ lights
@dataclass(frozen=True)
class Light:
    """A directional light shining along ``direction`` (world, unit), linear RGB colour."""

    direction: tuple[float, float, float]
    color: tuple[float, float, float]
    intensity: float

    def to_dict(self) -> dict:
        return {"direction": list(self.direction), "color": list(self.color),
                "intensity": float(self.intensity)}


@dataclass(frozen=True)
class PointLight:
    """A point light at ``position`` (world), linear RGB colour; irradiance falls as
    ``intensity / distance^2`` (pyrender's)."""

    position: tuple[float, float, float]
    color: tuple[float, float, float]
    intensity: float

    def to_dict(self) -> dict:
        return {"position": list(self.position), "color": list(self.color), "intensity": float(self.intensity)}


@dataclass(frozen=True)
class Lighting:
    ambient: tuple[float, float, float]
    lights: tuple[Light, ...] = field(default_factory=tuple)
    points: tuple[PointLight, ...] = field(default_factory=tuple)

    def to_dict(self) -> dict:
        d = {"ambient": list(self.ambient), "directional": [li.to_dict() for li in self.lights]}
        if self.points:
            d["point"] = [li.to_dict() for li in self.points]
        return d


def _tint(rng: np.random.Generator, amount: float) -> np.ndarray:
    t = rng.uniform(-amount, amount)  # > 0 warm, < 0 cool
    c = np.array([1.0 + t, 1.0, 1.0 - t])
    return c / c.max()


def sample_lights(rng: np.random.Generator, camera: Camera) -> Lighting:
    """Ambient + 1 to 3 directional lights around the camera (see the module doc)."""
    ambient = tuple(float(v) for v in rng.uniform(0.15, 0.45) * _tint(rng, 0.1))
    n = 1 + int(rng.choice(3, p=[0.4, 0.4, 0.2]))
    lights = []
    for k in range(n):
        # Where the light comes from: azimuth near the camera's, above the horizon.
        spread = 70.0 if k == 0 else 150.0
        az = np.radians(camera.azimuth + rng.uniform(-spread, spread))
        el = np.radians(rng.uniform(20.0, 75.0) if k == 0 else rng.uniform(0.0, 80.0))
        toward_light = np.array([np.sin(el), np.cos(el) * np.cos(az), np.cos(el) * np.sin(az)])
        intensity = rng.uniform(2.5, 4.5) if k == 0 else rng.uniform(0.5, 1.8)
        lights.append(Light(tuple(float(v) for v in -toward_light),
                            tuple(float(v) for v in _tint(rng, 0.15)), float(intensity)))
    return Lighting(ambient, tuple(lights))


def sample_point_lights(rng: np.random.Generator, camera: Camera, background: np.ndarray, *,
                        centre: Any, diagonal: float, count: tuple[int, int] = (1, 3)) -> Lighting:
    """The ``photo`` style's lights: an ambient term (0.15-0.45) leaning toward the
    background's mean colour (the room the object stands in), plus ``count`` point
    lights around the object (the first, the key, within 70 degrees of the camera's
    azimuth and 15-75 degrees up; the others anywhere within 150 degrees, -10 to 80 up),
    1.2-3 diagonals from its centre, with the irradiance at the centre of a directional
    key (2.5-4.5) or fill (0.5-1.8) light.  Draws a fixed number of values per light."""
    env = _srgb_to_linear(np.asarray(background, np.float64).reshape(-1, 3).mean(axis=0) / 255.0)
    env = 0.6 + 0.4 * env / max(float(env.max()), 1e-6)
    ambient = tuple(float(v) for v in rng.uniform(0.15, 0.45) * env * _tint(rng, 0.05))
    n = int(rng.integers(count[0], count[1] + 1))
    centre = np.asarray(centre, np.float64)
    points = []
    for k in range(n):
        u = rng.uniform(size=4)
        spread = 70.0 if k == 0 else 150.0
        az = np.radians(camera.azimuth + spread * (2 * u[0] - 1))
        el = np.radians(15.0 + 60.0 * u[1] if k == 0 else -10.0 + 90.0 * u[1])
        d = diagonal * (1.2 + 1.8 * u[2])
        pos = centre + d * np.array([np.sin(el), np.cos(el) * np.cos(az), np.cos(el) * np.sin(az)])
        irradiance = 2.5 + 2.0 * u[3] if k == 0 else 0.5 + 1.3 * u[3]
        points.append(PointLight(tuple(float(v) for v in pos), tuple(float(v) for v in _tint(rng, 0.15)),
                                 float(irradiance * d * d)))
    return Lighting(ambient, (), tuple(points))


# ------------------------------------------------------------------ backgrounds
_PHOTOS: dict[str, np.ndarray] = {}


def _photo(name: str) -> np.ndarray | None:
    """A skimage.data photograph as (H, W, 3) uint8, cached; None when not available."""
    if name not in _PHOTOS:
        import warnings

        import skimage.data

        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                img = getattr(skimage.data, name)()
        except Exception:  # a build of scikit-image without the file, or one that must download it
            _PHOTOS[name] = None
            return None
        if isinstance(img, tuple):  # stereo pairs
            img = img[0]
        img = np.asarray(img)
        if img.dtype != np.uint8:
            img = (np.clip(img, 0, 1) * 255).astype(np.uint8) if img.dtype.kind == "f" else img.astype(np.uint8)
        if img.ndim == 2:
            img = np.repeat(img[..., None], 3, axis=2)
        _PHOTOS[name] = np.ascontiguousarray(img[..., :3])
    return _PHOTOS[name]


def _random_color(rng: np.random.Generator) -> np.ndarray:
    return _hsv_to_rgb(rng.uniform(0, 360), rng.uniform(0.0, 0.5), rng.uniform(0.2, 0.95)) * 255


def _fractal_noise(rng: np.random.Generator, size: int, octaves: int = 4) -> np.ndarray:
    import cv2

    out = np.zeros((size, size), np.float32)
    amp, total = 1.0, 0.0
    cells = int(rng.integers(2, 6))
    for _ in range(octaves):
        g = rng.uniform(size=(cells + 1, cells + 1)).astype(np.float32)
        out += amp * cv2.resize(g, (size, size), interpolation=cv2.INTER_CUBIC)
        total += amp
        amp *= 0.5
        cells *= 2
    out /= total
    return (out - out.min()) / max(float(out.max() - out.min()), 1e-6)


def _texture(rng: np.random.Generator, size: int) -> tuple[np.ndarray, str]:
    kind = ("noise", "grain", "stripes", "checker")[int(rng.integers(4))]
    yy, xx = np.mgrid[0:size, 0:size].astype(np.float32) / size
    theta = rng.uniform(0, np.pi)
    along = np.cos(theta) * xx + np.sin(theta) * yy
    noise = _fractal_noise(rng, size)
    if kind == "noise":
        t = noise
    elif kind == "grain":  # wood-like rings: a sine of a noisy coordinate
        freq, warp = rng.uniform(8, 25), rng.uniform(1.0, 3.0)
        t = 0.5 + 0.5 * np.sin(2 * np.pi * (freq * along + warp * noise))
    elif kind == "stripes":
        freq = rng.uniform(3, 12)
        t = (np.sin(2 * np.pi * freq * along) > rng.uniform(-0.5, 0.5)).astype(np.float32)
        t = 0.8 * t + 0.2 * noise
    else:
        n = rng.uniform(3, 10)
        across = -np.sin(theta) * xx + np.cos(theta) * yy
        t = ((np.floor(n * along) + np.floor(n * across)) % 2).astype(np.float32)
        t = 0.85 * t + 0.15 * noise
    c0, c1 = _random_color(rng), _random_color(rng)
    img = c0 + (c1 - c0) * t[..., None]
    return img, kind


def sample_background(rng: np.random.Generator, size: int, kinds=BACKGROUND_KINDS) -> tuple[np.ndarray, dict]:
    """A (size, size, 3) float32 RGB background in [0, 255] and a description of it."""
    import cv2

    kinds = tuple(kinds)
    weights = np.array([_BACKGROUND_WEIGHTS[BACKGROUND_KINDS.index(k)] for k in kinds])
    kind = kinds[int(rng.choice(len(kinds), p=weights / weights.sum()))]
    info: dict[str, Any] = {"kind": kind}
    if kind == "plain":
        img = np.broadcast_to(_random_color(rng), (size, size, 3))
    elif kind == "gradient":
        c0, c1 = _random_color(rng), _random_color(rng)
        theta = rng.uniform(0, 2 * np.pi)
        yy, xx = np.mgrid[0:size, 0:size].astype(np.float32) / max(size - 1, 1) - 0.5
        t = np.clip(0.5 + np.cos(theta) * xx + np.sin(theta) * yy, 0, 1)
        img = c0 + (c1 - c0) * t[..., None]
    elif kind == "photo":
        names = [n for n in PHOTO_NAMES if _photo(n) is not None]
        if not names:  # no photographs in this scikit-image: fall back to a texture
            img, tex = _texture(rng, size)
            info.update(kind="texture", texture=tex)
        else:
            name = names[int(rng.integers(len(names)))]
            photo = _photo(name)
            h, w = photo.shape[:2]
            side = int(min(h, w) * rng.uniform(0.3, 1.0))
            y0, x0 = int(rng.integers(0, h - side + 1)), int(rng.integers(0, w - side + 1))
            crop = photo[y0:y0 + side, x0:x0 + side]
            if rng.uniform() < 0.5:
                crop = crop[:, ::-1]
            img = cv2.resize(np.ascontiguousarray(crop), (size, size), interpolation=cv2.INTER_AREA)
            img = img.astype(np.float32) * rng.uniform(0.7, 1.15, size=3)
            info.update(photo=name, crop=[y0, x0, side])
    else:
        img, tex = _texture(rng, size)
        info["texture"] = tex
    return np.clip(np.asarray(img, np.float32), 0, 255), info


def composite(rgba: np.ndarray, background: np.ndarray) -> np.ndarray:
    """Premultiplied RGBA (uint8, the renderer's anti-aliased output) over a background."""
    fg = rgba[..., :3].astype(np.float32)
    alpha = rgba[..., 3:4].astype(np.float32) / 255.0
    return np.clip(np.rint(fg + background * (1.0 - alpha)), 0, 255).astype(np.uint8)


def degrade(rgb: np.ndarray, rng: np.random.Generator, *, strength: float = 1.0) -> np.ndarray:
    """Mild colour jitter (brightness, contrast, saturation), Gaussian blur (half the
    time, sigma <= 0.8 px) and Gaussian noise (half the time, sigma <= 3 levels), scaled by
    ``strength``.  Draws a fixed number of values from ``rng``.  uint8 in, uint8 out."""
    import cv2

    u = rng.uniform(size=7)
    img = rgb.astype(np.float32)
    bright = 1.0 + strength * 0.3 * (u[0] - 0.5)
    contrast = 1.0 + strength * 0.3 * (u[1] - 0.5)
    sat = 1.0 + strength * 0.4 * (u[2] - 0.5)
    mean = img.mean()
    img = (img - mean) * contrast + mean
    grey = img.mean(axis=2, keepdims=True)
    img = (grey + (img - grey) * sat) * bright
    if u[3] < 0.5:
        sigma = strength * 0.8 * u[4]
        if sigma > 0.05:
            img = cv2.GaussianBlur(img, (0, 0), sigma)
    noise = rng.normal(0.0, 1.0, size=img.shape).astype(np.float32)
    if u[5] < 0.5:
        img = img + noise * (strength * 3.0 * u[6])
    return np.clip(np.rint(img), 0, 255).astype(np.uint8)


# ------------------------------------------------------------------ encodings
def encode_depth(depth: np.ndarray, scale: float = C.RENDER_DEPTH_SCALE) -> np.ndarray:
    """Linear depth (world units, 0 = background) -> uint16 counts of ``scale``.  Every
    foreground pixel keeps a count >= 1, so ``png > 0`` is the mask."""
    d = np.asarray(depth, np.float64)
    counts = np.clip(np.rint(d / scale), 0, 65535).astype(np.uint16)
    counts[(d > 0) & (counts == 0)] = 1
    if np.any(d > 65535 * scale):
        raise ShapeError(f"depth: {d.max():.3f} does not fit a 16-bit PNG at scale {scale}")
    return counts


def decode_depth(png: np.ndarray, scale: float = C.RENDER_DEPTH_SCALE) -> np.ndarray:
    """uint16 depth PNG -> float32 linear depth in world units (0 = background)."""
    return np.asarray(png).astype(np.float32) * np.float32(scale)


def encode_normals(normals: np.ndarray, mask: np.ndarray) -> np.ndarray:
    """Unit normals (H, W, 3) -> uint8 ``round((n + 1) / 2 * 255)``; background (128, 128, 128)."""
    enc = np.clip(np.rint((np.asarray(normals, np.float32) + 1.0) * 127.5), 0, 255).astype(np.uint8)
    enc[~np.asarray(mask, bool)] = _NORMAL_BG
    return enc


def decode_normals(png: np.ndarray, mask: np.ndarray | None = None) -> np.ndarray:
    """uint8 normal PNG -> float32 (H, W, 3) unit vectors on the mask (re-normalised),
    zeros elsewhere."""
    n = np.asarray(png).astype(np.float32) / 127.5 - 1.0
    length = np.linalg.norm(n, axis=-1, keepdims=True)
    keep = length[..., 0] > 0.5 if mask is None else np.asarray(mask, bool)
    out = np.zeros_like(n)
    out[keep] = n[keep] / np.maximum(length[keep], 1e-6)
    return out


# ------------------------------------------------------------------ geometry
_GROW = 5e-5
"""World units (1/640 voxel) by which the k-th part (k = 0, 1, ...) is grown by (k + 1) times."""


def shape_parts(rows: Any) -> list[tuple[str, np.ndarray, np.ndarray]]:
    """Triangles of a program's unrolled rows, grouped by semantic part, in world
    coordinates: ``[(semantic, triangles (F, 3, 3) float32, face normals (F, 3) float32)]``.

    Parts that touch share coplanar faces, which would z-fight in the depth test
    (speckles of two colours).  So the k-th part is grown about its bounding-box
    centre by ``(k + 1) * 5e-5`` world units per side (1/640 voxel, about 100 x the
    depth buffer's resolution; at most a few hundredths of a pixel): at a shared face
    the later part wins, everywhere, and touching parts overlap instead of leaving
    cracks.  (A boolean union would merge coplanar faces across parts and lose which
    part a triangle belongs to.)

    Raises:
        ShapeError: the program draws nothing.
    """
    from img2prog.executor.mesh import primitives_to_mesh

    mesh = primitives_to_mesh(rows)
    if len(mesh.faces) == 0:
        raise ShapeError("the program draws nothing: no mesh to render")
    tri = voxel_to_world(np.asarray(mesh.vertices)[np.asarray(mesh.faces)])
    part_rows = np.asarray(mesh.metadata["part_rows"])
    for rank, row in enumerate(np.unique(part_rows)):
        sel = part_rows == row
        pts = tri[sel].reshape(-1, 3)
        lo, hi = pts.min(axis=0), pts.max(axis=0)
        centre, half = 0.5 * (lo + hi), np.maximum(0.5 * (hi - lo), 1e-9)
        tri[sel] = centre + (tri[sel] - centre) * (1.0 + (rank + 1) * _GROW / half)
    normals = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    length = np.linalg.norm(normals, axis=1)
    keep = length > 1e-12
    normals = normals[keep] / length[keep, None]
    tri = tri[keep]
    ids = np.asarray(mesh.metadata["part_ids"])[keep]
    names = np.array([C.DRAW_NAMES[int(i)][0] for i in ids])
    out = []
    for name in sorted(set(names.tolist())):
        sel = names == name
        out.append((name, tri[sel].astype(np.float32), normals[sel].astype(np.float32)))
    return out


def _bounds(parts) -> tuple[np.ndarray, np.ndarray]:
    pts = np.concatenate([t.reshape(-1, 3) for _, t, _ in parts])
    return pts.min(axis=0), pts.max(axis=0)


# ------------------------------------------------------------------ renderer
class ShapeRenderer:
    """One offscreen renderer and one scene, reused for every shape and view.

    Example (needs pyrender)::

        r = ShapeRenderer(128)
        r.set_shape(shape_parts(unroll(program)), materials)
        rgba, depth, normals = r.render(camera, lighting)
    """

    def __init__(self, size: int = C.RENDER_SIZE):
        from img2prog.render.platform import offscreen_renderer, pyrender_module

        self._pr = pyrender_module()
        self.size = int(size)
        self.renderer = offscreen_renderer(self.size, self.size)
        self._cache = self.renderer._renderer._program_cache
        self.scene = self._pr.Scene(bg_color=np.zeros(4), ambient_light=np.zeros(3))
        self._camera = self._pr.PerspectiveCamera(yfov=0.6, znear=0.05, zfar=10.0, aspectRatio=1.0)
        self._camera_node = self.scene.add(self._camera, pose=np.eye(4))
        self._mesh_node = None
        self._light_nodes: list = []
        self._point_nodes: list = []
        self.bounds: tuple[np.ndarray, np.ndarray] | None = None

    def resize(self, size: int) -> None:
        if int(size) != self.size:
            self.size = int(size)
            self.renderer.viewport_width = self.size
            self.renderer.viewport_height = self.size

    def set_shape(self, parts, materials: dict | None = None) -> None:
        """Replace the shape: ``parts`` from :func:`shape_parts` (normals per face (F, 3),
        or per vertex (F, 3, 3) for smooth shading), one material per semantic name
        (grey plastic-like when missing; a
        :class:`~img2prog.render.materials.TexturedMaterial` gets box UVs)."""
        pr = self._pr
        if self._mesh_node is not None:
            self.scene.remove_node(self._mesh_node)
            self._mesh_node = None
        prims = []
        for name, tri, normals in parts:
            m = (materials or {}).get(name) or Material("plastic", (0.7, 0.7, 0.7), 0.0, 0.5)
            vertex_normals = normals.reshape(-1, 3) if normals.ndim == 3 else np.repeat(normals, 3, axis=0)
            if getattr(m, "texture", None) is not None:
                from img2prog.render.materials import box_uvs

                mat = pr.MetallicRoughnessMaterial(
                    baseColorFactor=np.ones(4), metallicFactor=1.0, roughnessFactor=1.0,
                    baseColorTexture=pr.Texture(source=m.texture, source_channels="RGB"),
                    metallicRoughnessTexture=pr.Texture(source=m.metal_rough, source_channels="RGB"))
                prims.append(pr.Primitive(positions=tri.reshape(-1, 3), normals=vertex_normals,
                                          texcoord_0=box_uvs(tri, m.tiles).reshape(-1, 2), material=mat, mode=4))
                continue
            mat = pr.MetallicRoughnessMaterial(
                baseColorFactor=np.append(_srgb_to_linear(m.color), 1.0),
                metallicFactor=m.metallic, roughnessFactor=m.roughness)
            prims.append(pr.Primitive(positions=tri.reshape(-1, 3), normals=vertex_normals,
                                      material=mat, mode=4))
        self._mesh_node = self.scene.add(pr.Mesh(primitives=prims))
        self.bounds = _bounds(parts)

    def _set_lights(self, lighting: Lighting) -> None:
        """Reuse the light nodes (add or remove only when the count changes)."""
        while len(self._light_nodes) > len(lighting.lights):
            self.scene.remove_node(self._light_nodes.pop())
        while len(self._light_nodes) < len(lighting.lights):
            self._light_nodes.append(self.scene.add(self._pr.DirectionalLight(), pose=np.eye(4)))
        self.scene.ambient_light = np.asarray(lighting.ambient, np.float64)
        for node, li in zip(self._light_nodes, lighting.lights):
            d = np.asarray(li.direction, np.float64)
            pose = look_at(-d, np.zeros(3), up=(0.0, 1.0, 0.0) if abs(d[0]) > 0.99 else (1.0, 0.0, 0.0))
            node.light.color = np.asarray(li.color, np.float64)
            node.light.intensity = float(li.intensity)
            self.scene.set_pose(node, pose)
        while len(self._point_nodes) > len(lighting.points):
            self.scene.remove_node(self._point_nodes.pop())
        while len(self._point_nodes) < len(lighting.points):
            self._point_nodes.append(self.scene.add(self._pr.PointLight(), pose=np.eye(4)))
        for node, li in zip(self._point_nodes, lighting.points):
            pose = np.eye(4)
            pose[:3, 3] = li.position
            node.light.color = np.asarray(li.color, np.float64)
            node.light.intensity = float(li.intensity)
            self.scene.set_pose(node, pose)

    def render(self, camera: Camera, lighting: Lighting | None = None):
        """Render one view of the current shape.

        Returns:
            rgba: (H, W, 4) uint8, premultiplied by the anti-aliased coverage
                (background transparent black);
            depth: (H, W) float32 linear camera z in world units, 0 for background;
            normals: (H, W, 3) float32 unit normals in the OpenGL camera frame on
                ``depth > 0``, zeros elsewhere.
        """
        if self._mesh_node is None:
            raise Img2ProgError("ShapeRenderer.render: no shape set (call set_shape first)")
        if camera.width != camera.height:
            raise ShapeError("ShapeRenderer renders square pictures only")
        self.resize(camera.width)
        pr = self._pr
        self._set_lights(lighting or Lighting((0.3, 0.3, 0.3), (Light((0.0, -1.0, 0.0), (1, 1, 1), 3.0),)))
        # Near/far planes around the grid's bounding sphere (radius sqrt(3)/2 about the origin).
        eye = camera.eye()
        reach = float(np.linalg.norm(eye)) if self.bounds is None else float(
            np.linalg.norm(eye - 0.5 * (self.bounds[0] + self.bounds[1])))
        radius = 0.9 if self.bounds is None else 0.5 * float(np.linalg.norm(self.bounds[1] - self.bounds[0])) + 0.02
        self._camera.yfov = camera.yfov()
        self._camera.znear = max(0.01, reach - radius)
        self._camera.zfar = reach + radius
        self.scene.set_pose(self._camera_node, camera.pose_gl())

        self._cache.normals = False
        self.scene.bg_color = np.zeros(4)
        rgba, depth = self.renderer.render(self.scene, flags=pr.RenderFlags.RGBA)
        self._cache.normals = True
        self.scene.bg_color = np.array([0.5, 0.5, 0.5, 1.0])  # encoded zero vector
        try:
            enc, _ = self.renderer.render(self.scene, flags=pr.RenderFlags.FLAT)
        finally:
            self._cache.normals = False
        mask = depth > 0
        normals = decode_normals(enc, mask)
        return np.ascontiguousarray(rgba), np.ascontiguousarray(depth, dtype=np.float32), normals

    def close(self) -> None:
        try:
            self.renderer.delete()
        except Exception:  # already gone with its context
            pass
