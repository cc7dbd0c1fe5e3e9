"""Shared fixtures: the device under test (CPU always; CUDA when present) and seeds."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

SHARED = Path(__file__).resolve().parents[1].parent / "shared"
PIX3D = SHARED / "data" / "pix3d"


def _devices():
    out = ["cpu"]
    if torch.cuda.is_available():
        out.append("cuda")
    return out


@pytest.fixture(params=_devices())
def device(request) -> torch.device:
    return torch.device(request.param)


@pytest.fixture(autouse=True)
def _seed():
    torch.manual_seed(0)
    np.random.seed(0)


@pytest.fixture
def pix3d_root() -> Path:
    if not PIX3D.is_dir():
        pytest.skip(f"real data not found at {PIX3D}")
    return PIX3D


TINY_SET_SIZE = 64  # picture side of the tiny rendered set


@pytest.fixture(scope="session")
def rendered(tmp_path_factory) -> Path:
    """A tiny rendered set (chair + table, 2 programs each, 2 views, 64 px, seed 0), made
    once per session for the image-stage tests; skips where offscreen rendering is missing."""
    from img2prog.render.dataset import RenderSetConfig, write_render_set
    from img2prog.render.platform import RenderUnavailableError

    torch.set_num_threads(1)
    root = tmp_path_factory.getbasetemp() / "image-stage-tiny-set"
    try:
        write_render_set(root, RenderSetConfig(("chair", "table"), 2, views=2, size=TINY_SET_SIZE, seed=0),
                         progress=False)
    except RenderUnavailableError as e:
        pytest.skip(f"offscreen rendering is unavailable here: {e}")
    return root


@pytest.fixture
def free_port() -> int:
    """A TCP port nobody listens on now, for torchrun's rendezvous in the DDP tests (a
    fixed one clashes when two test runs share a machine)."""
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture
def one_thread():
    """Small ops: one torch thread is fastest, and far faster than two on a busy machine."""
    n = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(n)
