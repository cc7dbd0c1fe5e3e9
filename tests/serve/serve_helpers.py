"""Helpers of the `img2prog serve` tests: a server in a thread on a free port, HTTP
requests, and a result folder written the way `img2prog photo` writes it."""
from __future__ import annotations

import contextlib
import json
import threading
import urllib.error
import urllib.request

import numpy as np

from img2prog.serve import make_server

from shared_programs import TABLE  # noqa: E402

SUMMARY_SIZE = (8 + 7 * (256 + 8), 8 + 19 + 256 + 8)  # summary_picture's layout at tile 256
CROP_RGB = (200, 30, 60)


@contextlib.contextmanager
def running(session):
    """A server for ``session`` on 127.0.0.1, a free port, in a thread; yields its URL."""
    server = make_server(session, port=0)
    thread = threading.Thread(target=server.serve_forever, daemon=True)
    thread.start()
    try:
        yield server.url
    finally:
        server.shutdown()
        server.server_close()
        thread.join(10)


def request(url, data=None, *, content_type="application/json"):
    """(status, headers, body bytes) of a GET, or a POST of ``data`` (a dict -> JSON, or bytes)."""
    if isinstance(data, dict):
        data = json.dumps(data).encode()
    req = urllib.request.Request(url, data=data, headers={"Content-Type": content_type} if data is not None else {})
    try:
        with urllib.request.urlopen(req, timeout=30) as r:
            return r.status, r.headers, r.read()
    except urllib.error.HTTPError as e:
        return e.code, e.headers, e.read()


def post_program(url, text, **extra):
    status, _, body = request(url + "api/execute", {"text": text, **extra})
    return status, json.loads(body)


def write_photo_folder(folder, program=TABLE):
    """What `img2prog photo` writes (completion/photo.py write_photo), small: a program, raw
    voxels (a box), a summary whose first panel (the crop) is one colour, and info.json."""
    from PIL import Image

    folder.mkdir(parents=True, exist_ok=True)
    (folder / "program.prog").write_text(program)
    raw = np.zeros((32, 32, 32), bool)
    raw[2:20, 6:25, 8:21] = True
    np.savez_compressed(folder / "raw.npz", voxels=raw, prob=raw.astype(np.float32))
    np.savez_compressed(folder / "completed.npz", voxels=raw)
    pic = np.full((SUMMARY_SIZE[1], SUMMARY_SIZE[0], 3), 255, np.uint8)
    pic[27:283, 8:264] = CROP_RGB
    Image.fromarray(pic).save(folder / "summary.png")
    (folder / "info.json").write_text(json.dumps({"name": "chair0044", "mask_source": "given",
                                                  "voxels_on": {"raw": int(raw.sum()), "completed": 1},
                                                  "evidence": {"silhouette_iou": 0.5}}))
    return raw
