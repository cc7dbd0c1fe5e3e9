"""`img2prog infer` end to end with a tiny trained generator, and its bad inputs."""
import json
import subprocess
import sys

import numpy as np
import pytest

from img2prog.inference import find_shapes, infer_folder, shipped_weights
from img2prog.training.generator import PRESETS, train_generator


@pytest.fixture(scope="module")
def tiny_weights(tmp_path_factory):
    out = tmp_path_factory.mktemp("gen")
    train_generator(PRESETS["tiny"], out, progress=False, log=lambda *_: None)
    return out / "last.pt"


def test_infer_folder_writes_everything(tmp_path, tiny_weights, pix3d_root):
    from img2prog.data.shards import SampleSetConfig, write_sample_set

    src = tmp_path / "shapes"
    write_sample_set(src, SampleSetConfig("table", seed=0, count=3), progress=False)
    mat = pix3d_root / "model" / "bed" / "IKEA_MALM_2" / "voxel.mat"
    (src / "bed.mat").write_bytes(mat.read_bytes())
    rows = infer_folder(src, tmp_path / "out", weights=tiny_weights, progress=False)
    names = sorted(r["name"] for r in rows)
    assert names == ["bed", "voxels-00000_0000", "voxels-00000_0001", "voxels-00000_0002"]
    for n in names:
        for ext in (".prog", ".npz", ".png"):
            assert (tmp_path / "out" / f"{n}{ext}").is_file()
    m = json.loads((tmp_path / "out" / "metrics.json").read_text())
    assert set(m["shapes"][0]) == {"name", "folder", "iou", "chamfer", "emd", "stable", "connected"}
    assert m["mean"]["shapes"] == 4 and "by_folder" not in m  # all four directly in the folder
    assert len((tmp_path / "out" / "programs.jsonl").read_text().splitlines()) == 4


def test_folders_are_reported_apart(tmp_path, tiny_weights):
    for folder, n in (("chairs", 2), ("tables", 1)):
        (tmp_path / "s" / folder).mkdir(parents=True)
        for i in range(n):
            np.save(tmp_path / "s" / folder / f"{i}.npy", np.zeros((32, 32, 32), bool) | (np.arange(32) < 8 + i))
    rows = infer_folder(tmp_path / "s", tmp_path / "out", weights=tiny_weights, progress=False, pictures=False)
    m = json.loads((tmp_path / "out" / "metrics.json").read_text())
    assert sorted(r["folder"] for r in rows) == ["chairs", "chairs", "tables"]
    assert {k: v["shapes"] for k, v in m["by_folder"].items()} == {"chairs": 2, "tables": 1}
    chair_iou = np.mean([r["iou"] for r in rows if r["folder"] == "chairs"])
    assert abs(m["by_folder"]["chairs"]["iou"] - chair_iou) < 1e-9


def test_infer_folder_workers_give_the_same_programs(tmp_path, tiny_weights):
    from img2prog.data.shards import SampleSetConfig, write_sample_set

    write_sample_set(tmp_path / "s", SampleSetConfig("chair", seed=3, count=5), progress=False)
    texts = []
    for workers in (1, 2):  # 3 batches of 2: both workers get one
        infer_folder(tmp_path / "s", tmp_path / f"w{workers}", weights=tiny_weights, batch_size=2,
                     workers=workers, progress=False, pictures=False)
        texts.append((tmp_path / f"w{workers}" / "programs.jsonl").read_text())
    assert texts[0] == texts[1] and len(texts[0].splitlines()) == 5


def test_infer_batches_checks_workers(tiny_weights):
    from img2prog.core.errors import Img2ProgError
    from img2prog.inference import infer_batches, load_generator

    with pytest.raises(Img2ProgError, match="workers: expected an integer >= 1, got 0"):
        next(infer_batches(load_generator(tiny_weights), [], workers=0))


def test_find_shapes_errors(tmp_path):
    from img2prog.core.errors import InputError

    with pytest.raises(InputError, match="no such file or folder"):
        find_shapes(tmp_path / "nothing")
    with pytest.raises(InputError, match="no shape files"):
        find_shapes(tmp_path)


