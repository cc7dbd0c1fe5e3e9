"""Render styles: what a set's views look like, as one config per style, all here.

A style groups the choices of camera, materials, lights and backgrounds; a set names
one (``render-dataset --style NAME``).  :data:`STYLES` holds the variants:

* ``flat`` -- the original look (the default; its files never change): a fixed
  34-degree lens, elevation 0-40, no roll, plain PBR colours, directional lights,
  mixed backgrounds.
* ``photo`` -- closer to photographs of furniture (Pix3D's cameras): 35 mm-equivalent
  focal length 25-70 mm, elevation -5 to 45 degrees, roll +-10 degrees, the object cut
  by the frame in about 1 view in 10; textured wood, fabric, metal and plastic
  (:mod:`img2prog.render.materials`); an ambient term coloured by the background plus
  1-3 point lights; blurred crops of scikit-image photographs
  (:mod:`img2prog.render.backgrounds`); 256 px by default.

A new variant is one more :class:`RenderStyle` instance in :data:`STYLES`.
"""
from __future__ import annotations

from dataclasses import asdict, dataclass

from img2prog.core import constants as C
from img2prog.core.errors import Img2ProgError

__all__ = ["RenderStyle", "STYLES", "FLAT", "PHOTO", "get_style", "FILM_WIDTH_MM"]

FILM_WIDTH_MM = 36.0
"""Width of 35 mm film: a 35 mm-equivalent focal length ``f`` gives the picture side a
field of view of ``2 atan(18 / f)``."""


@dataclass(frozen=True, kw_only=True)
class RenderStyle:
    """One look of a rendered set (see the module doc).

    Attributes:
        name: what ``--style`` calls it.
        size: default picture side (``--size`` overrides it).
        focal_mm: range of the 35 mm-equivalent focal length (uniform), or None for a
            fixed ``C.RENDER_FOV_DEG`` field of view (flat).
        elevation: camera elevation range, degrees.
        roll: in-plane roll drawn uniform in ``[-roll, roll]`` degrees.
        distance_ratio: distance / bounding-box diagonal for a 34-degree lens; other
            lenses scale it by ``tan(17 deg) / tan(fov / 2)`` (the shape keeps its size
            in the frame, as a photographer steps back with a longer lens).
        cut_share: probability that a view is shifted so that the frame cuts the object.
        cut_shift: how far such a view's look-at point moves in the image plane, as a
            fraction of the half frame at the target's distance.
        materials: ``"plain"`` (uniform PBR colours) or ``"textured"``.
        lights: ``"directional"`` (key + fills) or ``"point"`` (ambient from the
            background + ``point_lights`` point lights).
        point_lights: range of the number of point lights.
        backgrounds: ``"mixed"`` (plain, gradient, photo, texture) or ``"photo"``
            (blurred crops of scikit-image photographs).
        background_blur: Gaussian sigma range of the background, pixels at 256 px.
        stream: appended to the random streams' keys (0: nothing, as flat), so that
            the same seed in two styles draws unrelated views.
    """

    name: str
    size: int = C.RENDER_SIZE
    focal_mm: tuple[float, float] | None = None
    elevation: tuple[float, float] = C.RENDER_ELEVATION_DEG
    roll: float = 0.0
    distance_ratio: tuple[float, float] = C.RENDER_DISTANCE_RATIO
    cut_share: float = 0.0
    cut_shift: tuple[float, float] = (0.4, 0.75)
    materials: str = "plain"
    lights: str = "directional"
    point_lights: tuple[int, int] = (1, 3)
    backgrounds: str = "mixed"
    background_blur: tuple[float, float] = (0.0, 0.0)
    stream: int = 0

    def to_dict(self) -> dict:
        return asdict(self)


FLAT = RenderStyle(name="flat")
PHOTO = RenderStyle(name="photo", size=256, focal_mm=(25.0, 70.0), elevation=(-5.0, 45.0), roll=10.0,
                    distance_ratio=(1.9, 2.7), cut_share=0.1, materials="textured", lights="point",
                    backgrounds="photo", background_blur=(0.6, 3.0), stream=1)

STYLES: dict[str, RenderStyle] = {s.name: s for s in (FLAT, PHOTO)}


def get_style(name: str | RenderStyle) -> RenderStyle:
    """The style called ``name`` (a :class:`RenderStyle` is returned as it is)."""
    if isinstance(name, RenderStyle):
        return name
    if name not in STYLES:
        raise Img2ProgError(f"unknown style {name!r}: expected one of {', '.join(STYLES)}")
    return STYLES[name]
