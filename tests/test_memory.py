"""The command's allocator tuning: applied on glibc, left to the user when they set it."""
import ctypes.util
import subprocess
import sys

import pytest

from img2prog.core.memory import keep_freed_memory

_PROBE = "from img2prog.core.memory import keep_freed_memory as k; print(k())"


def _run(env):
    return subprocess.run([sys.executable, "-c", _PROBE], capture_output=True, text=True, env=env).stdout.strip()


def test_respects_the_users_own_thresholds(monkeypatch):
    monkeypatch.setenv("MALLOC_TRIM_THRESHOLD_", "1000")
    assert keep_freed_memory() is False


@pytest.mark.skipif(not ctypes.util.find_library("c"), reason="no C library found")
def test_tunes_glibc_once_per_process():
    import os
    import platform

    env = {k: v for k, v in os.environ.items() if not k.startswith("MALLOC_")}
    expected = "True" if platform.libc_ver()[0] == "glibc" else "False"
    assert _run(env) == expected