@pytest.mark.parametrize("setup, message", [
    ("missing", "no such file or folder"),
    ("corrupt", "not a readable checkpoint"),
])
def test_infer_bad_input_one_line(tmp_path, setup, message):
    shape = tmp_path / "s.npy"
    np.save(shape, np.zeros((32, 32, 32), bool))
    weights = tmp_path / "w.pt"
    weights.write_bytes(b"\x00garbage")
    src = tmp_path / "none" if setup == "missing" else shape
    r = subprocess.run([sys.executable, "-m", "img2prog.cli.main", "infer", str(src), "--out", str(tmp_path / "o"),
                        "--weights", str(weights)], capture_output=True, text=True, timeout=120)
    assert r.returncode == 2 and r.stderr.count("\n") == 1 and message in r.stderr, r.stderr


@pytest.mark.skipif(not shipped_weights("generator").is_file(), reason="no shipped generator weights")
def test_shipped_generator_infers_a_template_shape():
    import torch

    from img2prog.data.programs import sample_blocks
    from img2prog.executor import execute
    from img2prog.inference import load_generator
    from img2prog.metrics.shape import iou_batch

    model = load_generator()
    blocks, _ = sample_blocks({"chair": 1, "table": 1}, 8, [424242])
    target = execute(torch.from_numpy(blocks))
    alone = float(iou_batch(target, execute(model.infer(target.unsqueeze(1).float())["blocks"])).mean())
    refined = float(iou_batch(target, execute(model.infer(target.unsqueeze(1).float(), refine=6)["blocks"])).mean())
    polished = model.infer(target.unsqueeze(1).float(), refine=6, polish=4)["blocks"]
    polished = float(iou_batch(target, execute(polished)).mean())
    assert alone >= 0.9 and refined >= 0.97 and polished >= refined  # 5,000 held-out shapes: 0.962, 0.993, 0.998


def test_shipped_generator_infers_an_empty_shape():
    import torch

    from img2prog.inference import load_generator

    # the full search: an empty drawing is exact, and the prior's check must cope with
    # a program of no blocks (it found none to drop)
    target = torch.zeros(2, 1, 32, 32, 32)
    target[1, 0, 8:20, 4:6, 8:20] = 1
    blocks = load_generator().infer(target, refine=6, polish=8, retry=4)["blocks"]
    assert not blocks[0].any() and blocks[1].any()


def test_bench_infer_over_two_workers():
    from img2prog.inference import bench_infer

    res = bench_infer(batch=2, count=4, workers=2, refine=0, polish=0, retry=0)
    assert res["workers"] == 2 and res["threads"] >= 1 and res["shapes"] == 4 and res["ms_per_shape"] > 0


@pytest.mark.skipif(not shipped_weights("generator").is_file(), reason="no shipped generator weights")
def test_shipped_generator_retry_finds_a_missed_part(monkeypatch):
    import torch

    from img2prog.core import constants as C
    from img2prog.data.programs import sample_blocks
    from img2prog.executor import execute
    from img2prog.inference import load_generator
    from img2prog.metrics.shape import iou_batch

    model = load_generator()
    truth = torch.from_numpy(sample_blocks({"chair": 1, "table": 1}, 219, [5])[0][217:])  # two near misses
    target = execute(truth).unsqueeze(1).float()
    # the missed-part step, from IoU 0.95, adds the second shape's part without a retry
    plain = model.infer(target, refine=6, polish=8, sidestep=0, append=False)["blocks"]
    assert float(iou_batch(target[:, 0] > 0, execute(plain))[1]) == 1.0
    monkeypatch.setattr(C, "MISSED_MIN_IOU", 0.98)  # from 0.98 it does not: the retry must
    plain = model.infer(target, refine=6, polish=8, sidestep=0, append=False)["blocks"]
    again = model.infer(target, refine=6, polish=8, retry=4, sidestep=0, append=False)["blocks"]
    before, after = iou_batch(target[:, 0] > 0, execute(plain)), iou_batch(target[:, 0] > 0, execute(again))
    assert bool((before < 1).all()) and bool((after > before).all()) and float(after[1]) == 1.0


