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
