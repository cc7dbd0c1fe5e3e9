"""Shapes -> programs with a trained generator (``img2prog infer``)."""
from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np
import torch

from img2prog.core import constants as C
from img2prog.core.errors import InputError

WEIGHTS_DIR = Path(__file__).resolve().parent / "weights"
SHAPE_EXTS = (".npz", ".npy", ".binvox", ".mat")


def shipped_weights(kind: str) -> Path:
    """Path of the weights shipped in the package for ``kind`` (generator, executor, ...)."""
    return WEIGHTS_DIR / f"{kind}.pt"


def load_generator(path: str | os.PathLike | None = None, *, device=None):
    """A :class:`~img2prog.models.generator.ProgramGenerator` in eval mode from a
    checkpoint (default: the shipped weights)."""
    from img2prog.models.generator import GeneratorConfig, ProgramGenerator
    from img2prog.training.checkpoint import load_checkpoint, load_state

    path = Path(path) if path else shipped_weights("generator")
    ck = load_checkpoint(path, kind="generator")
    cfg = ck["config"]
    model_cfg = GeneratorConfig.from_dict(cfg["model"] if "model" in cfg else cfg)
    model = ProgramGenerator(model_cfg)
    load_state(model, ck["model"], path=path)
    return model.to(device or "cpu").eval()


def load_generators(weights: str | os.PathLike | None = None, *, second: str | os.PathLike | bool | None = None,
                    device=None):
    """The generator inference runs: that of ``weights`` (default: the shipped one),
    joined by a second one as a :class:`~img2prog.models.generator.GeneratorPair`.
    ``second``: a checkpoint, ``False`` for none, or ``None``: the shipped second
    generator (``generator_second.pt``) when ``weights`` is the shipped one, else none
    (a checkpoint of one's own is scored alone)."""
    from img2prog.models.generator import GeneratorPair

    first = load_generator(weights, device=device)
    if second is None:
        shipped = shipped_weights(SECOND_GENERATOR)
        second = shipped if weights is None and shipped.is_file() else False
    if second is False:
        return first
    return GeneratorPair(first, load_generator(second, device=device)).eval()


def second_of(model) -> bool:
    """Whether ``model`` (from :func:`load_generators`) has a second generator."""
    from img2prog.models.generator import GeneratorPair

    return isinstance(model, GeneratorPair)


SECOND_GENERATOR = "generator_second"
"""Name of the shipped second generator's weights (:func:`load_generators`)."""


def load_neural_executor(path: str | os.PathLike | None = None, *, device=None):
    """A :class:`~img2prog.models.neural_executor.NeuralExecutor` in eval mode from a
    checkpoint (default: the shipped weights)."""
    from img2prog.models.neural_executor import NeuralExecutor, NeuralExecutorConfig
    from img2prog.training.checkpoint import load_checkpoint, load_state

    path = Path(path) if path else shipped_weights("executor")
    ck = load_checkpoint(path, kind="executor")
    cfg = ck["config"]
    model = NeuralExecutor(NeuralExecutorConfig.from_dict(cfg["model"] if "model" in cfg else cfg))
    load_state(model, ck["model"], path=path)
    return model.to(device or "cpu").eval()


def infer_batches(model, batches, *, workers: int = 1, **search):
    """``model.infer(x, **search)["blocks"]`` of each (B, 1, N, N, N) occupancy batch
    (bool or float) of the iterable ``batches``, yielded in order, on the CPU.

    With ``workers`` > 1 on the CPU the batches go to that many processes (``spawn``),
    torch's threads shared out among them: the search after decoding (polish, retries,
    settling) runs mostly as Python and small tensor ops on one core, so one process per
    core does more than threads within one.  Each batch is inferred whole by one worker,
    so the programs are those of ``workers=1``.  On other devices ``workers`` is ignored.
    """
    from img2prog.core.errors import Img2ProgError

    if isinstance(workers, bool) or not isinstance(workers, int) or workers < 1:
        raise Img2ProgError(f"workers: expected an integer >= 1, got {workers!r}")
    dev = next(model.parameters()).device
    if workers == 1 or dev.type != "cpu":
        for x in batches:
            yield model.infer(x.to(dev).float(), **search)["blocks"]
        return
    with _worker_pool(model, workers, search) as pool:
        for blocks in pool.imap(_infer_task, (x.cpu() for x in batches), chunksize=1):
            yield blocks


