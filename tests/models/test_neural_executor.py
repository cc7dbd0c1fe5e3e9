"""The neural program executor: shapes, soft inputs, gradients, merging, training, checkpoints."""
import dataclasses
import json

import numpy as np
import pytest
import torch

from img2prog.core import constants as C
from img2prog.core.errors import CheckpointError, Img2ProgError, ShapeError
from img2prog.data.blocks import (block_kind_names, clean_inputs, is_compound, noisy_inputs,
                                  sample_training_blocks)
from img2prog.executor.symbolic import execute
from img2prog.dsl.encoding import arg_mask
from img2prog.models.neural_executor import NeuralExecutor, NeuralExecutorConfig
from img2prog.training.checkpoint import save_checkpoint
from img2prog.training.executor import (PRESETS, ExecutorTrainConfig, evaluate_executor, load_executor,
                                        train_executor)

TINY = NeuralExecutorConfig(grid=16, embed=8, hidden=16, code=16, channels=(8, 4), factor_hidden=8, anchors=4,
                            disc_anchors=2)


pytestmark = pytest.mark.usefixtures("one_thread")


def tiny_model(device="cpu", dtype=torch.float32, **kw) -> NeuralExecutor:
    return NeuralExecutor(dataclasses.replace(TINY, **kw)).to(device=device, dtype=dtype).eval()


def some_blocks(n=6, seed=0, empty_share=0.0):
    return torch.from_numpy(sample_training_blocks(n, seed, empty_share=empty_share))


# ------------------------------------------------------------------ shapes
@pytest.mark.parametrize("m", [1, 2, 5])
def test_forward_shapes(m, device):
    model = tiny_model(device)
    tok, args = clean_inputs(some_blocks(m).to(device))
    out = model(tok, args)
    assert out.shape == (m, 16, 16, 16) and out.dtype == torch.float32 and out.device.type == device.type
    probs = torch.softmax(torch.randn(m, 3, C.VOCAB_SIZE, device=device), -1)
    assert model(probs, args).shape == (m, 16, 16, 16)


@pytest.mark.parametrize("b", [1, 2, 5])
def test_execute_program_shapes(b, device):
    model = tiny_model(device)
    blocks = some_blocks(b * 3).view(b, 3, 3, 8).to(device)
    tok, args = clean_inputs(blocks)
    with torch.no_grad():
        out = model.execute_program(tok, args)
    assert out.shape == (b, 16, 16, 16)
    assert float(out.min()) >= 0 and float(out.max()) <= 1


def test_grid_32_default_config_shapes():
    model = NeuralExecutor().eval()
    tok, args = clean_inputs(some_blocks(2))
    assert model(tok, args).shape == (2, 32, 32, 32)
    assert sum(p.numel() for p in model.parameters()) < 5_000_000


def test_int_and_one_hot_tokens_agree(device):
    model = tiny_model(device)
    tok, args = clean_inputs(some_blocks(5).to(device))
    onehot = torch.nn.functional.one_hot(tok, C.VOCAB_SIZE).float()
    torch.testing.assert_close(model(tok, args), model(onehot, args), rtol=0, atol=0)
    torch.testing.assert_close(model.execute_program(tok[None], args[None]),
                               model.execute_program(onehot[None], args[None]), rtol=0, atol=0)


def test_bf16_autocast_runs():
    model = tiny_model()
    tok, args = clean_inputs(some_blocks(3))
    with torch.autocast("cpu", dtype=torch.bfloat16):
        out = model(tok, args)
    assert out.shape == (3, 16, 16, 16) and torch.isfinite(out.float()).all()


