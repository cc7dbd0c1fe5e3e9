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


def test_readme_at_most_25_kb():
    size = (ROOT / "README.md").stat().st_size
    assert size <= 25_000, f"README.md is {size} bytes (at most 25,000)"


def test_docs_at_most_60_kb_in_all():
    files = [p for p in (ROOT / "docs").rglob("*") if p.is_file()]
    size = sum(p.stat().st_size for p in files)
    assert size <= 60_000, f"docs/ holds {size} bytes in {len(files)} files (at most 60,000)"


_LINK = re.compile(r"!?\[[^\]]*\]\(\s*<?([^)\s>]+)>?(?:\s+\"[^\"]*\")?\s*\)")


def _relative_links(text: str) -> list[str]:
    """The targets of the Markdown links in ``text`` that name a file: code (fenced blocks,
    inline spans) left out, and so are web links and pure #anchors."""
    text = re.sub(r"^(```|~~~).*?^\1[^\n]*$", "", text, flags=re.S | re.M)
    text = re.sub(r"(`+)(?:(?!\1).)+?\1", "", text, flags=re.S)
    out = []
    for target in _LINK.findall(text):
        if target.startswith("#") or re.match(r"[a-zA-Z][a-zA-Z0-9+.-]*:", target):
            continue  # an anchor in the same file; http(s), mailto and the like
        out.append(target)
    return out


def test_relative_links_point_to_existing_paths():
    pages = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]
    missing = []
    for page in pages:
        for target in _relative_links(page.read_text()):
            path = target.split("#", 1)[0].split("?", 1)[0]
            if not (page.parent / path).exists():
                missing.append(f"{page.relative_to(ROOT)}: {target}")
    assert not missing, "links to missing paths:\n" + "\n".join(missing)


def test_link_finder_reads_what_it_should():
    text = ("[a](docs/x.md) [b](docs/y.md#part) [c](#anchor) [d](https://e.org/f) "
            "`[g](no.md)`\n```text\n[h](no2.md)\n```\n![i](pic.png)")
    assert _relative_links(text) == ["docs/x.md", "docs/y.md#part", "pic.png"]