@pytest.mark.skipif(not shipped_weights("generator").is_file(), reason="no shipped generator weights")
def test_shipped_generator_retry_decodes_unrefined(monkeypatch):
    # held-out shape 946: refining grows the side panels over the lockers' voxels, which no
    # later edit undoes; the network's own decoding draws the desk exactly
    import torch

    from img2prog.core import constants as C
    from img2prog.inference import load_generator
    from img2prog.search import decoding
    from img2prog.testing import held_out_shape

    model = load_generator()
    truth, target = held_out_shape(946)
    got = model.infer(target, refine=6, polish=8, retry=4)["blocks"]
    assert torch.equal(got, truth)
    # the later steps find it too: every block retried, appending again, the prior's check
    monkeypatch.setattr(C, "RETRY_ALL_MIN_IOU", 2.0)
    monkeypatch.setattr(C, "PRIOR_RECHECK", False)
    monkeypatch.setattr(decoding, "_append_again", lambda model, target, blocks, **kw: blocks)
    assert torch.equal(model.infer(target, refine=6, polish=8, retry=4)["blocks"], truth)
    monkeypatch.setattr(C, "RETRY_UNREFINED", False)
    assert not torch.equal(model.infer(target, refine=6, polish=8, retry=4)["blocks"], truth)


@pytest.mark.skipif(not shipped_weights("generator").is_file(), reason="no shipped generator weights")
def test_shipped_generator_appends_again_after_refits(monkeypatch):
    # held-out shape 1590: a star-based chair missing its pair of bars; decoded on only once
    # its other parts are right does the network add them
    import torch

    from img2prog.executor import execute
    from img2prog.inference import load_generator
    from img2prog.search import decoding
    from img2prog.testing import held_out_shape

    from img2prog.core import constants as C

    model = load_generator()
    truth, target = held_out_shape(1590)
    assert torch.equal(model.infer(target, refine=6, polish=8, retry=4)["blocks"], truth)
    monkeypatch.setattr(decoding, "_append_again", lambda model, target, blocks, **kw: blocks)
    # (the missed-part step from IoU 0.95 adds the bars as well; from 0.98 it does not)
    monkeypatch.setattr(C, "MISSED_MIN_IOU", 0.98)
    got = model.infer(target, refine=6, polish=8, retry=4)["blocks"]
    assert not torch.equal(execute(got), execute(truth))


@pytest.mark.skipif(not shipped_weights("generator").is_file(), reason="no shipped generator weights")
@pytest.mark.parametrize("index,seed", [(2135, 3_000_003), (662, 4_000_003)])
def test_shipped_generator_adds_missed_beams(monkeypatch, index, seed):
    # held-out shape 2135 of the third stream: a chair whose two one-voxel chair beams the
    # network leaves out; the missed-part step adds them as a pair.  662 of the fourth: a
    # pair of bars, missed by a program that fills every block until it is settled
    import torch

    from img2prog.core import constants as C
    from img2prog.executor import execute
    from img2prog.inference import load_generator
    from img2prog.testing import held_out_shape

    from img2prog.search import decoding

    model = load_generator()
    truth, target = held_out_shape(index, seed=seed)
    assert torch.equal(model.infer(target, refine=6, polish=8, retry=4)["blocks"], truth)
    # the first missed-part step alone (the second pass over settled programs is another way)
    monkeypatch.setattr(decoding, "_settled_again", lambda model, target, blocks, **kw: blocks)
    assert torch.equal(model.infer(target, refine=6, polish=8, retry=4)["blocks"], truth)
    monkeypatch.setattr(C, "MISSED_MIN_IOU", 1.1)
    got = model.infer(target, refine=6, polish=8, retry=4)["blocks"]
    assert not torch.equal(execute(got), execute(truth))


@pytest.mark.skipif(not shipped_weights("executor").is_file(), reason="no shipped executor weights")
def test_shipped_neural_executor_draws_held_out_blocks():
    from img2prog.inference import load_neural_executor
    from img2prog.training.executor import evaluate_executor

    model = load_neural_executor()
    assert model.cfg.unroll
    res = evaluate_executor(model, count=200, seed=31337)
    # 30,000 held-out blocks: 0.974 / 0.931 when shipped
    assert res["single"]["iou"] >= 0.93 and res["compound"]["iou"] >= 0.85 and res["empty"]["iou"] == 1.0


