"""The ``serve`` subcommand of ``img2prog``: a local page to edit a program beside its 3D view.

Wired with ``add_parsers(sub)``; a bad input (a missing RESULT_DIR, a malformed
program, a port in use) raises :class:`~img2prog.core.errors.Img2ProgError`, which
the main CLI prints as one line with exit code 2.
"""
from __future__ import annotations

import sys
from pathlib import Path

__all__ = ["add_parsers", "cmd_serve"]

DEFAULT_PORT = 8000


def cmd_serve(a) -> int:
    from img2prog.serve import load_session, make_server

    session = load_session(a.result)
    server = make_server(session, host=a.host, port=a.port, verbose=a.verbose)
    n = len(session.programs)
    print(f"img2prog serve: {session.title} ({n} program{'s' if n != 1 else ''}) at {server.url} "
          "(Ctrl-C stops)", flush=True)
    if a.open:
        import webbrowser

        webbrowser.open(server.url)
    try:
        server.serve_forever()
    except KeyboardInterrupt:  # the way to stop it: not an error
        print("img2prog serve: stopped", file=sys.stderr)
    finally:
        server.server_close()
    return 0


def add_parsers(sub) -> None:
    p = sub.add_parser("serve", help="a local page: edit a program's text beside its live 3D view",
                       description="Serves a page on this machine (no network needed): the program's text in an "
                                   "editor beside a 3D view of its mesh, redrawn by the executor on each edit; a "
                                   "parse error is marked at its line and column. RESULT_DIR: an `img2prog photo` "
                                   "folder (the photo's crop and raw voxels shown beside the program), an "
                                   "`img2prog infer` folder or a program file (its programs to pick from); "
                                   "without it, one template program per category.")
    p.add_argument("result", nargs="?", type=Path, metavar="RESULT_DIR",
                   help="a photo or infer result folder, or a .prog/.jsonl/.npy program file")
    p.add_argument("--port", type=int, default=DEFAULT_PORT, help=f"TCP port (default {DEFAULT_PORT}; 0: any free one)")
    p.add_argument("--host", default="127.0.0.1", help="address to listen on (default 127.0.0.1: this machine only)")
    p.add_argument("--open", action="store_true", help="also open the page in the default browser")
    p.add_argument("--verbose", action="store_true", help="log each request on stderr")
    p.set_defaults(run=cmd_serve)
