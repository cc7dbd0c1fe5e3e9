"""The server of ``img2prog serve``: the page, its vendored three.js, and a JSON API.

Routes::

    GET  /                   the page (static/index.html)
    GET  /static/<file>      the page's scripts, styles and vendored three.js
    GET  /api/session        what was opened: programs to pick from, photo references
    GET  /api/raw            a photo result's raw voxels as a mesh
    GET  /api/image/<key>    a picture of the session (the photo's crop, a summary)
    POST /api/execute        {"text": program text[, "voxel_mesh": true]} -> the mesh

The page sends each edit to ``/api/execute``; the program is parsed and run by the
project's own executor (:func:`img2prog.dsl.text.parse_program`,
:func:`img2prog.executor.symbolic.execute`, :func:`img2prog.executor.mesh.primitives_to_mesh`)
so what is drawn is exactly what ``img2prog execute`` would draw.  A program that
does not parse answers 422 with ``{"error", "line", "col"}``; the page keeps the
last good mesh.  The work is in pure functions (:func:`execute_text`,
:func:`mesh_json`, :func:`static_file`); the handler only routes.
"""
from __future__ import annotations

import errno
import json
import mimetypes
import socket
import threading
import time
from http import HTTPStatus
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from pathlib import Path
from urllib.parse import unquote, urlsplit

import numpy as np

from img2prog.core.errors import Img2ProgError, InputError, ProgramSyntaxError
from img2prog.serve.sources import Session

__all__ = ["execute_text", "mesh_json", "unrolled_count", "static_file", "make_server", "App",
           "STATIC", "MAX_TEXT", "MAX_PRIMITIVES"]

STATIC = Path(__file__).resolve().parent / "static"
"""The page's files, shipped as package data."""

MAX_TEXT = 200_000
"""Characters of program text one request may send (a program is a few hundred)."""

MAX_PRIMITIVES = 4096
"""Unrolled draws one program may make here: nested loops multiply, and the page
runs every keystroke, so a loop nest of 32^4 copies is refused, not drawn."""

_DECIMALS = 4  # mesh coordinates are in voxel units: 1e-4 is far below a pixel
_MAX_BODY = 1 << 20
_TYPES = {".js": "text/javascript", ".mjs": "text/javascript", ".css": "text/css", ".html": "text/html",
          ".png": "image/png", ".json": "application/json", "": "text/plain"}


# ------------------------------------------------------------------ pure functions
def unrolled_count(body) -> int:
    """Draws a program makes once its loops are unrolled, counted without unrolling.

    Example:
        >>> from img2prog.dsl.text import parse_program
        >>> unrolled_count(parse_program('For(2, Translation, u=(0, 0, 4))\\n'
        ...                              'Draw(Leg, Cuboid, P=(-16, 0, 0), G=(8, 1, 1))\\nEndFor'))
        2
    """
    from img2prog.dsl.program import For

    return sum(int(s.times) * unrolled_count(s.body) if isinstance(s, For) else 1 for s in body)


def mesh_json(mesh) -> dict:
    """A trimesh as flat lists (``vertices`` x, y, z, ... in the grid's a0, a1, a2 voxel
    units; ``faces`` i, j, k, ...), ready for a three.js BufferGeometry; with the
    statement ID of each face (``face_ids``) when the mesh is a program's."""
    out = {"vertices": np.round(np.asarray(mesh.vertices, np.float64), _DECIMALS).ravel().tolist(),
           "faces": np.asarray(mesh.faces, np.int64).ravel().tolist()}
    ids = mesh.metadata.get("part_ids") if isinstance(mesh.metadata, dict) else None
    if ids is not None:
        out["face_ids"] = np.asarray(ids, np.int64).tolist()
    return out


def voxel_bounds(voxels: np.ndarray) -> list[list[int]] | None:
    """[[lo a0, lo a1, lo a2], [hi ...]] of the occupied voxels, hi exclusive (as mesh
    bounds: voxel ``i`` spans ``[i, i + 1)``); None for an empty grid."""
    idx = np.argwhere(voxels)
    if not len(idx):
        return None
    return [idx.min(axis=0).tolist(), (idx.max(axis=0) + 1).tolist()]


def error_json(e: Exception) -> dict:
    """An error for the page: its message, and line/col (1-based) when the parser knows them."""
    if isinstance(e, ProgramSyntaxError):
        return {"error": e.reason, "line": e.line, "col": e.col}
    return {"error": str(e), "line": None, "col": None}


def _part_names(ids) -> dict[str, str]:
    from img2prog.core.constants import DRAW_NAMES

    return {str(i): " ".join(DRAW_NAMES[i]) for i in sorted(set(int(v) for v in ids)) if i in DRAW_NAMES}


