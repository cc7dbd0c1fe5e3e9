"""The one place that chooses the OpenGL platform and imports pyrender.

Import order matters for PyOpenGL: the platform is fixed the first time ``OpenGL``
is imported, so this module sets it before importing pyrender, and every other
module of :mod:`img2prog.render` gets pyrender from :func:`pyrender_module`.

* ``PYOPENGL_PLATFORM`` defaults to ``egl`` (headless: EGL on Mesa's llvmpipe
  software rasteriser, no display, ``DISPLAY`` may be unset).  A value the user
  set (``osmesa``, ``glx``) is kept.
* ``LP_NUM_THREADS`` (llvmpipe's rasteriser threads) defaults to ``1``: at the
  small image sizes of training renders, thread hand-offs cost more than they
  save (measured 188 vs 72 frames/s at 128^2 on 2 cores), and a multi-process
  writer runs one renderer per core anyway.  A value the user set is kept.
* pyrender 0.1.45 still uses ``np.infty``, which numpy 2 removed: it is aliased to
  ``np.inf`` once, here, before pyrender is imported.

Nothing here runs at ``import img2prog``: the module is imported lazily by the
rendering functions.
"""
from __future__ import annotations

import os

from img2prog.core.errors import Img2ProgError

__all__ = ["RenderUnavailableError", "pyrender_module", "offscreen_renderer", "platform_name",
           "INSTALL_HINT", "NormalShaderCache"]

os.environ.setdefault("PYOPENGL_PLATFORM", "egl")
os.environ.setdefault("LP_NUM_THREADS", "1")

INSTALL_HINT = ("install libegl1 libegl-mesa0 libgl1-mesa-dri libgbm1 (Debian/Ubuntu: apt-get install -y) "
                "or set PYOPENGL_PLATFORM=osmesa")
"""The fix named by every 'cannot render' error (EGL, the default platform)."""

OSMESA_HINT = ("install libosmesa6 (Debian/Ubuntu: apt-get install -y), or unset PYOPENGL_PLATFORM "
               "to use EGL (install libegl1 libegl-mesa0 libgl1-mesa-dri libgbm1)")


def _hint() -> str:
    return OSMESA_HINT if platform_name() == "osmesa" else INSTALL_HINT


class RenderUnavailableError(Img2ProgError):
    """Offscreen rendering cannot start here (no pyrender, no EGL/OSMesa library, no context)."""


_PYRENDER = None


def platform_name() -> str:
    """The OpenGL platform in use (``egl`` unless ``PYOPENGL_PLATFORM`` says otherwise)."""
    return os.environ.get("PYOPENGL_PLATFORM", "egl")


def pyrender_module():
    """Import pyrender once (platform chosen, numpy alias in place) and return it.

    Raises:
        RenderUnavailableError: pyrender or PyOpenGL are missing, or the OpenGL
            platform library cannot be loaded.
    """
    global _PYRENDER
    if _PYRENDER is not None:
        return _PYRENDER
    import numpy as np

    if not hasattr(np, "infty"):  # removed in numpy 2; pyrender 0.1.45 still uses it
        np.infty = np.inf
    try:
        import pyrender
    except ModuleNotFoundError as e:
        raise RenderUnavailableError(
            f"rendering needs pyrender ({e.name} is not installed): "
            "pip install pyrender==0.1.45 PyOpenGL==3.1.0") from None
    except Exception as e:  # PyOpenGL raises assorted errors for a missing libEGL/libOSMesa
        raise RenderUnavailableError(
            f"OpenGL platform {platform_name()!r} cannot load ({type(e).__name__}: {_one_line(e)}); "
            f"{_hint()}") from None
    _PYRENDER = pyrender
    return pyrender


def _one_line(e: BaseException) -> str:
    text = " ".join(str(e).split())
    return text[:160] + ("..." if len(text) > 160 else "")


def offscreen_renderer(width: int, height: int):
    """A ``pyrender.OffscreenRenderer`` of ``width`` x ``height`` pixels, with the
    normal-map shader (:class:`NormalShaderCache`) installed.

    Raises:
        RenderUnavailableError: no OpenGL context can be made (the message names the fix).
    """
    pyrender = pyrender_module()
    try:
        renderer = pyrender.OffscreenRenderer(int(width), int(height))
    except Exception as e:
        raise RenderUnavailableError(
            f"cannot start offscreen rendering with PYOPENGL_PLATFORM={platform_name()} "
            f"({type(e).__name__}: {_one_line(e)}); {_hint()}") from None
    inner = renderer._renderer
    inner._program_cache = NormalShaderCache(inner._program_cache)
    return renderer


# --------------------------------------------------------------- normal shader
_NORMAL_VERT = """#version 330 core
layout(location = 0) in vec3 position;
layout(location = NORMAL_LOC) in vec3 normal;
layout(location = INST_M_LOC) in mat4 inst_m;
uniform mat4 M;
uniform mat4 V;
uniform mat4 P;
out vec3 v_normal;
out vec3 v_position;
void main()
{
    mat4 MV = V * M * inst_m;
    vec4 p = MV * vec4(position, 1.0);
    v_position = p.xyz;
    v_normal = mat3(transpose(inverse(MV))) * normal;
    gl_Position = P * p;
}
"""

_NORMAL_FRAG = """#version 330 core
in vec3 v_normal;
in vec3 v_position;
out vec4 frag_color;
void main()
{
    vec3 n = normalize(v_normal);
    if (dot(n, -v_position) < 0.0) {  // face the camera, whatever the winding
        n = -n;
    }
    frag_color = vec4(n * 0.5 + 0.5, 1.0);
}
"""


def _source_program_class():
    from pyrender.shader_program import ShaderProgram

    class _SourceProgram(ShaderProgram):
        """A pyrender shader program whose 'files' are GLSL source strings."""

        def _load(self, source):
            for name, value in self.defines.items():
                source = source.replace(name, str(value))
            return source

    return _SourceProgram


class NormalShaderCache:
    """Stands in for pyrender's shader cache; while :attr:`normals` is true every
    primitive is drawn with a shader that writes its camera-frame normal,
    encoded ``(n + 1) / 2``, instead of its lit colour.

    The normal is in the OpenGL camera frame (x right, y up, z toward the viewer),
    flipped to face the camera.  Render with ``RenderFlags.FLAT`` so that pyrender
    binds no lights.
    """

    def __init__(self, base):
        self.base = base
        self.normals = False
        self._programs: dict = {}
        self._cls = _source_program_class()

    def get_program(self, vertex_shader, fragment_shader, geometry_shader=None, defines=None):
        if not self.normals:
            return self.base.get_program(vertex_shader, fragment_shader, geometry_shader, defines)
        defines = defines or {}
        if "NORMAL_LOC" not in defines:
            raise RenderUnavailableError("normal pass: a primitive has no normals")
        key = (defines["NORMAL_LOC"], defines["INST_M_LOC"])
        if key not in self._programs:
            self._programs[key] = self._cls(
                _NORMAL_VERT, _NORMAL_FRAG,
                defines={"NORMAL_LOC": key[0], "INST_M_LOC": key[1]})
        return self._programs[key]

    def clear(self):
        for program in self._programs.values():
            program.delete()
        self._programs = {}
        self.base.clear()
