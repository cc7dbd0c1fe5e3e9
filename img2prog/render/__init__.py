"""Rendered training sets for the image stage: pyrender offscreen pictures of template programs.

Modules (none imports pyrender at import time; :mod:`img2prog.render.platform`
does, on first use, after choosing the OpenGL platform):

* :mod:`~img2prog.render.platform` -- EGL/OSMesa choice, numpy-2 alias, the normal shader,
  :class:`RenderUnavailableError`;
* :mod:`~img2prog.render.camera` -- frames, camera sampling, K, extrinsics, unprojection,
  view-frame voxels;
* :mod:`~img2prog.render.scene` -- materials, lights, backgrounds, :class:`ShapeRenderer`;
* :mod:`~img2prog.render.styles` -- the named looks of a set (``flat``, ``photo``);
* :mod:`~img2prog.render.materials` / :mod:`~img2prog.render.backgrounds` -- the ``photo``
  style's textured materials (box UVs) and blurred photograph backgrounds;
* :mod:`~img2prog.render.pix3d` -- Pix3D train-half models as rendered shapes (Pix3D:
  Sun et al., CVPR 2018, CC BY 4.0);
* :mod:`~img2prog.render.dataset` -- the sharded, resumable set writer, one-program
  renders, contact sheets.

See ``docs/rendering.md`` for the on-disk format and conventions.
"""
from __future__ import annotations

import importlib

_EXPORTS = {
    "RenderUnavailableError": "platform",
    "Camera": "camera", "sample_camera": "camera", "unproject": "camera", "project": "camera",
    "intrinsics": "camera", "opengl_to_opencv": "camera", "opencv_to_opengl": "camera",
    "rotate_voxels": "camera", "view_rotation": "camera", "sample_photo_camera": "camera",
    "RenderStyle": "styles", "STYLES": "styles", "get_style": "styles",
    "ShapeRenderer": "scene", "shape_parts": "scene",
    "RenderSetConfig": "dataset", "write_render_set": "dataset", "render_program_views": "dataset",
    "read_index": "dataset", "contact_sheet": "dataset",
}

__all__ = sorted(_EXPORTS)


def __getattr__(name: str):
    if name in _EXPORTS:
        return getattr(importlib.import_module(f"{__name__}.{_EXPORTS[name]}"), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
