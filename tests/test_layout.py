"""The house rules a newcomer relies on: modules stay small enough to read."""
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
MAX_LINES = 800


def test_no_module_over_800_lines():
    long = {str(p.relative_to(ROOT)): n for p in (ROOT / "img2prog").rglob("*.py")
            if (n := len(p.read_text().splitlines())) > MAX_LINES}
    assert not long, f"modules over {MAX_LINES} lines: {long}"
