"""`img2prog export PROGRAM --to scad|obj|glb|json --out FILE`: each format written
from each program file, and bad input -> one line, exit code 2, nothing written."""
import json
import subprocess
import sys

import numpy as np
import pytest

import img2prog
from img2prog.cli.main import main
from img2prog.dsl import to_labels
from img2prog.dsl.jsonio import program_from_json, read_jsonl, write_jsonl

from shared_programs import TABLE  # noqa: E402


@pytest.fixture
def prog(tmp_path):
    p = tmp_path / "table.prog"
    p.write_text(TABLE)
    return p


def run(*args):
    """The command in this process: (exit code, stdout, stderr); argparse's exit too."""
    import contextlib
    import io

    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        try:
            code = main([str(a) for a in args])
        except SystemExit as e:
            code = e.code
    return code, out.getvalue(), err.getvalue()


def _bounds(program) -> np.ndarray:
    """The executor's occupied box [[lo0, lo1, lo2], [hi0, hi1, hi2]] in voxel units."""
    idx = np.argwhere(img2prog.execute(program)[0].numpy())
    return np.stack([idx.min(0), idx.max(0) + 1]).astype(float)


def test_scad(prog, tmp_path):
    out = tmp_path / "table.scad"
    code, stdout, _ = run("export", prog, "--to", "scad", "--out", out)
    assert code == 0 and "table.scad" in stdout
    text = out.read_text()
    assert "top_h = 7;" in text and "for (i1 = [0 : loop_1_n - 1])" in text and "// Leg (Cuboid)" in text
    assert text.startswith("// table.prog, as OpenSCAD")


@pytest.mark.parametrize("fmt", ["obj", "glb"])
def test_mesh_formats_load_with_the_executors_bounds(prog, tmp_path, fmt):
    import trimesh

    out = tmp_path / f"table.{fmt}"
    assert run("export", prog, "--to", fmt, "--out", out)[0] == 0
    mesh = trimesh.load(out, force="mesh")
    assert len(mesh.faces) > 0
    assert np.allclose(mesh.bounds, _bounds(img2prog.parse(TABLE)), atol=1e-6)


def test_parts_mesh(prog, tmp_path):
    import trimesh

    out = tmp_path / "parts.obj"
    assert run("export", prog, "--out", out, "--mesh", "parts")[0] == 0  # the format by the extension
    mesh = trimesh.load(out, force="mesh")
    assert np.allclose(mesh.bounds, _bounds(img2prog.parse(TABLE)))  # boxes only: the same box
    assert len(mesh.faces) == 5 * 12  # five boxes, not their voxels' surface


@pytest.mark.parametrize("ext", ["json", "jsonl"])
def test_json_reads_back_to_the_same_program(prog, tmp_path, ext):
    out = tmp_path / f"table.{ext}"
    assert run("export", prog, "--to", "json", "--out", out)[0] == 0
    want = img2prog.parse(TABLE)
    assert program_from_json(json.loads(out.read_text())) == want
    if ext == "jsonl":
        assert read_jsonl(out)[0][0] == want


def test_program_files_of_every_kind_and_index(tmp_path):
    progs = img2prog.sample("chair", 3, seed=0)
    jsonl = tmp_path / "chairs.jsonl"
    write_jsonl(jsonl, [(p, {"id": i}) for i, p in enumerate(progs)])
    npy = tmp_path / "chairs.npy"
    np.save(npy, np.stack([to_labels(p) for p in progs]))
    for src in (jsonl, npy):
        for index, want in ((None, progs[0]), (2, progs[2])):
            out = tmp_path / f"{src.suffix[1:]}-{index}.json"
            args = ["export", src, "--to", "json", "--out", out] + ([] if index is None else ["--index", index])
            assert run(*args)[0] == 0
            got = program_from_json(json.loads(out.read_text()))
            assert np.array_equal(img2prog.execute(got), img2prog.execute(want))
    meta = json.loads((tmp_path / "jsonl-2.json").read_text())
    assert meta["id"] == 2 and meta["source"] == str(jsonl)


def test_python_entry(tmp_path):
    from img2prog.export import export_program, to_scad

    p = img2prog.parse(TABLE)
    assert img2prog.export.to_scad is to_scad
    assert export_program(p, tmp_path / "t.scad").read_text() == to_scad(p)
    with pytest.raises(TypeError):
        export_program(p, tmp_path / "t.scad", "scad")  # options are keywords


BAD_PROGRAM = "Draw(Top, Rectangle, P=(7, 0, 0), G=(2, 10, 12))\nDraw(Leg, Cubiod, P=(0, 0, 0), G=(1, 1, 1))\n"


@pytest.mark.parametrize("case", ["missing", "malformed", "bad json", "unknown to", "extension", "index", "mesh",
                                  "no extension", "empty"])
def test_bad_input_one_line_exit_2_nothing_written(prog, tmp_path, case):
    src, out, extra, want = prog, tmp_path / "out" / "x.scad", [], None
    if case == "missing":
        src, want = tmp_path / "nope.prog", "nope.prog: no such file"
    elif case == "malformed":
        src, want = tmp_path / "bad.prog", "bad.prog:2:"
        src.write_text(BAD_PROGRAM)
    elif case == "bad json":
        src, want = tmp_path / "bad.jsonl", "bad.jsonl:1:"
        src.write_text('{"program": [{"draw": ["Top", "Square"], "P": [0, 0], "G": [1, 1]}]}\n')
    elif case == "unknown to":
        extra, want = ["--to", "stl"], "invalid choice: 'stl'"
    elif case == "extension":
        extra, want = ["--to", "obj"], "expected a .obj file for obj, got '.scad'"
    elif case == "index":
        extra, want = ["--index", "3"], "--index 3: expected 0..0"
    elif case == "mesh":
        extra, want = ["--mesh", "parts"], "--mesh is an option of --to obj|glb"
    elif case == "no extension":
        out, want = tmp_path / "out" / "x", "unknown export format 'no extension'"
    else:  # a program drawing nothing inside the grid has no mesh
        src, out, want = tmp_path / "empty.prog", tmp_path / "out" / "x.glb", "x.glb: the program draws no voxel"
        src.write_text("Draw(Leg, Cuboid, P=(20, 0, 0), G=(2, 2, 2))\n")
    code, stdout, stderr = run("export", src, "--out", out, *extra)
    assert code == 2
    lines = stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("img2prog export: error: ") and want in lines[0], stderr
    assert "Traceback" not in stderr
    assert not (tmp_path / "out").exists()  # nothing written, not even the folder


def test_command_line_process(prog, tmp_path):
    """The installed entry point, in a fresh process: no traceback on a bad input."""
    r = subprocess.run([sys.executable, "-m", "img2prog.cli.main", "export", str(prog), "--to", "glb",
                        "--out", str(tmp_path / "x.obj")], capture_output=True, text=True, timeout=120)
    assert r.returncode == 2 and r.stderr.count("\n") == 1 and "expected a .glb file" in r.stderr
    assert not (tmp_path / "x.obj").exists()
