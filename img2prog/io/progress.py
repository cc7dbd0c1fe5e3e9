"""Progress files of resumable jobs (``infer --resume``, ``evaluate generator --resume``):
one JSON object, rewritten atomically after each unit of work, holding a run key (a hash
of everything that decides the job's output) and what is done so far."""
from __future__ import annotations

import json
import os
from pathlib import Path

from img2prog.core.errors import InputError


def write_progress(path: str | os.PathLike, key: str, **state) -> None:
    """Record ``state`` (JSON-able) under the run key ``key``, atomically."""
    from img2prog.io.atomic import atomic_write_text

    atomic_write_text(path, json.dumps({"key": key, **state}) + "\n")


def read_progress(path: str | os.PathLike, key: str, *, command: str, valid, differs: str) -> dict | None:
    """What a killed ``command`` recorded in ``path`` under the run key ``key`` (None: no
    such file).  ``valid(state)`` checks its form; content that fails it or does not parse,
    or another run's key (``differs`` says what differs: "a run of other inputs"), is an
    :class:`InputError`."""
    path = Path(path)
    if not path.exists():
        return None
    try:
        state = json.loads(path.read_text())
        ok = bool(valid(state))
    except (ValueError, KeyError, TypeError, AttributeError) as e:
        raise InputError(f"{path}: expected the progress file of `{command}`, got unreadable content ({e})")
    if not ok:
        raise InputError(f"{path}: expected the progress file of `{command}`, got other content")
    if state.get("key") != key:
        raise InputError(f"{path}: written by {differs}; run without --resume to start over")
    return state
