"""Textured PBR materials of the ``photo`` style: wood, fabric, metal, plastic.

Every texture is generated with numpy from the ``numpy.random.Generator`` passed in
(so a material is a pure function of its stream), and tiles seamlessly (periodic
noise from filtered white noise, sines of whole periods), because the UVs repeat it
over the shape:

* **wood**: growth rings (a sine of a noise-warped coordinate) over fibres
  stretched along the grain, two browns; not metallic, roughness 0.45-0.8;
* **fabric**: a fine weave (product of two sines) with low-frequency mottling, any
  hue; roughness 0.85-1;
* **metal**: brushed (noise stretched along one direction), low contrast; steel,
  black or brass, metallic 0.7-1, roughness 0.15-0.45;
* **plastic**: near-uniform colour with fine speckle; roughness 0.3-0.6.

Each texture carries a base-colour map (sRGB, what pyrender's ``baseColorTexture``
takes) and a metallic-roughness map (glTF layout: G = roughness, B = metalness),
roughness varying with the pattern.  UVs (:func:`box_uvs`) are a per-face box
projection: each triangle is projected along the world axis its normal is closest
to, so vertical faces run the texture's v along a0 (wood grain runs up legs and
backs).
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from img2prog.core.errors import Img2ProgError

__all__ = ["TexturedMaterial", "TEXTURED_FAMILIES", "sample_textured_materials", "make_texture", "box_uvs",
           "TEXTURE_SIZE"]

TEXTURED_FAMILIES: tuple[str, ...] = ("wood", "fabric", "metal", "plastic")
_WEIGHTS = np.array([0.4, 0.25, 0.2, 0.15])
TEXTURE_SIZE = 128
"""Side of every generated texture (pixels); the UVs repeat it ``tiles`` times per grid side."""


@dataclass(frozen=True)
class TexturedMaterial:
    """A PBR material with a base-colour texture (sRGB uint8) and a metallic-roughness
    texture; ``color`` is the texture's mean sRGB colour, ``metallic`` / ``roughness``
    the maps' means; ``tiles``: texture repeats per world unit (grid side)."""

    family: str
    color: tuple[float, float, float]
    metallic: float
    roughness: float
    pattern: dict
    tiles: float
    texture: np.ndarray = field(repr=False, compare=False)
    metal_rough: np.ndarray = field(repr=False, compare=False)

    def to_dict(self) -> dict:
        return {"family": self.family, "color_srgb": [float(c) for c in self.color],
                "metallic": float(self.metallic), "roughness": float(self.roughness),
                "texture": dict(self.pattern, tiles=float(self.tiles), size=int(self.texture.shape[0]))}


# ------------------------------------------------------------------ periodic noise
def _periodic_noise(rng: np.random.Generator, n: int, *, beta: float, stretch: float = 1.0) -> np.ndarray:
    """(n, n) noise in [0, 1] with a 1/f^beta spectrum, periodic on both axes;
    ``stretch`` > 1 elongates it along axis 0 (v)."""
    white = rng.standard_normal((n, n))
    fv = np.fft.fftfreq(n)[:, None] * stretch
    fu = np.fft.fftfreq(n)[None, :]
    f = np.sqrt(fu ** 2 + fv ** 2)
    f[0, 0] = 1.0
    spec = np.fft.fft2(white) / f ** beta
    spec[0, 0] = 0.0
    out = np.fft.ifft2(spec).real
    return (out - out.min()) / max(float(out.max() - out.min()), 1e-9)


def _hsv(h: float, s: float, v: float) -> np.ndarray:
    from img2prog.render.scene import _hsv_to_rgb

    return np.clip(_hsv_to_rgb(h, s, v), 0.0, 1.0)


