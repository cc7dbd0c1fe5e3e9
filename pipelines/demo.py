"""Thin entrypoint: `python pipelines/demo.py ...` is `img2prog demo ...`."""
import sys

from img2prog.cli.main import main


def entrypoint() -> int:
    return main(["demo", *sys.argv[1:]])


if __name__ == "__main__":
    sys.exit(entrypoint())