@pytest.mark.parametrize("tokens, args, msg", [
    (torch.zeros(2, 4, dtype=torch.long), torch.zeros(2, 3, 7), r"tokens \(IDs\): expected shape \(M, 3\), got \(2, 4\)"),
    (torch.zeros(2, 3, 21), torch.zeros(2, 3, 7), r"tokens \(probabilities\): expected shape \(M, 3, 22\), got \(2, 3, 21\)"),
    (torch.zeros(2, 3, dtype=torch.long), torch.zeros(2, 3, 6), r"args: expected shape \(M, 3, 7\), got \(2, 3, 6\)"),
    (torch.zeros(2, 3, dtype=torch.long), torch.zeros(3, 3, 7), r"expected the same leading dims"),
    (torch.full((2, 3), 22, dtype=torch.long), torch.zeros(2, 3, 7), r"expected values in \[0, 21\], got \[22, 22\]"),
    (torch.zeros(2, 3, dtype=torch.long), torch.zeros(2, 3, 7, dtype=torch.long), r"args: expected a float tensor"),
    (torch.zeros(2, 3, dtype=torch.bool), torch.zeros(2, 3, 7), r"tokens: expected int IDs or float probabilities"),
])
def test_forward_shape_errors(tokens, args, msg):
    with pytest.raises(ShapeError, match=msg):
        tiny_model()(tokens, args)


def test_execute_program_shape_errors():
    model = tiny_model()
    with pytest.raises(ShapeError, match=r"tokens \(IDs\): expected shape \(B, K, 3\), got \(4, 3\)"):
        model.execute_program(torch.zeros(4, 3, dtype=torch.long), torch.zeros(4, 3, 7))
    with pytest.raises(ShapeError, match=r"args: expected shape \(B, K, 3, 7\), got \(1, 4, 3, 8\)"):
        model.execute_program(torch.zeros(1, 4, 3, dtype=torch.long), torch.zeros(1, 4, 3, 8))


def test_bad_config():
    with pytest.raises(Img2ProgError, match="grid 16 needs 2 decoder widths, got 3"):
        NeuralExecutor(NeuralExecutorConfig(grid=16, channels=(8, 8, 8)))
    with pytest.raises(Img2ProgError, match="got 20"):
        NeuralExecutor(NeuralExecutorConfig(grid=20))
    cfg = NeuralExecutorConfig()
    assert NeuralExecutorConfig.from_dict(json.loads(json.dumps(cfg.to_dict()))) == cfg


# ------------------------------------------------------------------ gradients
def test_gradcheck_float64():
    torch.manual_seed(0)
    model = NeuralExecutor(NeuralExecutorConfig(grid=8, embed=4, hidden=6, code=6, channels=(3,))).double().eval()
    args = (torch.randn(2, 3, 7, dtype=torch.float64) * 4).requires_grad_()
    probs = torch.softmax(torch.randn(2, 3, C.VOCAB_SIZE, dtype=torch.float64), -1).requires_grad_()
    pick = torch.randperm(8 ** 3)[:24]  # a few voxels: the analytical Jacobian costs one backward per output
    assert torch.autograd.gradcheck(lambda p, a: model(p, a).flatten(1)[:, pick], (probs, args),
                                    eps=1e-6, atol=1e-5)
    # programs: 1 x 2 blocks merged by max (ties have probability zero with random inputs)
    assert torch.autograd.gradcheck(lambda p, a: model.execute_program(p, a).flatten(1)[:, pick],
                                    (probs[None], args[None]), eps=1e-6, atol=1e-5)
    assert torch.autograd.gradcheck(lambda p, a: model.execute_program(p, a), (probs[None], args[None]),
                                    eps=1e-6, atol=1e-5, fast_mode=True)


def test_execute_program_backprops_into_soft_inputs():
    model = tiny_model()
    tok, args = clean_inputs(some_blocks(4).view(2, 2, 3, 8))
    probs = torch.nn.functional.one_hot(tok, C.VOCAB_SIZE).float().requires_grad_()
    args = args.requires_grad_()
    model.execute_program(probs, args).sum().backward()
    assert probs.grad.abs().sum() > 0 and args.grad.abs().sum() > 0


