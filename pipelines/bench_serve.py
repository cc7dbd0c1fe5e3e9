"""Thin entrypoint: `python pipelines/bench_serve.py [EDITS]` (as `img2prog bench serve --count EDITS`) times edits of `img2prog serve`
(POST /api/execute round trips; see img2prog/serve/bench.py) and prints them as JSON."""
import json
import sys

from img2prog.serve.bench import bench_edits


def entrypoint() -> int:
    count = int(sys.argv[1]) if len(sys.argv) > 1 else 200
    print(json.dumps(bench_edits(count), indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(entrypoint())
