"""`img2prog serve`'s HTTP API, against a server in a thread on a free port: the page and
its vendored three.js, execution by the project's executor (mesh bounds = voxel bounds),
errors at line:col, and the sessions of result folders."""
from __future__ import annotations

import io
import json
import re

import numpy as np
import pytest
from serve_helpers import CROP_RGB, TABLE, post_program, request, running, write_photo_folder

import img2prog
from img2prog.core.errors import InputError, ProgramSyntaxError
from img2prog.serve import app as serve_app
from img2prog.serve.app import STATIC, execute_text, static_file, unrolled_count
from img2prog.serve.sources import load_session, summary_crop_box


def _bounds(flat):
    v = np.asarray(flat, float).reshape(-1, 3)
    return v.min(axis=0), v.max(axis=0)


def _voxel_bounds(vox):
    idx = np.argwhere(vox)
    return idx.min(axis=0), idx.max(axis=0) + 1


def test_page_and_vendored_three_are_served(template_url):
    status, headers, body = request(template_url)
    page = body.decode()
    assert status == 200 and headers["Content-Type"].startswith("text/html")
    assert '<script type="importmap">' in page and "/static/app.js" in page and "<textarea" in page
    assert "http://" not in page and "https://" not in page  # nothing from the network
    imports = json.loads(re.search(r'<script type="importmap">(.*?)</script>', page, re.S).group(1))["imports"]
    for url in [imports["three"], "/static/vendor/three/OrbitControls.js", "/static/app.js", "/static/view.js",
                "/static/editor.js", "/static/style.css"]:
        status, headers, body = request(template_url + url.lstrip("/"))
        assert status == 200 and len(body) > 500, url
        if url.endswith(".js"):  # module scripts load only as JavaScript
            assert headers["Content-Type"].startswith("text/javascript"), url
    _, _, core = request(template_url + "static/vendor/three/three.core.js")
    revision = re.search(rb"const REVISION = '(\d+)'", core).group(1).decode()
    version = (STATIC / "vendor" / "three" / "VERSION").read_text()
    assert f"0.{revision}.0" in version and "MIT" in (STATIC / "vendor" / "three" / "LICENSE").read_text()
    for bad in ["static/../app.py", "static/%2e%2e/sources.py", "static/vendor/../../app.py", "nowhere"]:
        assert request(template_url + bad)[0] == 404, bad


def test_static_file_stays_inside_its_root(tmp_path):
    root = tmp_path / "static"
    root.mkdir()
    (root / "a.js").write_text("x")
    (tmp_path / "secret.txt").write_text("s")
    (root / "link.txt").symlink_to(tmp_path / "secret.txt")
    assert static_file(root, "a.js") == (root / "a.js").resolve()
    for rel in ["../secret.txt", "link.txt", "/etc/passwd", "", "a.js\x00", "."]:
        assert static_file(root, rel) is None, rel


def test_execute_draws_what_the_executor_draws(template_url):
    status, out = post_program(template_url, TABLE, voxel_mesh=True)
    assert status == 200
    vox = img2prog.execute(img2prog.parse(TABLE))[0].numpy()
    assert out["voxels"] == int(vox.sum()) and out["primitives"] == 5
    lo, hi = _voxel_bounds(vox)
    assert out["voxel_bounds"] == [lo.tolist(), hi.tolist()]
    mlo, mhi = _bounds(out["vertices"])  # boxes: the part mesh spans exactly the voxels
    assert np.allclose(mlo, lo) and np.allclose(mhi, hi)
    faces = np.asarray(out["faces"]).reshape(-1, 3)
    assert faces.min() >= 0 and faces.max() < len(out["vertices"]) // 3
    assert len(out["face_ids"]) == len(faces) and set(out["face_ids"]) == {1, 2}
    assert out["parts"] == {"1": "Leg Cuboid", "2": "Top Rectangle"}
    vlo, vhi = _bounds(out["voxel_mesh"]["vertices"])  # the executor's own surface
    assert np.allclose(vlo, lo) and np.allclose(vhi, hi)
    assert out["ms"]["total"] > 0


@pytest.mark.parametrize("category", ["chair", "table", "sofa"])
def test_template_meshes_fit_their_voxels(category):
    prog = img2prog.sample(category, 1, seed=0)[0]
    out = execute_text(img2prog.format(prog))
    lo, hi = _voxel_bounds(img2prog.execute(prog)[0].numpy())
    mlo, mhi = _bounds(out["vertices"])  # discs and tilted backs: within a voxel
    assert np.abs(mlo - lo).max() <= 1 and np.abs(mhi - hi).max() <= 1


def test_errors_come_with_line_and_col(template_url):
    text = TABLE.replace("u=(0, 16, 0)", "u=(0, 16, x)")
    status, out = post_program(template_url, text)
    with pytest.raises(ProgramSyntaxError) as err:
        img2prog.parse(text)
    assert status == 422 and out == {"error": err.value.reason, "line": 3, "col": 33}
    assert text.splitlines()[2][32] == "x"
    status, out = post_program(template_url, TABLE.replace("Leg, Cuboid", "Leg, Circle"))
    assert status == 422 and (out["line"], out["col"]) == (4, 5) and "cannot be a Circle" in out["error"]
    status, out = post_program(template_url, TABLE + "EndFor\n")
    assert status == 422 and (out["line"], out["col"]) == (7, 1)
    nest = "For(32, Translation, u=(0, 0, 0))\n" * 3 + "Draw(Leg, Cuboid, P=(0, 0, 0), G=(1, 1, 1))\n" + "EndFor\n" * 3
    status, out = post_program(template_url, nest)  # 32^3 copies: refused, not drawn
    assert status == 422 and out["line"] is None and "32768" in out["error"]
    assert unrolled_count(img2prog.parse(nest)) == 32 ** 3