@pytest.mark.skipif(not shipped_weights("generator").is_file(), reason="no shipped generator weights")
def test_shipped_generator_evaluation_reports_both_orders():
    from img2prog.inference import load_generator
    from img2prog.training.generator import evaluate_generator

    res = evaluate_generator(load_generator(), count=16, refine=6, polish=8, retry=4)
    assert set(res) == {"all", "table", "chair", "wrong"} and res["all"]["shapes"] == 16
    for key in ("exact", "exact_in_order", "voxel_exact", "token_accuracy", "iou", "labels_settled"):
        assert 0.0 <= res["all"][key] <= 1.0, key
    assert res["all"]["exact"] >= 0.9 and res["all"]["voxel_exact"] >= res["all"]["exact"]


@pytest.mark.skipif(not shipped_weights("generator").is_file(), reason="no shipped generator weights")
def test_shipped_generator_searches_settled_programs_again(monkeypatch):
    # held-out shape 4953 of the third stream: a seat one layer too thick over a support
    # one layer too short, which one edit fixes only once settling has written each as one
    # part; 1326 of the fourth: beams whose loop steps along two axes, straightened when settled
    import torch

    from img2prog.search import settle_programs
    from img2prog.inference import load_generator
    from img2prog.search import decoding
    from img2prog.testing import held_out_shape

    model = load_generator()
    shapes = [held_out_shape(4953, seed=3_000_003), held_out_shape(1326, seed=4_000_003)]
    truth = torch.cat([t for t, _ in shapes])
    target = torch.cat([x for _, x in shapes])
    got = model.infer(target, refine=6, polish=8, retry=4)["blocks"]
    assert torch.equal(got, truth)
    # in the order decoded, then sorted: the same programs (what `evaluate generator` scores)
    unordered = model.infer(target, refine=6, polish=8, retry=4, order=False)["blocks"]
    assert torch.equal(settle_programs(unordered), got)
    monkeypatch.setattr(decoding, "_settled_again", lambda model, target, blocks, **kw: blocks)
    assert not torch.equal(model.infer(target[:1], refine=6, polish=8, retry=4)["blocks"], truth[:1])


@pytest.mark.skipif(not shipped_weights("generator").is_file(), reason="no shipped generator weights")
def test_shipped_generator_rescues_shapes_misread_from_the_start(monkeypatch):
    # held-out shape 3072 of the tenth stream: a chair the network reads as a seat on a
    # base, drawn at IoU 0.76 after every other step; forced to write a support as its
    # second block, it decodes the whole program
    import torch

    from img2prog.core import constants as C
    from img2prog.executor import execute
    from img2prog.inference import load_generator
    from img2prog.metrics.shape import iou_batch
    from img2prog.testing import held_out_shape

    model = load_generator()
    truth, target = held_out_shape(3072, seed=10_000_003)
    assert torch.equal(model.infer(target, refine=6, polish=8, retry=4)["blocks"], truth)
    monkeypatch.setattr(C, "RESCUE_BLOCKS", 0)
    got = model.infer(target, refine=6, polish=8, retry=4)["blocks"]
    assert float(iou_batch(target[:, 0] > 0, execute(got))) < C.RETRY_MIN_IOU


def _killed_after(n: int):
    """A stand-in for `infer_batches` that yields ``n`` batches, then dies as a killed run would."""
    import img2prog.inference as inf

    real = inf.infer_batches

    def infer_batches(model, batches, **kw):
        for i, out in enumerate(real(model, batches, **kw)):
            if i == n:
                raise KeyboardInterrupt
            yield out
    return infer_batches


def _counting(seen: list):
    """A stand-in for `infer_batches` that notes the size of each batch it is given."""
    import img2prog.inference as inf

    real = inf.infer_batches

    def infer_batches(model, batches, **kw):
        def each():
            for x in batches:
                seen.append(len(x))
                yield x
        return real(model, each(), **kw)
    return infer_batches