def execute_text(text, *, voxel_mesh: bool = False) -> dict:
    """Program text -> what the page draws, or why it cannot.

    Returns ``vertices``/``faces``/``face_ids`` (:func:`mesh_json` of the program's
    parts), ``parts`` (statement ID -> its name), ``voxels`` (voxels on in the 32^3
    execution), ``voxel_bounds``, ``primitives`` (unrolled draws), ``ms`` (time of
    parse, execute and mesh) and, with ``voxel_mesh``, ``voxel_mesh`` (the execution's
    marching-cubes surface); or ``{"error", "line", "col"}`` for text that does not
    parse or breaks a rule (line/col None where the rule has no place in the text).
    """
    from img2prog.dsl.text import parse_program
    from img2prog.executor.mesh import primitives_to_mesh, voxels_to_mesh
    from img2prog.executor.symbolic import execute, unroll

    if not isinstance(text, str):
        return {"error": f"expected program text, got {type(text).__name__}", "line": None, "col": None}
    if len(text) > MAX_TEXT:
        return {"error": f"program text of {len(text)} characters (at most {MAX_TEXT})", "line": None, "col": None}
    t0 = time.perf_counter()
    try:
        program = parse_program(text)
        count = unrolled_count(program)
        if count > MAX_PRIMITIVES:
            return {"error": f"the loops draw {count} parts (at most {MAX_PRIMITIVES} here)", "line": None, "col": None}
        t1 = time.perf_counter()
        vox = execute(program).cpu().numpy()[0]
        t2 = time.perf_counter()
        mesh = primitives_to_mesh(unroll(program))
    except Img2ProgError as e:
        return error_json(e)
    t3 = time.perf_counter()
    out = {**mesh_json(mesh), "parts": _part_names(mesh.metadata["part_ids"]), "voxels": int(vox.sum()),
           "voxel_bounds": voxel_bounds(vox), "primitives": count}
    if voxel_mesh:
        out["voxel_mesh"] = mesh_json(voxels_to_mesh(vox)) if vox.any() else None
    out["ms"] = {"parse": 1e3 * (t1 - t0), "execute": 1e3 * (t2 - t1), "mesh": 1e3 * (t3 - t2),
                 "total": 1e3 * (time.perf_counter() - t0)}
    return out


def static_file(root: Path, rel: str) -> Path | None:
    """The file ``rel`` names under ``root``, or None when there is none or it would
    leave ``root`` (``..``, absolute paths, links out)."""
    if not rel or "\x00" in rel:
        return None
    base = root.resolve()
    try:
        path = (base / rel.lstrip("/")).resolve()
    except (OSError, RuntimeError):
        return None
    if not path.is_relative_to(base) or not path.is_file():
        return None
    return path


def content_type(path: Path) -> str:
    """The MIME type the browser needs (module scripts must be served as JavaScript)."""
    kind = _TYPES.get(path.suffix.lower()) or mimetypes.guess_type(path.name)[0] or "application/octet-stream"
    return kind + ("; charset=utf-8" if kind.startswith("text/") or kind == "application/json" else "")


# ------------------------------------------------------------------ the application
class App:
    """The state the server keeps: the session, its raw mesh (made once), and a lock that
    runs one program at a time (the executor keeps caches; one person edits)."""

    def __init__(self, session: Session, static: Path = STATIC):
        self.session, self.static = session, static
        self.lock = threading.Lock()
        self._raw: dict | None = None

    def raw_json(self) -> dict | None:
        """The raw voxels' marching-cubes mesh (made on first use), with their count and bounds."""
        if self.session.raw is None:
            return None
        if self._raw is None:
            from img2prog.executor.mesh import voxels_to_mesh

            vox = self.session.raw
            self._raw = {**mesh_json(voxels_to_mesh(vox)), "voxels": int(vox.sum()), "voxel_bounds": voxel_bounds(vox)}
        return self._raw

    def execute(self, body: dict) -> tuple[int, dict]:
        """(HTTP status, JSON) for one POST /api/execute body."""
        if not isinstance(body, dict) or "text" not in body:
            return 400, {"error": "expected a JSON object with the program under \"text\"", "line": None, "col": None}
        with self.lock:
            out = execute_text(body["text"], voxel_mesh=bool(body.get("voxel_mesh")))
        return (422 if "error" in out else 200), out

    def warm(self) -> None:
        """Run the first program once, so that the page's first edit does not pay for the
        executor's and the mesher's imports and caches."""
        if self.session.programs:
            self.execute({"text": self.session.programs[0]["text"]})
        self.raw_json()