# ------------------------------------------------------------------ merging
def test_vacant_blocks_merge_by_max(device):
    model = tiny_model(device)
    blocks = some_blocks(3)
    blocks = torch.cat([blocks, torch.zeros(1, 3, 8, dtype=torch.long)]).to(device)  # + a vacant block
    tok, args = clean_inputs(blocks)
    each = torch.sigmoid(model(tok, args))  # (4, N, N, N)
    merged = model.execute_program(tok[None], args[None])[0]
    torch.testing.assert_close(merged, each.amax(0))
    for k in range(4):
        assert bool((merged >= each[k] - 1e-6).all())
    # the order of blocks does not matter
    perm = torch.tensor([3, 1, 0, 2], device=device)
    torch.testing.assert_close(model.execute_program(tok[perm][None], args[perm][None])[0], merged)


# ------------------------------------------------------------------ data
def test_training_blocks_deterministic_and_valid():
    a = sample_training_blocks(40, [3, 1], empty_share=0.25)
    b = sample_training_blocks(40, [3, 1], empty_share=0.25)
    assert a.shape == (40, 3, 8) and a.dtype == np.int64
    np.testing.assert_array_equal(a, b)
    names = block_kind_names(a)
    assert set(names) <= {"empty", "single", "compound"}
    assert 2 <= (names == "empty").sum() <= 20
    assert not a[names == "empty"].any()
    assert (is_compound(a) == (names == "compound")).all()
    c = sample_training_blocks(40, [3, 1], empty_share=0.25, per_program=4, jitter=0.5)
    assert set(block_kind_names(c)) <= {"empty", "single", "compound"}
    with pytest.raises(Img2ProgError, match="empty_share"):
        sample_training_blocks(4, 0, empty_share=1.5)


def test_is_compound():
    b = np.zeros((4, 3, 8), dtype=np.int64)
    b[0, 0, 0] = C.ID_LEG_CUBOID
    b[1, :2, 0] = [C.ID_TRANSLATE, C.ID_LEG_CUBOID]
    b[2, :, 0] = [C.ID_TRANSLATE, C.ID_TRANSLATE, C.ID_LEG_CUBOID]
    b[3, :2, 0] = [C.ID_ROTATE, C.ID_LINE]
    assert is_compound(b).tolist() == [False, True, True, True]
    assert block_kind_names(np.zeros((1, 3, 8))).tolist() == ["empty"]
    with pytest.raises(ShapeError):
        is_compound(np.zeros((4, 8)))


def test_noisy_inputs():
    blocks = sample_training_blocks(64, 5, empty_share=0.2)
    probs, args = noisy_inputs(blocks, np.random.default_rng(0))
    tok, clean = clean_inputs(blocks)
    assert probs.shape == (64, 3, 22) and args.shape == (64, 3, 7)
    torch.testing.assert_close(probs.sum(-1), torch.ones(64, 3))
    top = probs.gather(-1, tok[..., None])[..., 0]
    assert float(top.min()) >= 0.7 - 1e-6 and float(top.max()) <= 1.0
    assert (probs.argmax(-1) == tok).all()
    used = arg_mask(tok)
    d = (args - clean).abs()
    assert float(d[used].max()) <= 0.3 + 1e-6 and float(d[used].max()) > 0
    assert float(d[~used].max()) == 0
    assert (args.round() == clean).all()  # the noise never changes the block drawn
    p2, a2 = noisy_inputs(blocks, 7)
    p3, a3 = noisy_inputs(blocks, 7)
    assert torch.equal(p2, p3) and torch.equal(a2, a3)