def _worker_pool(model, workers: int, search: dict):
    """A ``spawn`` pool of ``workers`` processes, each with a copy of ``model`` and its
    share of torch's threads, inferring with ``search`` (:func:`_infer_task`)."""
    import multiprocessing as mp

    from img2prog.models.generator import model_spec

    threads = max(1, torch.get_num_threads() // workers)
    state = {k: v.detach().cpu() for k, v in model.state_dict().items()}
    return mp.get_context("spawn").Pool(workers, initializer=_init_infer_worker,
                                        initargs=(model_spec(model), state, threads, search))


def pool_size(workers: int, batches: int) -> int:
    """``workers`` processes for ``batches`` batches; 0: one per usable core, at most
    one per batch, where there are ``C.POOL_MIN_BATCHES`` batches or more (else 1)."""
    from img2prog.core.memory import usable_cores

    if workers:
        return workers
    return max(1, min(usable_cores(), batches)) if batches >= C.POOL_MIN_BATCHES else 1


_WORKER: dict = {}


def _init_infer_worker(spec, state, threads: int, search: dict) -> None:
    import signal

    from img2prog.core.memory import keep_freed_memory
    from img2prog.models.generator import from_spec

    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C is the main process's to handle
    keep_freed_memory()
    torch.set_num_threads(threads)
    try:
        model = from_spec(spec)
        model.load_state_dict(state)
        model.eval().infer(torch.zeros(1, 1, *(model.cfg.grid,) * 3), **search)  # first-call set-up, before any batch
        _WORKER.update(model=model, search=search)
    except Exception as e:  # raised with the first task: a pool respawns workers whose initializer fails
        _WORKER["error"] = e


def _infer_task(x: torch.Tensor) -> torch.Tensor:
    if "error" in _WORKER:
        raise _WORKER["error"]
    return _WORKER["model"].infer(x.float(), **_WORKER["search"])["blocks"]


def find_shapes(src: str | os.PathLike, *, folders: bool = False) -> list[tuple]:
    """Load one shape file or every shape file below a folder, in the program frame.

    Returns ``[(name, (32, 32, 32) bool)]``; a stack ``(n, 32, 32, 32)`` in one file gives
    ``name_0007`` entries.  Names are paths relative to the folder with ``/`` -> ``_``.
    With ``folders``, each entry also carries the first folder of that path (``""`` for
    files directly in ``src``): ``(name, voxels, folder)``.
    """
    from img2prog.io.voxels import load_shape, load_voxels, normalize_to_frame

    src = Path(src)
    if src.is_dir():
        files = sorted(p for p in src.rglob("*") if p.suffix.lower() in SHAPE_EXTS and p.is_file())
        if not files:
            raise InputError(f"{src}: no shape files ({', '.join(SHAPE_EXTS)}) in this folder")
        root = src
    elif src.is_file():
        files, root = [src], src.parent
    else:
        raise InputError(f"{src}: no such file or folder")
    out = []
    for f in files:
        rel = f.relative_to(root)
        name = str(rel.with_suffix("")).replace(os.sep, "_")
        tag = (rel.parts[0] if len(rel.parts) > 1 else "",) if folders else ()
        if f.suffix.lower() in (".npz", ".npy"):
            v = load_voxels(f, stack=True)
            if v.ndim == 4:
                out += [(f"{name}_{i:04d}", x if x.shape == (32, 32, 32) else normalize_to_frame(x), *tag)
                        for i, x in enumerate(v)]
                continue
        out.append((name, load_shape(f), *tag))
    return out


PROGRESS_FILE = "infer-progress.jsonl"
"""What ``infer_folder`` has finished, one line per batch after a line with the run key
(:func:`img2prog.io.progress.read_log`): what ``resume`` continues from."""


def infer_folder(src, out: str | os.PathLike, *, weights=None, second=None, device=None, batch_size: int = 64,
                 workers: int = 1, progress: bool = True, pictures: bool = True, refine: int = C.REFINE_SLOTS,
                 polish: int = C.POLISH_ROUNDS, retry: int = C.RETRY_BLOCKS, settle: bool = True,
                 resume: bool = False, log=None) -> list[dict]:
    """Infer programs for the shapes at ``src`` and write, into ``out``: ``programs.jsonl``,
    ``<name>.prog``, ``<name>.npz`` (executed voxels), ``<name>.png`` (input | execution)
    and ``metrics.json`` (per shape IoU, CD, EMD, stable, connected, and the means, also
    per first-level folder of ``src`` as ``by_folder`` when there are several).
    ``refine``, ``polish``, ``retry`` and ``settle`` as in
    :meth:`~img2prog.models.generator.ProgramGenerator.infer`; ``weights`` and
    ``second`` as in :func:`load_generators`; ``workers`` as in :func:`infer_batches`
    (0: :func:`pool_size`).

    After each batch, a line of ``out/infer-progress.jsonl`` records what it gave.  With
    ``resume``, the batches recorded there are kept, not inferred again, where the run
    is the same (the same input voxels in the same order, the same weights, batch
    size, search and pictures: a run key over all of them; another is an
    :class:`~img2prog.core.errors.InputError`), so a killed run ends with what an
    uninterrupted one writes; ``log`` (a callable) hears how many shapes were kept.
    """
    from tqdm import tqdm

    from img2prog.dsl.encoding import from_blocks
    from img2prog.dsl.jsonio import dumps
    from img2prog.dsl.text import format_program
    from img2prog.executor.symbolic import execute
    from img2prog.io.atomic import atomic_write_text
    from img2prog.io.progress import append_log, start_log
    from img2prog.io.voxels import save_voxels
    from img2prog.metrics.shape import shape_metrics

    device = torch.device(device or "cpu")
    shapes = find_shapes(src, folders=True)
    model = load_generators(weights, second=second, device=device)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    chunks = [shapes[s:s + batch_size] for s in range(0, len(shapes), batch_size)]
    search = {"refine": refine, "polish": polish, "retry": retry, "settle": settle}
    key = _run_key(model, shapes, batch_size=batch_size, pictures=pictures, **search)
    done = _resumed(out / PROGRESS_FILE, key) if resume else None
    if done is None:  # a fresh log
        start_log(out / PROGRESS_FILE, key)
        done = {}
    if done and log is not None:
        log(f"resuming {out}: {sum(len(c['rows']) for c in done.values())} of {len(shapes)} shape(s) done")
    todo = [i for i in range(len(chunks)) if i not in done]

    def batches():
        for i in todo:
            x = torch.from_numpy(np.stack([v for _, v, _ in chunks[i]])).float().unsqueeze(1)
            if model.cfg.grid != x.shape[-1]:  # a small-grid model (tests): max-pool the input
                x = torch.nn.functional.adaptive_max_pool3d(x, model.cfg.grid)
            yield x > 0.5

    workers = pool_size(workers, len(todo))
    bar = tqdm(total=len(shapes), initial=len(shapes) - sum(len(chunks[i]) for i in todo), desc="infer",
               unit="shape", disable=not progress)
    for i, blocks in zip(todo, infer_batches(model, batches(), workers=workers, **search)):
        chunk, rows, lines = chunks[i], [], []
        pred = execute(blocks).cpu().numpy()
        for (name, vox, folder), blk, p in zip(chunk, blocks.cpu().numpy(), pred):
            prog = from_blocks(blk)
            atomic_write_text(out / f"{name}.prog", format_program(prog) + "\n")
            save_voxels(out / f"{name}.npz", p)
            m = shape_metrics(vox, p) if p.any() else {"iou": 0.0, "chamfer": None, "emd": None,
                                                       "stable": False, "connected": False}
            rows.append({"name": name, "folder": folder, **m})
            lines.append(dumps(prog, name=name))
            if pictures:
                from img2prog.vis.voxels import render_grid, save_png

                save_png(out / f"{name}.png", render_grid([vox, p], titles=[f"{name}: input",
                                                                            f"program (IoU {m['iou']:.3f})"]))
        done[i] = {"rows": rows, "lines": lines}  # after the batch's files: a kill redoes it whole
        append_log(out / PROGRESS_FILE, {"batch": i, **done[i]})
        bar.update(len(chunk))
    bar.close()
    rows = [r for i in range(len(chunks)) for r in done[i]["rows"]]
    lines = [ln for i in range(len(chunks)) for ln in done[i]["lines"]]
    atomic_write_text(out / "programs.jsonl", "\n".join(lines) + "\n")
    report = {"shapes": rows, "mean": _means(rows)}
    folders = sorted({r["folder"] for r in rows})
    if len(folders) > 1:
        report["by_folder"] = {f: _means([r for r in rows if r["folder"] == f]) for f in folders}
    atomic_write_text(out / "metrics.json", json.dumps(report, indent=1) + "\n")
    return rows


def _run_key(model, shapes, **options) -> str:
    """A hash of everything that decides ``infer_folder``'s output: the input voxels and
    their names, in order, the weights (both generators of a pair) and the options."""
    import hashlib

    h = hashlib.sha256(json.dumps(options, sort_keys=True).encode())
    for name, vox, folder in shapes:
        h.update(json.dumps([name, folder, list(vox.shape)]).encode())
        h.update(np.packbits(np.asarray(vox, bool)).tobytes())
    return model_digest(model, h)


def model_digest(model: torch.nn.Module, h=None) -> str:
    """sha256 of a model's state (names and bytes of every tensor; both generators of a
    pair), continuing the hash ``h`` if given: what a resumed job checks it runs again."""
    import hashlib

    h = hashlib.sha256() if h is None else h
    for k, t in model.state_dict().items():
        h.update(k.encode())
        h.update(t.detach().cpu().contiguous().view(-1).view(torch.uint8).numpy().tobytes())
    return h.hexdigest()


def _resumed(path: Path, key: str) -> dict | None:
    """The batches a killed run recorded in the log ``path`` under run key ``key``, by
    batch index (None when there is no such file)."""
    from img2prog.io.progress import read_log

    def valid(rec):
        return set(rec) == {"batch", "rows", "lines"} and isinstance(rec["batch"], int)

    recs = read_log(path, key, command="img2prog infer", valid=valid,
                    differs="a run of other inputs, weights, batch size or search options")
    return None if recs is None else {r["batch"]: {"rows": r["rows"], "lines": r["lines"]} for r in recs}


def _means(rows: list[dict]) -> dict:
    out = {"shapes": len(rows)}
    for k in ("iou", "chamfer", "emd", "stable", "connected"):
        v = [r[k] for r in rows if r[k] is not None]
        out[k] = float(np.mean(v)) if v else None
    return out


def bench_infer(*, batch: int = 64, count: int = 256, weights=None, second=None, device=None, seed: int = 0,
                workers: int = 1, refine: int = C.REFINE_SLOTS, polish: int = C.POLISH_ROUNDS,
                retry: int = C.RETRY_BLOCKS, settle: bool = True) -> dict:
    """ms per shape of greedy program inference (canvas execution, ``refine``, ``polish``,
    ``retry`` and ``settle`` included) over ``count`` template shapes in batches of
    ``batch``, spread over ``workers`` processes as in :func:`infer_batches` (their
    start-up and one warm-up batch each not timed); ``weights`` and ``second`` as in
    :func:`load_generators`."""
    import time

    from img2prog.data.programs import sample_blocks
    from img2prog.executor.symbolic import execute

    device = torch.device(device or "cpu")
    model = load_generators(weights, second=second, device=device)
    blocks, _ = sample_blocks({"chair": 1, "table": 1}, count, [seed, 7])
    x = execute(torch.from_numpy(blocks).to(device)).unsqueeze(1).float()
    workers = workers if device.type == "cpu" else 1
    search = dict(refine=refine, polish=polish, retry=retry, settle=settle)
    warm, timed = [x[:batch]] * workers, [x[s:s + batch] for s in range(0, count, batch)]

    def clock(run) -> float:  # seconds of the timed batches, after one warm-up batch per worker
        run(warm)
        t0 = time.perf_counter()
        run(timed)
        if device.type == "cuda":
            torch.cuda.synchronize()
        return time.perf_counter() - t0

    threads = torch.get_num_threads()
    if workers == 1:
        dt = clock(lambda xs: [model.infer(b, **search) for b in xs])
    else:  # the pool is idle between warm-up and clock: no timed batch starts early
        with _worker_pool(model, workers, search) as pool:
            dt = clock(lambda xs: [r.get() for r in [pool.apply_async(_infer_task, (b,)) for b in xs]])
    return {"batch": batch, "refine": refine, "polish": polish, "retry": retry, "settle": settle,
            "second": second_of(model), "shapes": count,
            "ms_per_shape": round(1000 * dt / count, 3), "device": str(device), "workers": workers,
            "threads": max(1, threads // workers), "load_average": round(os.getloadavg()[0], 2)}
