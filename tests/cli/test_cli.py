"""The img2prog command: every subcommand, and bad input -> one line, exit code 2."""
import json
import subprocess
import sys

import numpy as np
import pytest

from img2prog.cli.main import main
from img2prog.dsl import parse_program, to_labels
from img2prog.io.voxels import load_voxels

from shared_programs import TABLE  # noqa: E402


@pytest.fixture
def prog(tmp_path):
    p = tmp_path / "table.prog"
    p.write_text(TABLE)
    return p


def run_cli(*args):
    """Run the installed command in a fresh process (exit code, stdout, stderr)."""
    r = subprocess.run([sys.executable, "-m", "img2prog.cli.main", *map(str, args)],
                       capture_output=True, text=True, timeout=120)
    return r.returncode, r.stdout, r.stderr


def test_execute_writes_voxels_picture_mesh(prog, tmp_path, capsys):
    out, png, mesh = tmp_path / "t.npz", tmp_path / "t.png", tmp_path / "t.obj"
    assert main(["execute", str(prog), "--out", str(out), "--png", str(png), "--mesh", str(mesh)]) == 0
    v = load_voxels(out)
    assert v.shape == (32, 32, 32) and v[-9:-7].any()
    assert png.stat().st_size > 1000 and mesh.stat().st_size > 1000
    assert "1 program(s)" in capsys.readouterr().out


def test_convert_round_trip(prog, tmp_path):
    for ext in ("jsonl", "npy"):
        assert main(["convert", str(prog), str(tmp_path / f"t.{ext}")]) == 0
        assert main(["convert", str(tmp_path / f"t.{ext}"), str(tmp_path / f"back_{ext}.prog")]) == 0
        assert (tmp_path / f"back_{ext}.prog").read_text() == TABLE
    assert np.array_equal(np.load(tmp_path / "t.npy")[0], to_labels(parse_program(TABLE)))
    assert main(["convert", str(prog), str(tmp_path / "b.npy"), "--form", "blocks"]) == 0
    assert np.load(tmp_path / "b.npy").shape == (1, 10, 3, 8)


def test_show_and_metrics(prog, tmp_path, capsys):
    a = tmp_path / "a.npz"
    main(["execute", str(prog), "--out", str(a)])
    b = tmp_path / "b.npy"
    v = load_voxels(a).copy()
    v[20:, :, :16] = False
    np.save(b, v)
    assert main(["show", str(a), str(b), "--png", str(tmp_path / "s.png")]) == 0
    capsys.readouterr()
    assert main(["metrics", str(a), str(a)]) == 0
    m = json.loads(capsys.readouterr().out)
    assert m["iou"] == 1.0 and m["chamfer"] == 0.0 and m["stable"] and m["connected"]
    assert set(m) == {"iou", "chamfer", "emd", "stable", "connected"}


@pytest.mark.parametrize("grid, message", [
    (np.full((32, 32, 32), np.nan, np.float32), "expected at least one voxel on (>= 0.5, NaN counts as off)"),
    (np.ones((32, 16, 32), bool), "expected a cubic grid (N, N, N), got shape (32, 16, 32)"),
])
def test_show_refuses_grids_it_cannot_draw(grid, message, tmp_path, capsys):
    np.save(tmp_path / "g.npy", grid)
    capsys.readouterr()
    assert main(["show", str(tmp_path / "g.npy"), "--png", str(tmp_path / "s.png")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith("img2prog show: error: ") and message in err, err
    assert not (tmp_path / "s.png").exists()


@pytest.mark.parametrize("args, message", [
    (["execute", "{bad}", "--out", "{tmp}/o.npz"], "bad.prog:2:22: expected an integer, got 'x'"),
    (["execute", "{tmp}/missing.prog", "--out", "{tmp}/o.npz"], "missing.prog: no such file"),
    (["execute", "{good}", "--out", "{good}/o.npz"], "cannot create folder"),
    (["execute", "{good}", "--out", "{tmp}/o.xyz"], "o.xyz"),
    (["convert", "{good}", "{tmp}/o.txt"], "unknown program format '.txt'"),
    (["execute", "{good}", "--out", "{tmp}/o.npz", "--device", "cuda:7"], "device 'cuda:7'"),
    (["show", "{good}", "--png", "{tmp}/s.png"], "good.prog"),
    (["sample", "--category", "sofa-bed", "--count", "2", "--out", "{tmp}/s"], "unknown category 'sofa-bed'"),
    (["execute"], "the following arguments are required"),
    (["infer", "{good}", "--out", "{tmp}/i", "--polish", "-1"], "--polish: expected a count >= 0, got -1"),
    (["bench", "infer", "--refine", "-2"], "--refine: expected a count >= 0, got -2"),
    (["evaluate", "executor", "--polish", "2"], "--polish is an option of `evaluate generator`"),
    (["evaluate", "executor", "--retry", "1"], "--retry is an option of `evaluate generator`"),
    (["infer", "{good}", "--out", "{tmp}/i", "--retry", "-3"], "--retry: expected a count >= 0, got -3"),
    (["infer", "{good}", "--out", "{tmp}/i", "--workers", "-1"], "--workers: expected a count >= 0, got -1"),
    (["bench", "infer", "--workers", "0"], "--workers: expected a count >= 1, got 0"),
    (["evaluate", "executor", "--workers", "2"], "--workers is an option of `evaluate generator`"),
])
def test_bad_input_one_line_exit_2(tmp_path, args, message):
    (tmp_path / "bad.prog").write_text("Draw(Top, Square, P=(7, 0, 0), G=(2, 11))\nDraw(Top, Square, P=(x, 0, 0), G=(2, 11))\n")
    (tmp_path / "good.prog").write_text(TABLE)
    fill = {"bad": tmp_path / "bad.prog", "good": tmp_path / "good.prog", "tmp": tmp_path}
    code, out, err = run_cli(*[a.format(**fill) for a in args])
    if "--device" in args:
        import torch
        if torch.cuda.device_count() > 7:
            pytest.skip("this machine has a cuda:7")
    assert code == 2, err
    assert err.count("\n") == 1 and "Traceback" not in err, err
    assert message in err, err


def test_nothing_written_on_failure(tmp_path):
    out = tmp_path / "o.npz"
    out.write_bytes(b"precious")
    (tmp_path / "bad.prog").write_text("Draw(Top)\n")
    assert run_cli("execute", tmp_path / "bad.prog", "--out", out)[0] == 2
    assert out.read_bytes() == b"precious"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["bad.prog", "o.npz"]