# ------------------------------------------------------------------ training
def test_smoke_train_and_resume(tmp_path):
    out = tmp_path / "run"
    logs = []
    res = train_executor(PRESETS["tiny"], out, progress=False, log=logs.append)
    assert res["steps"] == 2 and (out / "last.pt").is_file() and (out / "best.pt").is_file()
    assert json.loads((out / "config.json").read_text())["model"]["grid"] == 16
    lines = [json.loads(x) for x in (out / "log.jsonl").read_text().splitlines()]
    assert lines[-1]["step"] == 2 and set(lines[-1]) >= {"single", "compound", "empty", "all"}
    cfg3 = dataclasses.replace(PRESETS["tiny"], steps=3)
    res = train_executor(cfg3, out, resume=True, progress=False, log=logs.append)
    assert any("resumed" in x and "step 2" in x for x in logs)
    assert res["steps"] == 3
    assert torch.load(out / "last.pt", weights_only=True)["step"] == 3
    other = dataclasses.replace(cfg3, model=dataclasses.replace(cfg3.model, hidden=8))
    with pytest.raises(CheckpointError, match="another architecture"):
        train_executor(other, out, resume=True, progress=False, log=logs.append)


def test_tiny_overfit_loss_halves():
    from img2prog.losses.program import weighted_voxel_bce

    torch.manual_seed(0)
    model = NeuralExecutor(TINY)
    blocks = some_blocks(8, seed=11)
    target = execute(blocks[:, None], size=16)
    tok, args = clean_inputs(blocks)
    opt = torch.optim.Adam(model.parameters(), lr=1e-2)
    losses = []
    for _ in range(60):
        loss = weighted_voxel_bce(model(tok, args), target)
        opt.zero_grad()
        loss.backward()
        opt.step()
        losses.append(float(loss.detach()))
    assert losses[-1] < 0.5 * losses[0], (losses[0], losses[-1])


def test_evaluate_executor_keys():
    model = tiny_model()
    m = evaluate_executor(model, count=24, seed=3, empty_share=0.3)
    assert set(m) >= {"single", "compound", "empty", "all"}
    assert m["single"]["blocks"] + m["compound"]["blocks"] + m["empty"]["blocks"] == 24
    for k in ("single", "compound", "all"):
        assert m[k]["iou"] is None or 0.0 <= m[k]["iou"] <= 1.0
    assert not model.training


# ------------------------------------------------------------------ checkpoints
def test_checkpoint_round_trip(tmp_path):
    model = tiny_model()
    cfg = ExecutorTrainConfig(model=TINY)
    save_checkpoint(tmp_path / "e.pt", kind="executor", model=model.state_dict(), config=cfg.to_dict())
    back = load_executor(tmp_path / "e.pt")
    assert back.cfg == TINY and not back.training
    tok, args = clean_inputs(some_blocks(3))
    torch.testing.assert_close(back(tok, args), model(tok, args))
    assert ExecutorTrainConfig.from_dict(json.loads(json.dumps(cfg.to_dict()))) == cfg


def test_corrupt_and_foreign_checkpoints(tmp_path):
    model = tiny_model()
    cfg = ExecutorTrainConfig(model=TINY).to_dict()
    good = tmp_path / "e.pt"
    save_checkpoint(good, kind="executor", model=model.state_dict(), config=cfg)
    bad = tmp_path / "bad.pt"
    bad.write_bytes(good.read_bytes()[:200])
    with pytest.raises(CheckpointError, match="not a readable checkpoint"):
        load_executor(bad)
    gen = tmp_path / "gen.pt"
    save_checkpoint(gen, kind="generator", model=model.state_dict(), config=cfg)
    with pytest.raises(CheckpointError, match="expected 'executor'"):
        load_executor(gen)
    other = tmp_path / "other.pt"
    save_checkpoint(other, kind="executor", model=model.state_dict(),
                    config=ExecutorTrainConfig(model=dataclasses.replace(TINY, hidden=8)).to_dict())
    with pytest.raises(CheckpointError, match="weight"):
        load_executor(other)
    (tmp_path / "cfg.pt").write_bytes(b"")
    save_checkpoint(tmp_path / "cfg.pt", kind="executor", model=model.state_dict(), config={"nonsense": 1})
    with pytest.raises(CheckpointError, match="config"):
        load_executor(tmp_path / "cfg.pt")


