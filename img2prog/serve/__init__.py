"""``img2prog serve``: a local page to edit a shape program beside its live 3D view.

The page (``static/``, with three.js vendored under ``static/vendor/three/``) sends
the text on each edit to the server, which runs it with the project's executor and
answers with the mesh (:func:`~img2prog.serve.app.execute_text`); a result folder's
photo and raw voxels are shown beside it (:func:`~img2prog.serve.sources.load_session`).
"""
from __future__ import annotations

from img2prog.serve.app import execute_text, make_server
from img2prog.serve.sources import Session, load_session

__all__ = ["execute_text", "make_server", "load_session", "Session"]
