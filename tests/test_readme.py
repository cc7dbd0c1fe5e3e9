"""The README's Python example runs as written (from the repository root)."""
import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def test_readme_python_example_runs(capsys, monkeypatch):
    text = (ROOT / "README.md").read_text()
    block = re.search(r"## Python API\s+```python\n(.*?)```", text, re.S).group(1)
    if not (ROOT.parent / "shared" / "data" / "pix3d").is_dir():
        pytest.skip("../shared/data/pix3d is not here")
    monkeypatch.chdir(ROOT)
    exec(compile(block, "README.md", "exec"), {})
    assert "'iou'" in capsys.readouterr().out


def test_readme_starts_with_the_two_commands():
    lines = (ROOT / "README.md").read_text().splitlines()
    cmds = lines[lines.index("```bash") + 1: lines.index("```bash") + 3]
    assert "img2prog demo" in cmds[0] and cmds[1] == "python -m pytest -q"
    assert cmds[1] in (ROOT / ".ci" / "run").read_text()