# ------------------------------------------------------------------ loops
def test_unroll_inputs_matches_the_symbolic_unrolling():
    from img2prog.executor.symbolic import unroll_blocks
    from img2prog.models.neural_executor import unroll_inputs

    blocks = some_blocks(400, seed=4, empty_share=0.1)
    tok, args = clean_inputs(blocks)
    cp, ca, owner = unroll_inputs(torch.nn.functional.one_hot(tok, C.VOCAB_SIZE).float(), args)
    assert torch.equal(torch.bincount(owner, minlength=len(blocks)).clamp(max=1), torch.ones(len(blocks)).long())
    mine = torch.cat([cp.argmax(-1, keepdim=True), ca.round().long()], 1)
    ref = unroll_blocks(blocks[:, None])  # (M, P, 8), padded with ID 0
    for m in range(len(blocks)):
        want = ref[m][ref[m, :, 0] != 0].clone()
        want[want[:, 0] == C.ID_BASE_LINE, 6] %= 4  # the arm's direction, read mod 4
        got = mine[owner == m]
        got = got[got[:, 0] != 0]
        assert torch.equal(got, want), (m, blocks[m])
    assert (block_kind_names(blocks) == "compound").sum() > 100 and len(owner) > len(blocks)


def test_a_nested_loop_run_zero_times_draws_nothing():
    """An inner loop count that rounds to 0 (soft arguments, as guided adaptation feeds
    them) gives one vacant copy, not a division by zero."""
    from img2prog.models.neural_executor import unroll_inputs

    block = torch.zeros(2, 3, 8, dtype=torch.long)
    block[:, 0] = torch.tensor([C.ID_TRANSLATE, 2, 0, 4, 0, 0, 0, 0])
    block[:, 1] = torch.tensor([C.ID_TRANSLATE, 2, 0, 0, 4, 0, 0, 0])
    block[:, 2] = torch.tensor([C.ID_LEG_CUBOID, -16, -8, -8, 10, 2, 2, 0])
    tok, args = clean_inputs(block)
    args[0, 1, 0] = 0.3  # rounds to 0
    cp, ca, owner = unroll_inputs(torch.nn.functional.one_hot(tok, C.VOCAB_SIZE).float(), args)
    assert owner.tolist() == [0, 1, 1, 1, 1]
    assert cp[0].argmax() == 0 and not ca[0].any() and (cp[1:].argmax(-1) == C.ID_LEG_CUBOID).all()


def test_a_loop_is_the_max_of_its_copies():
    model = tiny_model()
    block = torch.zeros(1, 3, 8, dtype=torch.long)
    block[0, 0] = torch.tensor([C.ID_TRANSLATE, 3, 0, 4, 2, 0, 0, 0])
    block[0, 1] = torch.tensor([C.ID_LEG_CUBOID, -16, -8, -8, 10, 2, 2, 0])
    copies = torch.zeros(3, 3, 8, dtype=torch.long)
    for k in range(3):
        copies[k, 0] = torch.tensor([C.ID_LEG_CUBOID, -16, -8 + 4 * k, -8 + 2 * k, 10, 2, 2, 0])
    torch.testing.assert_close(model(*clean_inputs(block))[0], model(*clean_inputs(copies)).amax(0))
    # the offsets are differentiable, the loop count is not
    tok, args = clean_inputs(block)
    args.requires_grad_()
    model(tok, args).sum().backward()
    assert args.grad[0, 0, 1:4].abs().sum() > 0 and args.grad[0, 0, 0] == 0


def test_executors_saved_before_unrolling_load_as_they_were():
    d = TINY.to_dict()
    del d["unroll"]
    assert NeuralExecutorConfig.from_dict(d).unroll is False and TINY.unroll is True
