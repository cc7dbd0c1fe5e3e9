import json
import subprocess
import sys

import pytest
import torch

from img2prog.core import constants as C
from img2prog.core.errors import CheckpointError, ShapeError
from img2prog.data.programs import sample_blocks
from img2prog.executor import execute
from img2prog.losses.program import generator_loss
from img2prog.metrics.shape import iou_batch
from img2prog.models.generator import GeneratorConfig, ProgramGenerator, teacher_canvases
from img2prog.training.checkpoint import load_checkpoint, save_checkpoint
from img2prog.training.generator import PRESETS, train_generator

TINY = GeneratorConfig(grid=16, channels=(4, 4, 8), feature=16, hidden=16, embed=4)


def batch(n, seed=0):
    return torch.from_numpy(sample_blocks({"chair": 1, "table": 1}, n, [seed])[0])


def test_teacher_canvases_are_the_partial_programs():
    b = batch(3)
    canv, live = teacher_canvases(b, size=16)
    assert canv.shape == (3, 10, 16, 16, 16) and live.shape == (3, 10)
    for k in range(10):
        part = b.clone()
        part[:, k:] = 0
        assert torch.equal(canv[:, k], execute(part, size=16))
    n = (b[..., 0, 0] != 0).sum(1)
    assert torch.equal(live.sum(1), torch.clamp(n + 1, max=10))


@pytest.mark.parametrize("B", [1, 2, 5])
def test_shapes_over_batch_sizes(B, device):
    model = ProgramGenerator(TINY).to(device)
    b = batch(B).to(device)
    canv, live = teacher_canvases(b, size=16)
    target = execute(b, size=16).unsqueeze(1).float()
    logits, args = model(target, canv.unsqueeze(2), b, live)
    assert logits.shape == (B, 10, 3, 22) and args.shape == (B, 10, 3, 7, C.ARG_BINS)
    out = model.eval().infer(target, soft=True)
    assert out["blocks"].shape == (B, 10, 3, 8) and out["blocks"].dtype == torch.long
    assert out["probs"].shape == (B, 10, 3, 22) and out["args"].shape == (B, 10, 3, 7)
    assert torch.allclose(out["probs"][:, 0].sum(-1), torch.ones(B, 3, device=device))
    refined = model.infer(target, refine=4)["blocks"]
    assert refined.shape == (B, 10, 3, 8) and refined.dtype == torch.long
    # refinement only ever raises the IoU of the first block's drawing with the target
    first = lambda b: iou_batch(target[:, 0] > 0.5, execute(b[:, :1], size=16))  # noqa: E731
    assert bool((first(refined) >= first(out["blocks"]) - 1e-6).all())
    # polishing then only ever raises the IoU of the whole program's drawing
    polished = model.infer(target, refine=4, polish=2)["blocks"]
    whole = lambda b: iou_batch(target[:, 0] > 0.5, execute(b, size=16))  # noqa: E731
    assert polished.shape == (B, 10, 3, 8) and bool((whole(polished) >= whole(refined) - 1e-6).all())


def test_infer_checks_the_grid():
    with pytest.raises(ShapeError, match=r"target: expected shape \(B, 1, 16, 16, 16\), got \(2, 1, 32, 32, 32\)"):
        ProgramGenerator(TINY).infer(torch.zeros(2, 1, 32, 32, 32))


def test_loss_decreases_on_a_tiny_overfit_set():
    torch.manual_seed(0)
    model = ProgramGenerator(TINY)
    opt = torch.optim.Adam(model.parameters(), lr=1e-2)
    b = batch(4, seed=3)
    canv, live = teacher_canvases(b, size=16)
    target = execute(b, size=16).unsqueeze(1).float()
    losses = []
    for _ in range(60):
        logits, args = model(target, canv.unsqueeze(2), b, live)
        loss, _ = generator_loss(logits, args, b, live)
        opt.zero_grad()
        loss.backward()
        opt.step()
        losses.append(float(loss.detach()))
    assert losses[-1] < 0.3 * losses[0]


