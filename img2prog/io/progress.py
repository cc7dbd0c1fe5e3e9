"""Progress files of resumable jobs: a run key (a hash of everything that decides the
job's output) and what is done so far, as one JSON object rewritten atomically after
each unit of work (``evaluate generator --resume``, ``reconstruct --pix3d --resume``:
small states), or as an append-only log of one line per unit (``infer --resume``: a
record that grows with the input)."""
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


# Append-only logs, for jobs whose record grows with the input (``infer``: every shape's
# row and program): one JSON line per unit of work after a header line holding the run
# key, so that a unit costs one appended line instead of a rewrite of all before it.
def start_log(path: str | os.PathLike, key: str) -> None:
    """A new, empty log under the run key ``key`` (replacing any log at ``path``, atomically)."""
    from img2prog.io.atomic import atomic_write_text

    atomic_write_text(path, json.dumps({"key": key}) + "\n")


def append_log(path: str | os.PathLike, record: dict) -> None:
    """Append one record (JSON-able) to the log at ``path``, flushed to disk: a kill
    loses at most the line being written, which :func:`read_log` drops."""
    with open(path, "a") as f:
        f.write(json.dumps(record) + "\n")
        f.flush()
        os.fsync(f.fileno())


def read_log(path: str | os.PathLike, key: str, *, command: str, valid, differs: str) -> list[dict] | None:
    """The records a killed ``command`` appended to the log at ``path`` under the run key
    ``key`` (None: no such file), as :func:`read_progress` reads a progress file:
    ``valid(record)`` checks each record's form.  A last line without its newline (a
    write the kill cut short) is dropped, and cut from the file so that appending goes
    on from whole lines; any other line that does not parse or fails ``valid``, or
    another run's key, is an :class:`InputError`."""
    path = Path(path)
    if not path.exists():
        return None
    data = path.read_bytes()
    end = data.rfind(b"\n") + 1  # the whole lines
    records = []
    for i, raw in enumerate(data[:end].splitlines()):
        try:
            rec = json.loads(raw)
            ok = isinstance(rec, dict) and (isinstance(rec.get("key"), str) if i == 0 else bool(valid(rec)))
        except (ValueError, KeyError, TypeError, AttributeError) as e:
            raise InputError(f"{path}:{i + 1}: expected the progress log of `{command}`, got unreadable "
                             f"content ({e})")
        if not ok:
            raise InputError(f"{path}:{i + 1}: expected the progress log of `{command}`, got other content")
        if i == 0 and rec["key"] != key:
            raise InputError(f"{path}: written by {differs}; run without --resume to start over")
        records.append(rec)
    if not records:
        raise InputError(f"{path}: expected the progress log of `{command}`, got an empty file")
    if end < len(data):
        with open(path, "r+b") as f:
            f.truncate(end)
    return records[1:]