class _Handler(BaseHTTPRequestHandler):
    """Routes requests to :class:`App`; answers JSON, files or a short error."""

    server_version = "img2prog-serve"
    protocol_version = "HTTP/1.1"  # keep-alive: each edit's request reuses the connection
    # Headers and body go out in two writes: without TCP_NODELAY the second waits for the
    # client's delayed ACK (40 ms on Linux) on every answer.
    disable_nagle_algorithm = True

    @property
    def app(self) -> App:
        return self.server.app  # type: ignore[attr-defined]

    def log_message(self, format, *args):  # noqa: A002 - the base class's name
        if getattr(self.server, "verbose", False):
            super().log_message(format, *args)

    def _send(self, status: int, body: bytes, kind: str, *, cache: bool = False) -> None:
        self.send_response(status)
        self.send_header("Content-Type", kind)
        self.send_header("Content-Length", str(len(body)))
        self.send_header("Cache-Control", "max-age=3600" if cache else "no-store")
        self.send_header("X-Content-Type-Options", "nosniff")
        self.end_headers()
        if self.command != "HEAD":
            self.wfile.write(body)

    def _json(self, status: int, obj) -> None:
        self._send(status, json.dumps(obj, separators=(",", ":")).encode(), "application/json")

    def _not_found(self) -> None:
        self._json(404, {"error": f"no such page: {self.path}"})

    def _file(self, path: Path | None, *, cache: bool = False) -> None:
        if path is None:
            return self._not_found()
        self._send(200, path.read_bytes(), content_type(path), cache=cache)

    def do_GET(self):  # noqa: N802 - http.server's name
        path = unquote(urlsplit(self.path).path)
        if path in ("/", "/index.html"):
            return self._file(static_file(self.app.static, "index.html"))
        if path.startswith("/static/"):
            rel = path[len("/static/"):]
            return self._file(static_file(self.app.static, rel), cache=rel.startswith("vendor/"))
        if path == "/api/session":
            return self._json(200, self.app.session.to_json())
        if path == "/api/raw":
            raw = self.app.raw_json()
            return self._not_found() if raw is None else self._json(200, raw)
        if path.startswith("/api/image/"):
            return self._image(path[len("/api/image/"):])
        if path == "/favicon.ico":
            return self._send(204, b"", "image/x-icon")
        return self._not_found()

    do_HEAD = do_GET

    def _image(self, key: str) -> None:
        item = self.app.session.images.get(key)
        if item is None:
            return self._not_found()
        data = item if isinstance(item, bytes) else Path(item).read_bytes()
        self._send(200, data, "image/png")

    def do_POST(self):  # noqa: N802
        if urlsplit(self.path).path != "/api/execute":
            return self._not_found()
        try:
            length = int(self.headers.get("Content-Length") or 0)
        except ValueError:
            length = -1
        if not 0 < length <= _MAX_BODY:
            self.close_connection = True
            return self._json(413 if length > _MAX_BODY else 400, {"error": "expected a JSON body of at most 1 MiB"})
        raw = self.rfile.read(length)
        # A JSON content type keeps other sites' plain form posts out (a browser sends
        # a cross-origin JSON post only after a preflight, which this server refuses).
        if not (self.headers.get("Content-Type") or "").startswith("application/json"):
            return self._json(415, {"error": "expected Content-Type: application/json"})
        try:
            body = json.loads(raw)
        except (UnicodeDecodeError, json.JSONDecodeError):
            return self._json(400, {"error": "the body is not JSON", "line": None, "col": None})
        status, out = self.app.execute(body)
        self._json(status, out)


class _Server(ThreadingHTTPServer):
    daemon_threads = True  # Ctrl-C does not wait for an open keep-alive connection

    @property
    def url(self) -> str:
        host, port = self.server_address[:2]
        host = f"[{host}]" if ":" in host else host
        return f"http://{host}:{port}/"


class _Server6(_Server):
    address_family = socket.AF_INET6


def make_server(session: Session, *, host: str = "127.0.0.1", port: int = 0, verbose: bool = False,
                warm: bool = True) -> _Server:
    """A server bound to ``host:port`` (0: a free port; see ``.url``) serving ``session``;
    call ``serve_forever()``.  Raises :class:`InputError` for a port out of range, a
    port in use or an address that cannot be bound."""
    if isinstance(port, bool) or not isinstance(port, int) or not 0 <= port <= 65535:
        raise InputError(f"--port {port}: expected a port in 0..65535 (0: any free one)")
    cls = _Server6 if ":" in host else _Server
    try:
        server = cls((host, port), _Handler)
    except OSError as e:
        why = "is in use (try another --port, or --port 0 for any free one)" if e.errno == errno.EADDRINUSE else f"cannot be bound ({e.strerror or e})"
        raise InputError(f"{host}:{port} {why}") from None
    app = App(session)
    if warm:  # after binding: a port in use fails at once
        app.warm()
    server.app, server.verbose = app, verbose  # type: ignore[attr-defined]
    return server
