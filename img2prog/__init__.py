"""img2prog: photos and voxel shapes of furniture to 3D shape programs.

The small API (heavy modules load on first use)::

    import img2prog
    prog = img2prog.parse("Draw(Top, Square, P=(0, 0, 0), G=(2, 10))")
    vox = img2prog.execute(prog)            # (1, 32, 32, 32) bool, a0 up
    text = img2prog.format(prog)
    progs = img2prog.sample("chair", 4, seed=0)
    shape = img2prog.load("voxel.mat")      # (32, 32, 32) bool in the program frame
    scores = img2prog.metrics(shape, vox[0])
    res = img2prog.photo("chair.png", mask="chair_mask.png")  # photo -> program completing the raw voxels
    script = img2prog.export.to_scad(prog)  # an OpenSCAD script drawing what execute draws
"""
from __future__ import annotations

__version__ = "0.1.0"

__all__ = ["parse", "format", "execute", "sample", "load", "metrics", "photo"]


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


def photo(image, *, mask=None, device=None) -> dict:
    """A photo (path or (H, W, 3) uint8 array) -> ``program`` (a program), ``raw`` (the image
    stage's (32, 32, 32) voxel probabilities), ``completed`` ((32, 32, 32) bool, the
    program's execution), ``silhouette_iou`` (of the program against the mask) and
    ``camera``; the shipped networks are loaded once per device
    (see :func:`img2prog.completion.photo.run_photo`)."""
    from img2prog.completion.photo import run_photo
    from img2prog.dsl.encoding import from_blocks

    res = run_photo(_photo_models(str(device or "cpu")), image, mask=mask)
    return {"program": from_blocks(res["blocks"].numpy()), "raw": res["voxels"], "completed": res["completed"],
            "silhouette_iou": res["silhouette_iou"], "camera": res["camera"], "mask_source": res["mask_source"]}


_MODELS: dict = {}


def _photo_models(device: str):
    if device not in _MODELS:
        from img2prog.completion.photo import PhotoModels

        _MODELS[device] = PhotoModels.load(device=device)
    return _MODELS[device]


def __getattr__(name: str):
    # ``img2prog.metrics(a, b)``: the metrics package is callable (IoU, CD, EMD,
    # stable, connected of the prediction); ``img2prog.export.to_scad(prog)``: the
    # exports (OpenSCAD, meshes, JSON); each loaded on first use.
    if name in ("metrics", "export"):
        import importlib

        return importlib.import_module(f"img2prog.{name}")
    raise AttributeError(f"module 'img2prog' has no attribute {name!r}")
