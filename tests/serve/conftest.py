"""Fixtures of the `img2prog serve` tests (helpers in serve_helpers.py)."""
from __future__ import annotations

import pytest
from serve_helpers import running, write_photo_folder

from img2prog.serve import load_session


@pytest.fixture(scope="module")
def template_url():
    with running(load_session(None)) as url:
        yield url


@pytest.fixture
def photo_folder(tmp_path):
    folder = tmp_path / "photo"
    return folder, write_photo_folder(folder)