def make_texture(rng: np.random.Generator, family: str, n: int = TEXTURE_SIZE):
    """``(base colour (n, n, 3) float sRGB in [0, 1], roughness (n, n), metallic (n, n),
    pattern info)`` of one material of ``family``.  Draws a fixed number of values for
    a given family and ``n``."""
    u = rng.uniform(size=8)
    grid = np.arange(n) / n
    vv, uu = np.meshgrid(grid, grid, indexing="ij")  # axis 0 = v, axis 1 = u
    if family == "wood":
        light = _hsv(18 + 22 * u[0], 0.35 + 0.35 * u[1], 0.4 + 0.45 * u[2])
        dark = light * (0.45 + 0.25 * u[3])
        rings = int(3 + 9 * u[4])
        warp = _periodic_noise(rng, n, beta=2.2, stretch=4.0)
        fibre = _periodic_noise(rng, n, beta=1.2, stretch=12.0)
        t = 0.5 + 0.5 * np.sin(2 * np.pi * (rings * uu + (1.0 + 2.0 * u[5]) * warp))
        t = np.clip(0.65 * t ** (1.0 + 2.0 * u[6]) + 0.35 * fibre, 0, 1)
        color = light + (dark - light) * t[..., None]
        rough = 0.45 + 0.25 * u[7] + 0.1 * t
        metal = np.zeros((n, n))
        info = {"kind": "grain", "rings": rings}
    elif family == "fabric":
        base = _hsv(360 * u[0], 0.15 + 0.55 * u[1], 0.25 + 0.6 * u[2])
        threads = int(12 + 28 * u[3])
        weave = 0.5 + 0.5 * np.sin(2 * np.pi * threads * uu) * np.sin(2 * np.pi * threads * vv)
        mottle = _periodic_noise(rng, n, beta=2.0)
        fine = _periodic_noise(rng, n, beta=0.5)
        shade = 0.75 + 0.15 * weave + 0.1 * fine - 0.15 * u[4] * (mottle - 0.5)
        color = base * shade[..., None]
        rough = 0.88 + 0.1 * u[5] + 0.02 * weave
        metal = np.zeros((n, n))
        info = {"kind": "weave", "threads": threads}
    elif family == "metal":
        kind = int(u[0] * 3)
        if kind == 0:
            base = _hsv(210, 0.05 * u[1], 0.55 + 0.35 * u[2])
        elif kind == 1:
            base = _hsv(0, 0.0, 0.08 + 0.15 * u[2])
        else:
            base = _hsv(32 + 16 * u[1], 0.45 + 0.2 * u[2], 0.55 + 0.3 * u[2])
        brushed = _periodic_noise(rng, n, beta=1.0, stretch=30.0)
        color = base * (0.9 + 0.15 * brushed)[..., None]
        rough = 0.15 + 0.25 * u[3] + 0.1 * brushed
        metal = np.full((n, n), 0.7 + 0.3 * u[4])
        info = {"kind": "brushed", "finish": ("steel", "black", "brass")[kind]}
    elif family == "plastic":
        if u[1] < 0.25:
            base = _hsv(0, 0.0, 0.75 + 0.2 * u[2])
        else:
            base = _hsv(360 * u[0], 0.4 + 0.5 * u[1], 0.5 + 0.45 * u[2])
        speckle = _periodic_noise(rng, n, beta=0.3)
        color = base * (0.96 + 0.08 * speckle)[..., None]
        rough = 0.3 + 0.3 * u[3] + 0.05 * speckle
        metal = np.zeros((n, n))
        info = {"kind": "speckle"}
    else:
        raise Img2ProgError(f"unknown material family {family!r}: expected one of {', '.join(TEXTURED_FAMILIES)}")
    return np.clip(color, 0, 1), np.clip(rough, 0, 1), np.clip(metal, 0, 1), info


def _material(rng: np.random.Generator, family: str) -> TexturedMaterial:
    color, rough, metal, info = make_texture(rng, family)
    tiles = float(rng.uniform(1.5, 3.5))
    tex = np.rint(color * 255).astype(np.uint8)
    mr = np.zeros(tex.shape, np.uint8)
    mr[..., 1] = np.rint(rough * 255).astype(np.uint8)
    mr[..., 2] = np.rint(metal * 255).astype(np.uint8)
    return TexturedMaterial(family, tuple(float(c) for c in color.reshape(-1, 3).mean(axis=0)),
                            float(metal.mean()), float(rough.mean()), info, tiles, tex, mr)


def sample_textured_materials(rng: np.random.Generator, semantics: list[str]) -> tuple[str, dict[str, TexturedMaterial]]:
    """Textured materials for the semantic parts of one shape: ``(mode, {semantic: material})``,
    mode ``"shape"`` (one material for all parts, probability 0.35) or ``"part"``."""
    def pick() -> str:
        return TEXTURED_FAMILIES[int(rng.choice(len(TEXTURED_FAMILIES), p=_WEIGHTS))]

    mode = "shape" if rng.uniform() < 0.35 else "part"
    base = _material(rng, pick())
    out: dict[str, TexturedMaterial] = {}
    for name in sorted(set(semantics)):
        out[name] = base if mode == "shape" else _material(rng, pick())
    return mode, out


# ------------------------------------------------------------------ UVs
_UV_AXES = np.array([[1, 2], [2, 0], [1, 0]])
"""Per dominant normal axis, the two world axes (u, v) a face is projected on: a face
facing a0 (up) maps (a1, a2); a face facing a1 maps (a2, a0); facing a2, (a1, a0)."""


def box_uvs(triangles: Any, tiles: float = 1.0) -> np.ndarray:
    """(F, 3, 2) texture coordinates of triangles (F, 3, 3) (world): per face, the
    vertices projected along the world axis its normal is closest to, x ``tiles``."""
    tri = np.asarray(triangles, np.float64)
    n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    axis = np.argmax(np.abs(n), axis=1)
    pick = _UV_AXES[axis]  # (F, 2)
    uv = np.take_along_axis(tri, np.broadcast_to(pick[:, None, :], (len(tri), 3, 2)), axis=2)
    return (uv * tiles).astype(np.float32)
