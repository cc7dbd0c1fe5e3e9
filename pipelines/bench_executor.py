"""Thin entrypoint: `python pipelines/bench_executor.py ...` is `img2prog bench executor ...`."""
import sys

from img2prog.cli.main import main


def entrypoint() -> int:
    return main(["bench", "executor", *sys.argv[1:]])


if __name__ == "__main__":
    sys.exit(entrypoint())
