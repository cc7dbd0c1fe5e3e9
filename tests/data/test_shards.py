import json

import numpy as np
import pytest

import img2prog.data.shards as shards
from img2prog.core.errors import InputError
from img2prog.data.shards import SampleSetConfig, read_sample_set, write_sample_set


def files(folder):
    return {p.name: p.read_bytes() for p in sorted(folder.iterdir())}


def test_same_seed_same_set_and_layout(tmp_path):
    cfg = SampleSetConfig("table", seed=5, count=7, shard_size=3)
    write_sample_set(tmp_path / "a", cfg, progress=False)
    write_sample_set(tmp_path / "b", cfg, progress=False)
    a = files(tmp_path / "a")
    assert a == files(tmp_path / "b")
    assert sorted(a) == ["index.json", "programs-00000.jsonl", "programs-00001.jsonl", "programs-00002.jsonl",
                         "voxels-00000.npz", "voxels-00001.npz", "voxels-00002.npz"]
    items = list(read_sample_set(tmp_path / "a"))
    assert [m["id"] for _, m, _ in items] == list(range(7))
    assert all(v.shape == (32, 32, 32) and v.dtype == bool and v.any() for _, _, v in items)
    with np.load(tmp_path / "a" / "voxels-00002.npz") as z:
        assert z["ids"].tolist() == [6]


def test_kill_and_resume_gives_the_same_set(tmp_path, monkeypatch):
    cfg = SampleSetConfig("chair", seed=1, count=10, shard_size=3)
    write_sample_set(tmp_path / "clean", cfg, progress=False)

    real = shards.np.savez_compressed
    calls = {"n": 0}

    def dying(*a, **k):  # the job is killed while writing its third shard
        calls["n"] += 1
        if calls["n"] == 3:
            raise KeyboardInterrupt
        return real(*a, **k)

    monkeypatch.setattr(shards.np, "savez_compressed", dying)
    with pytest.raises(KeyboardInterrupt):
        write_sample_set(tmp_path / "killed", cfg, progress=False)
    monkeypatch.setattr(shards.np, "savez_compressed", real)
    assert not any(p.name.endswith(".tmp") or ".tmp" in p.name for p in (tmp_path / "killed").iterdir())
    # a half-finished shard: programs of shard 1 lost, shard 0 intact
    (tmp_path / "killed" / "programs-00001.jsonl").unlink()
    write_sample_set(tmp_path / "killed", cfg, progress=False)
    assert files(tmp_path / "killed") == files(tmp_path / "clean")


def test_growing_a_set_and_refusing_another(tmp_path):
    write_sample_set(tmp_path, SampleSetConfig("bed", seed=0, count=4, shard_size=3), progress=False)
    write_sample_set(tmp_path, SampleSetConfig("bed", seed=0, count=6, shard_size=3), progress=False)
    assert json.loads((tmp_path / "index.json").read_text())["count"] == 6
    assert [m["id"] for _, m, _ in read_sample_set(tmp_path)] == list(range(6))
    with pytest.raises(InputError, match=r"holds a different sample set: seed 0 \(asked 9\)"):
        write_sample_set(tmp_path, SampleSetConfig("bed", seed=9, count=6, shard_size=3), progress=False)
    with pytest.raises(InputError, match="count must be at least 1"):
        write_sample_set(tmp_path / "x", SampleSetConfig("bed", seed=0, count=0), progress=False)