def test_infer_folder_resumes_a_killed_run(tmp_path, tiny_weights, monkeypatch):
    import img2prog.inference as inf
    from img2prog.data.shards import SampleSetConfig, write_sample_set

    write_sample_set(tmp_path / "s", SampleSetConfig("chair", seed=4, count=5), progress=False)
    kw = dict(weights=tiny_weights, batch_size=2, progress=False, pictures=False)
    infer_folder(tmp_path / "s", tmp_path / "whole", **kw)
    with monkeypatch.context() as m:
        m.setattr(inf, "infer_batches", _killed_after(2))
        with pytest.raises(KeyboardInterrupt):
            infer_folder(tmp_path / "s", tmp_path / "cut", **kw)
    assert not (tmp_path / "cut" / "metrics.json").exists()
    log = (tmp_path / "cut" / inf.PROGRESS_FILE).read_text().splitlines()
    assert len(log) == 3 and json.loads(log[0]).keys() == {"key"}  # the run key, then a line a batch
    assert [json.loads(x)["batch"] for x in log[1:]] == [0, 1]
    with open(tmp_path / "cut" / inf.PROGRESS_FILE, "a") as f:  # a line the kill cut short
        f.write('{"batch": 2, "rows": [{"na')

    seen, said = [], []
    monkeypatch.setattr(inf, "infer_batches", _counting(seen))
    infer_folder(tmp_path / "s", tmp_path / "cut", resume=True, log=said.append, **kw)
    assert seen == [1]  # only the last batch (5 shapes in batches of 2) is inferred again
    assert said == [f"resuming {tmp_path / 'cut'}: 4 of 5 shape(s) done"]
    for f in ("programs.jsonl", "metrics.json"):
        assert (tmp_path / "cut" / f).read_text() == (tmp_path / "whole" / f).read_text()
    log = (tmp_path / "cut" / inf.PROGRESS_FILE).read_text().splitlines()  # the cut line gone, the last batch on
    assert [json.loads(x)["batch"] for x in log[1:]] == [0, 1, 2]


def test_resume_refuses_another_run_and_a_broken_progress_file(tmp_path, tiny_weights):
    from img2prog.core.errors import InputError
    from img2prog.data.shards import SampleSetConfig, write_sample_set
    from img2prog.inference import PROGRESS_FILE

    write_sample_set(tmp_path / "s", SampleSetConfig("table", seed=5, count=2), progress=False)
    kw = dict(weights=tiny_weights, progress=False, pictures=False)
    infer_folder(tmp_path / "s", tmp_path / "o", **kw)
    with pytest.raises(InputError, match="written by a run of other inputs, weights, batch size or search options"):
        infer_folder(tmp_path / "s", tmp_path / "o", resume=True, retry=0, **kw)
    infer_folder(tmp_path / "s", tmp_path / "o", resume=True, **kw)  # the same run: nothing left to do
    head = (tmp_path / "o" / PROGRESS_FILE).read_text().splitlines()[0]  # this run's key: the lines after it are judged
    (tmp_path / "o" / PROGRESS_FILE).write_text(head + '\n{"batch": 0, "rows": [1]\n{"batch": 1}\n')
    with pytest.raises(InputError, match=f"{PROGRESS_FILE}:2: expected the progress log of `img2prog infer`, got "
                                         "unreadable content"):
        infer_folder(tmp_path / "s", tmp_path / "o", resume=True, **kw)
    (tmp_path / "o" / PROGRESS_FILE).write_text(head + '\n{"batch": 0, "rows": []}\n')
    with pytest.raises(InputError, match=f"{PROGRESS_FILE}:2: expected .* got other content"):
        infer_folder(tmp_path / "s", tmp_path / "o", resume=True, **kw)
    (tmp_path / "o" / PROGRESS_FILE).write_text('{"batches": {}}\n')  # no run key
    with pytest.raises(InputError, match=f"{PROGRESS_FILE}:1: expected .* got other content"):
        infer_folder(tmp_path / "s", tmp_path / "o", resume=True, **kw)
    (tmp_path / "o" / PROGRESS_FILE).write_text("")
    with pytest.raises(InputError, match="got an empty file"):
        infer_folder(tmp_path / "s", tmp_path / "o", resume=True, **kw)


