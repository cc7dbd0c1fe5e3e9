import pytest
import torch

from img2prog.core.errors import Img2ProgError
from img2prog.core.precision import ENV, autocast, bf16_fast


def _dtype(device="cpu", **kw):
    lin = torch.nn.Linear(4, 4)
    with autocast(device, **kw):
        return lin(torch.ones(2, 4)).dtype


def test_cpu_needs_native_bf16(monkeypatch):
    monkeypatch.delenv(ENV, raising=False)
    native = torch.cpu._is_avx512_bf16_supported() or torch.cpu._is_amx_tile_supported()
    assert bf16_fast("cpu") == native
    assert _dtype() == (torch.bfloat16 if native else torch.float32)


@pytest.mark.parametrize("bf16, amx, fast", [(False, False, False), (True, False, True), (False, True, True)])
def test_cpu_flags(monkeypatch, bf16, amx, fast):
    # Plain AVX-512 passes oneDNN's bf16 test but runs bf16 slower than fp32: not fast.
    from img2prog.core import precision

    monkeypatch.delenv(ENV, raising=False)
    monkeypatch.setattr(torch.ops.mkldnn, "_is_mkldnn_bf16_supported", lambda: True, raising=False)
    monkeypatch.setattr(torch.cpu, "_is_avx512_bf16_supported", lambda: bf16)
    monkeypatch.setattr(torch.cpu, "_is_amx_tile_supported", lambda: amx)
    precision._device_bf16.cache_clear()
    try:
        assert bf16_fast("cpu") is fast
    finally:
        precision._device_bf16.cache_clear()


@pytest.mark.parametrize("value, dtype", [("1", torch.bfloat16), ("0", torch.float32)])
def test_forced(monkeypatch, value, dtype):
    monkeypatch.setenv(ENV, value)
    assert bf16_fast(torch.device("cpu")) == (value == "1")
    assert _dtype() == dtype
    assert _dtype(enabled=False) == torch.float32  # disabled stays fp32 whatever the hardware


def test_bad_value(monkeypatch):
    monkeypatch.setenv(ENV, "yes")
    with pytest.raises(Img2ProgError, match=r"IMG2PROG_BF16='yes': expected 0 or 1"):
        bf16_fast("cpu")


@pytest.mark.parametrize("value, dtype", [("1", torch.bfloat16), ("0", torch.float32)])
def test_generator_training_step_runs_in_the_chosen_precision(monkeypatch, value, dtype):
    from img2prog.training.generator import PRESETS, _GeneratorTask

    monkeypatch.setenv(ENV, value)
    task = _GeneratorTask(PRESETS["tiny"], torch.device("cpu"))
    seen = []
    task.model.encoder.body.register_forward_hook(lambda m, i, o: seen.append(o.dtype))
    loss = task.loss(task.model, task.batch(0, 0))
    loss = loss[0] if isinstance(loss, tuple) else loss
    assert seen == [dtype] and torch.isfinite(loss)
