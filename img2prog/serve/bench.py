"""How long one edit of ``img2prog serve`` takes: POST /api/execute, answered, read.

The page has 300 ms from a keystroke to the redraw, 100 of which it waits for more
typing; this measures the rest's server side: a server on a free port (in a thread
of this process, so the client shares its CPU, as a browser on the same machine
does) answers edits of a template chair that change its legs' length, one request
at a time over one keep-alive connection.
"""
from __future__ import annotations

import http.client
import json
import threading
import time

import numpy as np

__all__ = ["bench_edits", "leg_edits"]


def leg_edits(count: int) -> list[str]:
    """``count`` versions of the template chair (seed 0), each with other leg lengths."""
    import img2prog

    text = img2prog.format(img2prog.sample("chair", 1, seed=0)[0])
    leg = "G=(8, 2, 2)"
    if leg not in text:  # the templates changed: edit the first number of the last Draw instead
        return [text.replace("P=(", f"P=({k % 5 - 2} + ", 1) for k in range(count)]
    return [text.replace(leg, f"G=({4 + k % 9}, 2, 2)") for k in range(count)]


def bench_edits(count: int = 200, *, warmup: int = 10) -> dict:
    """Round trips of ``count`` edits (after ``warmup``) in milliseconds: median, p95, max of
    the whole request, and the median of the server's own parse + execute + mesh."""
    from img2prog.serve import load_session, make_server

    server = make_server(load_session(None), port=0)
    thread = threading.Thread(target=server.serve_forever, daemon=True)
    thread.start()
    host, port = server.server_address[:2]
    conn = http.client.HTTPConnection(host, port, timeout=30)
    trips, inside, sizes = [], [], []
    try:
        for k, text in enumerate(leg_edits(warmup + count)):
            body = json.dumps({"text": text})
            t0 = time.perf_counter()
            conn.request("POST", "/api/execute", body, {"Content-Type": "application/json"})
            resp = conn.getresponse()
            data = resp.read()
            dt = 1e3 * (time.perf_counter() - t0)
            if resp.status != 200:
                raise RuntimeError(f"edit {k}: HTTP {resp.status}: {data[:200]!r}")
            if k >= warmup:
                trips.append(dt)
                inside.append(json.loads(data)["ms"]["total"])
                sizes.append(len(data))
    finally:
        conn.close()
        server.shutdown()
        server.server_close()
    t = np.asarray(trips)
    return {"edits": count, "round_trip_ms": {"median": float(np.median(t)), "p95": float(np.percentile(t, 95)),
                                              "max": float(t.max())},
            "server_ms_median": float(np.median(inside)), "response_bytes_median": int(np.median(sizes))}
