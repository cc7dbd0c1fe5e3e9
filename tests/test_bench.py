import pytest

from img2prog.bench import bench_train
from img2prog.core.errors import Img2ProgError
from img2prog.core.precision import ENV


@pytest.mark.parametrize("what", ["generator", "executor"])
def test_bench_train_times_the_default_config(monkeypatch, what):
    monkeypatch.setenv(ENV, "0")
    res = bench_train(what=what, steps=2, batch=2)
    assert res["what"] == what and res["batch"] == 2 and res["bf16"] is False
    assert len(res["s_per_step_each"]) == 2 and res["s_per_step"] > 0
    assert res["cpu_hours_per_1000_steps"] == pytest.approx(res["s_per_step"] * res["threads"] / 3.6, abs=1e-3)


def test_bench_train_times_the_preset_asked_for(monkeypatch):
    monkeypatch.setenv(ENV, "0")
    res = bench_train(what="generator", steps=1, preset="tiny")
    assert res["preset"] == "tiny" and res["batch"] == 4  # the tiny preset's batch


@pytest.mark.parametrize("kw, msg", [({"what": "sketch"}, "expected generator or executor, got 'sketch'"),
                                     ({"steps": 0}, "expected at least 1 step, got 0"),
                                     ({"preset": "wide"}, "unknown preset 'wide': expected one of default, ")])
def test_bench_train_bad_options(kw, msg):
    with pytest.raises(Img2ProgError, match=msg):
        bench_train(**kw)


def test_bench_executor_reports_warm_cold_and_object_rates():
    from img2prog.bench import bench_executor

    out = bench_executor(count=6, batch_sizes=(1, 3), size=16, seconds=0.01)
    assert set(out["shapes_per_s"]) == {f"{k}_{b}" for k in ("blocks_batch", "programs_batch") for b in (1, 3)} | {
        "blocks_batch_1_cold", "blocks_batch_3_cold"}
    assert all(v > 0 for v in out["shapes_per_s"].values())


def test_bench_serve_times_edits_through_the_cli(capsys):
    import json

    from img2prog.cli.main import main

    assert main(["bench", "serve", "--count", "3"]) == 0
    res = json.loads(capsys.readouterr().out)
    assert res["edits"] == 3 and 0 < res["round_trip_ms"]["median"] <= res["round_trip_ms"]["max"]
    assert res["response_bytes_median"] > 0