def test_bad_requests_answer_json(template_url):
    api = template_url + "api/execute"
    assert request(api, b"not json")[0] == 400
    assert request(api, {"txt": TABLE})[0] == 400
    assert request(api, {"text": 3})[0] == 422
    assert request(api, {"text": TABLE}, content_type="text/plain")[0] == 415  # no cross-site form posts
    assert request(api, {"text": "x" * (serve_app.MAX_TEXT + 1)})[0] == 422
    status, out = post_program(template_url, "")  # an empty program draws nothing, fine
    assert status == 200 and out["voxels"] == 0 and out["vertices"] == [] and out["voxel_bounds"] is None


def test_template_session(template_url):
    session = json.loads(request(template_url + "api/session")[2])
    assert session["kind"] == "template" and session["photo"] is None
    names = [p["name"] for p in session["programs"]]
    assert names[0] == "template chair" and "template table" in names
    chair = img2prog.sample("chair", 1, seed=0)[0]
    assert img2prog.parse(session["programs"][0]["text"]) == chair


def test_photo_folder_session(photo_folder):
    from PIL import Image

    folder, raw = photo_folder
    with running(load_session(folder)) as url:
        session = json.loads(request(url + "api/session")[2])
        assert session["kind"] == "photo" and session["title"] == "chair0044"
        assert session["photo"]["crop"] == "/api/image/crop" and session["photo"]["raw"] == "/api/raw"
        assert img2prog.parse(session["programs"][0]["text"]) == img2prog.parse(TABLE)
        status, headers, png = request(url + "api/image/crop")
        crop = np.asarray(Image.open(io.BytesIO(png)))
        assert status == 200 and headers["Content-Type"] == "image/png"
        assert crop.shape == (256, 256, 3) and (crop == CROP_RGB).all()  # the photo's panel, alone
        assert request(url + "api/image/summary")[0] == 200
        assert request(url + "api/image/nothing")[0] == 404
        mesh = json.loads(request(url + "api/raw")[2])
        lo, hi = _voxel_bounds(raw)
        mlo, mhi = _bounds(mesh["vertices"])
        assert mesh["voxels"] == int(raw.sum()) and np.allclose(mlo, lo) and np.allclose(mhi, hi)


def test_summary_crop_box_reads_only_its_layout():
    assert summary_crop_box(8 + 7 * 136, 8 + 18 + 128 + 8) == (8, 26, 136, 154)  # tile 128
    assert summary_crop_box(1856, 100) is None and summary_crop_box(1855, 291) is None


def test_folder_of_programs_and_program_files(tmp_path):
    from img2prog.io.programs import save_programs

    infer = tmp_path / "infer"
    infer.mkdir()
    (infer / "b.prog").write_text(TABLE)
    (infer / "a.prog").write_text("# a comment stays\n" + TABLE)
    (infer / "a.png").write_bytes(b"\x89PNG fake")
    session = load_session(infer)
    assert session.kind == "programs" and [p["name"] for p in session.programs] == ["a", "b"]
    assert session.programs[0]["text"].startswith("# a comment stays") and session.programs[1]["picture"] is None
    assert session.to_json()["programs"][0]["picture"] == "/api/image/p0"
    prog = img2prog.parse(TABLE)
    save_programs(tmp_path / "two.jsonl", [(prog, {"name": "first"}), (prog, {})])
    session = load_session(tmp_path / "two.jsonl")
    assert [p["name"] for p in session.programs] == ["first", "#1"]
    assert load_session(infer / "b.prog").kind == "program"
    only = tmp_path / "only"
    only.mkdir()
    (only / "programs.jsonl").write_text((tmp_path / "two.jsonl").read_text())
    assert len(load_session(only).programs) == 2


def test_bad_inputs_fail_at_start(tmp_path):
    with pytest.raises(InputError, match="no such file or folder"):
        load_session(tmp_path / "missing")
    with pytest.raises(InputError, match="no program.prog"):
        load_session(tmp_path)
    bad = tmp_path / "bad.prog"
    bad.write_text("Draw(Top, Square, P=(0, 0, 0), G=(1, 2))\nDraw(Top, Square, P=(0, 0), G=(1, 2))\n")
    with pytest.raises(ProgramSyntaxError, match=r"bad.prog:2:"):
        load_session(bad)
    folder = tmp_path / "photo"
    write_photo_folder(folder, program="Draw(Top\n")
    with pytest.raises(ProgramSyntaxError, match=r"program.prog:1:"):
        load_session(folder)


def test_every_page_file_is_package_data():
    """An installed package serves the page too: pyproject's package-data names each file."""
    import fnmatch

    tomllib = pytest.importorskip("tomllib")
    root = STATIC.parents[2]
    globs = tomllib.loads((root / "pyproject.toml").read_text())["tool"]["setuptools"]["package-data"]["img2prog"]
    files = [p.relative_to(root / "img2prog").as_posix() for p in STATIC.rglob("*") if p.is_file()]
    assert len(files) >= 9
    missing = [f for f in files if not any(fnmatch.fnmatch(f, g) and f.count("/") == g.count("/") for g in globs)]
    assert not missing, missing


def test_the_edit_benchmark_runs():
    from img2prog.serve.bench import bench_edits, leg_edits

    texts = leg_edits(3)
    assert len(set(texts)) == 3 and all(img2prog.parse(t) for t in texts)
    res = bench_edits(3, warmup=1)  # what it measures is reported, not asserted (no timed tests)
    assert res["edits"] == 3 and set(res["round_trip_ms"]) == {"median", "p95", "max"}