def test_two_step_smoke_training_and_resume(tmp_path):
    cfg = PRESETS["tiny"]
    r = train_generator(cfg, tmp_path, progress=False, log=lambda *_: None)
    assert r["steps"] == 2 and (tmp_path / "last.pt").is_file() and (tmp_path / "best.pt").is_file()
    saved = json.loads((tmp_path / "config.json").read_text())
    assert saved["model"]["grid"] == 16
    ck = load_checkpoint(tmp_path / "last.pt", kind="generator")
    assert ck["step"] == 2 and "optim" in ck
    import dataclasses
    msgs = []
    train_generator(dataclasses.replace(cfg, steps=3), tmp_path, resume=True, progress=False, log=msgs.append)
    assert any("resumed" in m and "step 2" in m for m in msgs)
    assert load_checkpoint(tmp_path / "last.pt")["step"] == 3


def test_bad_checkpoints(tmp_path):
    p = tmp_path / "g.pt"
    save_checkpoint(p, kind="generator", model=ProgramGenerator(TINY).state_dict(), config={})
    data = p.read_bytes()
    (tmp_path / "trunc.pt").write_bytes(data[: len(data) // 2])
    with pytest.raises(CheckpointError, match="trunc.pt: not a readable checkpoint"):
        load_checkpoint(tmp_path / "trunc.pt")
    torch.save({"weights": 1}, tmp_path / "foreign.pt")
    with pytest.raises(CheckpointError, match="not an img2prog checkpoint"):
        load_checkpoint(tmp_path / "foreign.pt")
    with pytest.raises(CheckpointError, match="holds a 'generator' checkpoint, expected 'executor'"):
        load_checkpoint(p, kind="executor")
    with pytest.raises(CheckpointError, match="no such checkpoint"):
        load_checkpoint(tmp_path / "none.pt")


def test_int8_checkpoints_round_trip_within_half_a_step(tmp_path):
    from img2prog.training.checkpoint import dequantize_state, quantize_state

    state = ProgramGenerator(TINY).state_dict()
    q, scales = quantize_state(state)
    assert scales and all(q[k].dtype == torch.int8 for k in scales)
    assert all(v.dtype != torch.float32 for v in q.values())  # the rest is fp16
    back = dequantize_state(q, scales)
    for k, v in state.items():
        if k in scales:  # within half a step (the row's largest weight / 127), plus the fp16 scale's rounding
            step = v.reshape(v.shape[0], -1).abs().amax(1) / 127
            err = (back[k] - v).reshape(v.shape[0], -1).abs().amax(1)
            assert torch.all(err <= 0.6 * step), k
    nbytes = sum(v.numel() * v.element_size() for v in [*q.values(), *scales.values()])
    half = sum(v.numel() * (2 if v.is_floating_point() else v.element_size()) for v in state.values())
    assert nbytes < 0.7 * half  # 0.67 here: the tiny network's biases weigh more than a real one's (0.50)
    save_checkpoint(tmp_path / "q.pt", kind="generator", model=state, config={}, int8=True)
    loaded = load_checkpoint(tmp_path / "q.pt")["model"]
    assert set(loaded) == set(state) and "int8_scales" not in load_checkpoint(tmp_path / "q.pt")
    model = ProgramGenerator(TINY)
    from img2prog.training.checkpoint import load_state

    load_state(model, loaded)
    for k in scales:
        assert torch.equal(model.state_dict()[k], back[k].float()), k


def test_ddp_two_processes(tmp_path, free_port):
    cmd = [sys.executable, "-m", "torch.distributed.run", "--nproc_per_node", "2", "--master_port", str(free_port),
           "-m", "img2prog.cli.main", "train", "generator", "--preset", "tiny", "--out", str(tmp_path), "--quiet"]
    r = subprocess.run(cmd, capture_output=True, text=True, timeout=240)
    assert r.returncode == 0, r.stderr[-2000:]
    assert load_checkpoint(tmp_path / "last.pt")["step"] == 2


@pytest.mark.parametrize("labels", ["raw", "canonical"])
def test_training_batches_carry_the_chosen_labels(labels):
    import dataclasses

    from img2prog.training.generator import GeneratorTrainConfig, _GeneratorTask

    cfg = dataclasses.replace(PRESETS["tiny"], labels=labels)
    blocks = _GeneratorTask(cfg, torch.device("cpu")).batch(3, 0)[0]
    want, _ = sample_blocks(cfg.categories, cfg.batch, [cfg.seed, 0, 3], settle=labels == "canonical")
    assert torch.equal(blocks, torch.from_numpy(want))
    other, _ = sample_blocks(cfg.categories, cfg.batch, [cfg.seed, 0, 3], settle=labels != "canonical")
    assert not torch.equal(blocks, torch.from_numpy(other))  # the two label kinds differ here
    assert PRESETS["default"].labels == "raw" and PRESETS["canonical"].labels == "canonical"
    with pytest.raises(ValueError, match="labels: expected 'raw' or 'canonical', got 'sorted'"):
        GeneratorTrainConfig(labels="sorted")


@pytest.mark.parametrize("preset", ["budget", "budget-chairs"])
def test_budget_preset_trains_on_what_the_evaluation_scores(preset):
    import inspect

    from img2prog.data.blocks import DEFAULT_MIX
    from img2prog.training.generator import evaluate_generator

    cfg = PRESETS[preset]
    scored = inspect.signature(evaluate_generator).parameters["categories"].default
    assert set(cfg.categories) == set(scored)
    # chairs at least as often per table as the default mix has them (the budget: that ratio)
    ratio = cfg.categories["chair"] / cfg.categories["table"]
    assert ratio >= DEFAULT_MIX["chair"] / DEFAULT_MIX["table"] - 1e-12
    if preset == "budget":
        assert ratio == pytest.approx(DEFAULT_MIX["chair"] / DEFAULT_MIX["table"])
    _, names = sample_blocks(cfg.categories, 200, [cfg.seed, 0, 0])
    assert set(names) == set(scored)
    assert cfg.model == PRESETS["narrow"].model


def test_warm_start_takes_the_weights_that_fit(tmp_path):
    import dataclasses

    from img2prog.training.checkpoint import load_matching

    cfg = PRESETS["tiny"]
    train_generator(cfg, tmp_path / "a", progress=False, log=lambda *_: None)
    src = load_checkpoint(tmp_path / "a" / "best.pt")["model"]
    other = ProgramGenerator(dataclasses.replace(cfg.model, embed=cfg.model.embed + 2))
    fresh = load_matching(other, tmp_path / "a" / "best.pt", kind="generator")
    assert "token_embed.weight" in fresh and "encoder.stem.0.weight" not in fresh
    torch.testing.assert_close(other.state_dict()["encoder.stem.0.weight"], src["encoder.stem.0.weight"])
    msgs = []
    train_generator(dataclasses.replace(cfg, init=str(tmp_path / "a" / "best.pt")), tmp_path / "b",
                    progress=False, log=msgs.append)
    assert any(m.startswith("warm start from") and m.endswith("new: none") for m in msgs), msgs
    with pytest.raises(CheckpointError, match="holds a 'generator' checkpoint, expected 'executor'"):
        load_matching(other, tmp_path / "a" / "best.pt", kind="executor")


def test_split_stem_matches_the_encoder():
    enc = ProgramGenerator(TINY).encoder.double().eval()
    t = (torch.rand(3, 1, 16, 16, 16) > 0.7).double()
    c = (torch.rand(3, 1, 16, 16, 16) > 0.8).double()
    whole = enc(torch.cat([t, c], 1))
    parts = enc.head(enc.stem_rest(enc.stem_conv(t, 0, 1, bias=True) + enc.stem_conv(c, 1, 2, bias=False)))
    assert torch.allclose(whole, parts, atol=1e-10)


def test_teacher_forcing_encodes_each_live_block_as_encode_does():
    # training splits the stem as inference does; slow reference: the two channels together
    model = ProgramGenerator(TINY).eval()  # eval: a batch norm would hide a constant offset
    b = batch(4)
    canv, live = teacher_canvases(b, size=16)
    target = execute(b, size=16).unsqueeze(1).float()
    seen = []
    model.encoder.body.register_forward_hook(lambda m, i, o: seen.append(o.flatten(1)))
    model(target, canv.unsqueeze(2), b, live)
    bi, ki = live.nonzero(as_tuple=True)
    ref = model.encode(target[bi], canv[bi, ki].unsqueeze(1).float())
    assert len(seen) == 2 and seen[0].shape == (int(live.sum()), TINY.feature)
    assert torch.allclose(seen[0], ref, atol=1e-5)


def test_batched_inference_matches_one_shape_at_a_time():
    # shapes finish at different blocks; the batch decodes only the unfinished ones
    torch.manual_seed(0)
    model = ProgramGenerator(TINY).double().eval()
    target = execute(batch(5, seed=3), size=16).unsqueeze(1).double()
    out = model.infer(target, refine=3, soft=True)
    for i in range(5):
        one = model.infer(target[i:i + 1], refine=3, soft=True)
        assert torch.equal(out["blocks"][i], one["blocks"][0])
        assert torch.allclose(out["probs"][i], one["probs"][0], atol=1e-9)


def test_refine_rows_pick_the_shapes_refined():
    torch.manual_seed(0)
    model = ProgramGenerator(TINY).double().eval()
    target = execute(batch(6, seed=7), size=16).unsqueeze(1).double()
    plain = model.infer(target, refine=0, settle=False)["blocks"]
    refined = model.infer(target, refine=4, settle=False)["blocks"]
    rows = torch.tensor([True, False, True, False, True, False])
    mixed = model.infer(target, refine=4, refine_rows=rows, settle=False)["blocks"]
    assert torch.equal(mixed[rows], refined[rows]) and torch.equal(mixed[~rows], plain[~rows])
    none = model.infer(target, refine=4, refine_rows=torch.zeros(6, dtype=torch.bool), settle=False)["blocks"]
    assert torch.equal(none, plain)
    with pytest.raises(ShapeError, match=r"refine_rows: expected shape \(6\), got \(5,\)"):
        model.infer(target, refine=4, refine_rows=torch.ones(5, dtype=torch.bool))


def test_forced_first_tokens():
    torch.manual_seed(0)
    model = ProgramGenerator(TINY).eval()
    target = execute(batch(6, seed=4), size=16).unsqueeze(1).float()
    force = torch.full((6, 10), -1, dtype=torch.long)
    force[:, 0] = C.ID_TOP_SQUARE
    force[:3, 1] = C.ID_VACANT
    got = model.infer(target, force=force, settle=False)["blocks"]
    assert bool((got[:, 0, 0, 0] == C.ID_TOP_SQUARE).all()) and bool((got[:3, 1:] == 0).all())


def test_extend_keeps_the_given_blocks_and_draws_one_more():
    torch.manual_seed(0)
    model = ProgramGenerator(TINY).eval()
    prefix = batch(4, seed=5)
    n = (prefix[:, :, 0, 0] != C.ID_VACANT).sum(1)
    prefix[0, 1:] = 0  # one block given
    n[0] = 1
    target = execute(batch(4, seed=5), size=16).unsqueeze(1).float()
    got = model.infer(target, settle=False, extend=prefix)["blocks"]
    for i in range(4):
        k = int(n[i])
        assert torch.equal(got[i, :k], prefix[i, :k]), i
        if k < 10:
            assert int(got[i, k, 0, 0]) not in (C.ID_VACANT, C.ID_END), i
    # appending (with polish) only ever raises the IoU of the drawing
    whole = lambda b: iou_batch(target[:, 0] > 0.5, execute(b, size=16))  # noqa: E731
    base = model.infer(target, polish=2, append=False, settle=False)["blocks"]
    more = model.infer(target, polish=2, append=True, settle=False)["blocks"]
    assert bool((whole(more) >= whole(base) - 1e-6).all())


@pytest.mark.parametrize("B", [1, 3])
def test_encoder_head_layers_equal_the_convolutions_they_stand_for(B):
    # slow reference: the coordinates concatenated as channels; the last convolution as one
    from img2prog.models.generator import CoordConv3d, WholeConv3d

    torch.manual_seed(0)
    coord = CoordConv3d(4, 6, 3, 2, 1, size=8).double()
    x = torch.randn(B, 4, 8, 8, 8, dtype=torch.float64, requires_grad=True)
    joined = torch.cat([x, coord.coords.expand(B, -1, -1, -1, -1)], 1)
    ref = torch.nn.functional.conv3d(joined, coord.weight, coord.bias, 2, 1)
    assert coord.coords[0, 0, 0, 0, 0] == -1 and coord.coords[0, 2, 0, 0, -1] == 1
    torch.testing.assert_close(coord(x), ref, rtol=0, atol=1e-12)
    whole = WholeConv3d(6, 5, 4).double()
    y = torch.randn(B, 6, 4, 4, 4, dtype=torch.float64, requires_grad=True)
    out = whole(y)
    assert out.shape == (B, 5, 1, 1, 1)
    torch.testing.assert_close(out, torch.nn.functional.conv3d(y, whole.weight, whole.bias), rtol=0, atol=1e-12)
    assert torch.autograd.gradcheck(lambda a, b: (coord(a), whole(b)), (x[:1], y[:1]))
    assert not [k for k in coord.state_dict() if "coords" in k]  # shipped weights carry no buffer
    with pytest.raises(ShapeError, match=r"CoordConv3d: expected \(B, 4, \(8, 8, 8\)\), got \(1, 5, 8, 8, 8\)"):
        coord(torch.zeros(1, 5, 8, 8, 8, dtype=torch.float64))
    with pytest.raises(ShapeError, match=r"WholeConv3d: expected \(B, 6, \(4, 4, 4\)\), got \(1, 6, 4, 4, 2\)"):
        whole(torch.zeros(1, 6, 4, 4, 2, dtype=torch.float64))


def _slow_input_grad(grad, weight):
    # slow reference: every output voxel o sends W[k]^T grad[o] to input voxel 2 o + k - 1
    B, co, n = grad.shape[:3]
    out = grad.new_zeros(B, weight.shape[1], 2 * n + 2, 2 * n + 2, 2 * n + 2)  # one voxel of padding each side
    for kd in range(3):
        for kh in range(3):
            for kw in range(3):
                part = torch.einsum("bodhw,oi->bidhw", grad, weight[:, :, kd, kh, kw])
                out[:, :, kd:kd + 2 * n:2, kh:kh + 2 * n:2, kw:kw + 2 * n:2] += part
    return out[:, :, 1:-1, 1:-1, 1:-1]


@pytest.mark.parametrize("B, cin, cout, n", [(1, 1, 1, 1), (3, 2, 5, 2), (2, 8, 16, 4)])
def test_strided_conv_input_grad_by_parity(B, cin, cout, n):
    from img2prog.models.generator import strided_conv3d_input_grad

    torch.manual_seed(0)
    grad = torch.randn(B, cout, n, n, n, dtype=torch.float64)
    w = torch.randn(cout, cin, 3, 3, 3, dtype=torch.float64)
    got = strided_conv3d_input_grad(grad, w)
    assert got.shape == (B, cin, 2 * n, 2 * n, 2 * n)
    torch.testing.assert_close(got, _slow_input_grad(grad, w), rtol=0, atol=1e-12)
    # and it is what autograd gives the convolution
    x = torch.zeros(B, cin, 2 * n, 2 * n, 2 * n, dtype=torch.float64, requires_grad=True)
    torch.nn.functional.conv3d(x, w, None, 2, 1).backward(grad)
    torch.testing.assert_close(got, x.grad, rtol=0, atol=1e-12)


@pytest.mark.parametrize("B", [1, 3])
@pytest.mark.parametrize("channels_last", [False, True])
def test_strided_conv_equals_the_convolution_with_its_gradients(B, channels_last):
    from img2prog.models.generator import StridedConv3d, strided_conv3d

    torch.manual_seed(0)
    conv = StridedConv3d(4, 6).double()
    x = torch.randn(B, 4, 8, 8, 8, dtype=torch.float64)
    x = x.contiguous(memory_format=torch.channels_last_3d) if channels_last else x
    x.requires_grad_(True)
    y = conv(x)
    assert type(y.grad_fn).__name__ == "_StridedConv3dBackward"  # the parity gradient is the one used
    ref = torch.nn.functional.conv3d(x, conv.weight, conv.bias, 2, 1)
    torch.testing.assert_close(y, ref, rtol=0, atol=0)
    g = torch.randn_like(y)
    got = torch.autograd.grad(y, (x, conv.weight, conv.bias), g)
    want = torch.autograd.grad(ref, (x, conv.weight, conv.bias), g)
    for a, b in zip(got, want):
        torch.testing.assert_close(a, b, rtol=0, atol=1e-11)
    small = torch.randn(1, 2, 4, 4, 4, dtype=torch.float64, requires_grad=True)
    w = torch.randn(3, 2, 3, 3, 3, dtype=torch.float64, requires_grad=True)
    b = torch.randn(3, dtype=torch.float64, requires_grad=True)
    assert torch.autograd.gradcheck(strided_conv3d, (small, w, b))
    assert torch.autograd.gradcheck(lambda a, v: strided_conv3d(a, v), (small, w))  # no bias
    # the plain convolution where the parity gradient is not used: odd sides, wide layers, no gradient
    odd = torch.randn(1, 2, 5, 5, 5, dtype=torch.float64, requires_grad=True)
    assert type(strided_conv3d(odd, w).grad_fn).__name__ == "ConvolutionBackward0"
    wide = torch.randn(3, C.PHASE_GRAD_MAX_CHANNELS + 1, 3, 3, 3, dtype=torch.float64)
    assert type(strided_conv3d(torch.randn(1, wide.shape[1], 4, 4, 4, dtype=torch.float64, requires_grad=True),
                               wide).grad_fn).__name__ == "ConvolutionBackward0"
    with torch.no_grad():
        torch.testing.assert_close(conv(x), ref, rtol=0, atol=0)


def test_folded_encoder_is_the_encoder_in_eval_mode():
    # slow reference: the encoder itself with its norms in eval mode (running statistics)
    torch.manual_seed(0)
    model = ProgramGenerator(TINY).double()
    with torch.no_grad():  # statistics a training run would have left
        for m in model.encoder.modules():
            if isinstance(m, torch.nn.BatchNorm3d):
                m.running_mean.uniform_(-1, 1), m.running_var.uniform_(0.5, 2), m.weight.uniform_(0.5, 2)
    model.eval()
    enc = model.encoder
    t = (torch.rand(3, 1, 16, 16, 16) > 0.7).double()
    c = (torch.rand(3, 1, 16, 16, 16) > 0.8).double()

    def run(e):
        return e.head(e.stem_rest(e.stem_conv(t, 0, 1, bias=True) + e.stem_conv(c, 1, 2, bias=False)))

    folded = enc.folded()
    assert not any(isinstance(m, torch.nn.BatchNorm3d) for m in folded.modules())
    torch.testing.assert_close(run(folded), run(enc), rtol=0, atol=1e-10)
    assert enc.folded() is folded  # kept while nothing changes
    assert set(model.state_dict()) == set(ProgramGenerator(TINY).state_dict())  # and not saved
    with torch.no_grad():
        enc.stem[1].running_mean.add_(0.5)  # a changed buffer: folded again
    assert enc.folded() is not folded and "_folded" not in enc.folded().__dict__  # no chain of copies
    torch.testing.assert_close(run(enc.folded()), run(enc), rtol=0, atol=1e-10)
    model.load_state_dict(ProgramGenerator(TINY).double().state_dict())
    torch.testing.assert_close(run(enc.folded()), run(enc), rtol=0, atol=1e-10)