def test_infer_cli_resume(tmp_path, tiny_weights):
    shape = tmp_path / "s.npy"
    np.save(shape, np.zeros((32, 32, 32), bool) | (np.arange(32) < 6))
    cmd = [sys.executable, "-m", "img2prog.cli.main", "infer", str(shape), "--out", str(tmp_path / "o"),
           "--weights", str(tiny_weights), "--no-png", "--quiet"]
    assert subprocess.run(cmd, capture_output=True, text=True, timeout=120).returncode == 0
    r = subprocess.run(cmd + ["--resume"], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0 and "resuming" in r.stderr and "1 of 1 shape(s) done" in r.stderr, r.stderr
    r = subprocess.run(cmd + ["--resume", "--polish", "0"], capture_output=True, text=True, timeout=120)
    assert r.returncode == 2 and r.stderr.count("\n") == 1 and "run without --resume" in r.stderr, r.stderr


def test_evaluate_generator_resumes_a_killed_run(tmp_path, tiny_weights, monkeypatch):
    import img2prog.inference as inf
    from img2prog.core.errors import InputError
    from img2prog.training.generator import evaluate_generator

    model = inf.load_generator(tiny_weights)
    kw = dict(count=12, batch=4, refine=2, polish=1)
    whole = evaluate_generator(model, progress_file=tmp_path / "whole", **kw)
    assert json.loads((tmp_path / "whole").read_text())["batches"] == 3
    with monkeypatch.context() as m:
        m.setattr(inf, "infer_batches", _killed_after(2))
        with pytest.raises(KeyboardInterrupt):
            evaluate_generator(model, progress_file=tmp_path / "cut", **kw)
    assert json.loads((tmp_path / "cut").read_text())["batches"] == 2
    seen = []
    with monkeypatch.context() as m:
        m.setattr(inf, "infer_batches", _counting(seen))
        assert evaluate_generator(model, progress_file=tmp_path / "cut", resume=True, **kw) == whole
    assert seen == [4]  # the third batch alone
    with pytest.raises(InputError, match="written by an evaluation of other weights, stream or search options"):
        evaluate_generator(model, progress_file=tmp_path / "cut", resume=True, **{**kw, "polish": 0})
    (tmp_path / "cut").write_text('{"key": 1, "batches": 2, "stats": {"all": {}}}')
    with pytest.raises(InputError, match="expected the progress file of `img2prog evaluate generator`, got other"):
        evaluate_generator(model, progress_file=tmp_path / "cut", resume=True, **kw)


def test_evaluate_generator_lists_the_shapes_it_got_wrong(tiny_weights):
    import img2prog.inference as inf
    from img2prog.data.programs import sample_blocks
    from img2prog.dsl.encoding import from_blocks
    from img2prog.dsl.text import format_program, parse_program
    from img2prog.training.generator import evaluate_generator

    res = evaluate_generator(inf.load_generator(tiny_weights), count=12, batch=4, seed=7)
    wrong, n = res["wrong"], res["all"]["shapes"]
    assert len(wrong) == round((1 - res["all"]["exact"]) * n) > 0  # a 2-step network misses most shapes
    assert sum(not w["voxel_exact"] for w in wrong) == round((1 - res["all"]["voxel_exact"]) * n)
    labels, cats = sample_blocks({"table": 1.0, "chair": 1.0}, n, 7)  # the settled labels, as scored
    assert [w["index"] for w in wrong] == sorted({w["index"] for w in wrong})
    for w in wrong:
        assert w["category"] == cats[w["index"]] and 0.0 <= w["iou"] <= 1.0
        assert w["label"] == format_program(from_blocks(labels[w["index"]]))
        assert w["program"] != w["label"]
        parse_program(w["program"])


def test_evaluate_cli_resume(tmp_path, tiny_weights):
    base = [sys.executable, "-m", "img2prog.cli.main", "evaluate"]
    out = tmp_path / "r.json"
    gen = base + ["generator", "--weights", str(tiny_weights), "--count", "4", "--quiet", "--workers", "1"]
    r = subprocess.run(gen + ["--resume"], capture_output=True, text=True, timeout=120)
    assert r.returncode == 2 and r.stderr.strip() == "img2prog evaluate: error: --resume needs --json PATH: the " \
                                                      "running counts are kept beside it", r.stderr
    r = subprocess.run(gen + ["--json", str(out), "--resume"], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0 and out.is_file() and not (tmp_path / "r.json.progress").exists(), r.stderr
    printed, kept = json.loads(r.stdout), json.loads(out.read_text())
    assert printed["wrong"] == len(kept["wrong"]) == round((1 - kept["all"]["exact"]) * 4)  # the list in the file only
    assert {k: v for k, v in printed.items() if k != "wrong"} == {k: v for k, v in kept.items() if k != "wrong"}
    r = subprocess.run(base + ["executor", "--resume"], capture_output=True, text=True, timeout=120)
    assert r.returncode == 2 and "--resume is an option of `evaluate generator`" in r.stderr, r.stderr
