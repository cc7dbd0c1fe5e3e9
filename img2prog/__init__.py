"""img2prog: photos and voxel shapes of furniture to 3D shape programs.

The small API (heavy modules load on first use)::

    import img2prog
    prog = img2prog.parse("Draw(Top, Square, P=(0, 0, 0), G=(2, 10))")
    vox = img2prog.execute(prog)            # (1, 32, 32, 32) bool, a0 up
    text = img2prog.format(prog)
    progs = img2prog.sample("chair", 4, seed=0)
    shape = img2prog.load("voxel.mat")      # (32, 32, 32) bool in the program frame
    scores = img2prog.metrics(shape, vox[0])
"""
from __future__ import annotations

__version__ = "0.1.0"

__all__ = ["parse", "format", "execute", "sample", "load", "metrics"]


def parse(text: str, *, source: str | None = None):
    """Program text -> program (see :func:`img2prog.dsl.text.parse_program`)."""
    from img2prog.dsl.text import parse_program

    return parse_program(text, source=source)


def format(program) -> str:  # noqa: A001 - the API's name for printing a program
    """Program -> canonical text (see :func:`img2prog.dsl.text.format_program`)."""
    from img2prog.dsl.text import format_program

    return format_program(program)


def execute(programs, *, size: int = 32, device=None):
    """Programs -> (B, N, N, N) bool occupancy (see :func:`img2prog.executor.execute`)."""
    from img2prog.executor.symbolic import execute as _execute

    return _execute(programs, size=size, device=device)


def sample(category: str, count: int, *, seed: int = 0):
    """``count`` template programs of a category, deterministic for ``seed``."""
    from img2prog.data.sampling import sample_programs

    return [p for p, _ in sample_programs(category, count, seed=seed)]


def load(path):
    """A voxel file (.npz/.npy/.binvox/.mat) -> (32, 32, 32) bool in the program frame."""
    from img2prog.io.voxels import load_shape

    return load_shape(path)


def __getattr__(name: str):
    # ``img2prog.metrics(a, b)``: the metrics package is callable (IoU, CD, EMD,
    # stable, connected of the prediction); loaded on first use.
    if name == "metrics":
        import importlib

        return importlib.import_module("img2prog.metrics")
    raise AttributeError(f"module 'img2prog' has no attribute {name!r}")
