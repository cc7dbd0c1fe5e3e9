"""Tests of img2prog.completion.report: summaries, markdown, the self-contained HTML page, files."""
from __future__ import annotations

import base64
from html.parser import HTMLParser

import numpy as np
import pytest

from img2prog.completion.report import report_html, report_markdown, summarize, write_report
from img2prog.core.errors import InputError

KINDS = ("photo", "raw", "completed", "truth")


def _png(seed: int) -> bytes:
    import cv2

    img = np.random.default_rng(seed).integers(0, 256, (6, 5, 3), dtype=np.uint8)
    ok, buf = cv2.imencode(".png", img)
    assert ok
    return buf.tobytes()


def _m(iou, chamfer=None, emd=None, stable=None, connected=None) -> dict:
    return {"iou": iou, "chamfer": chamfer, "emd": emd, "stable": stable, "connected": connected}


def _rows() -> list[dict]:
    return [
        {"name": "a<1>", "category": "chair", "raw": _m(0.2, 0.1, 0.3, True, False),
         "completed": _m(0.5, 0.05, 0.2, True, True), "gain": 0.3, "silhouette_iou": 0.7,
         "program": "for i < 2:\n  draw(\"x\" & y)\n"},
        {"name": "b", "category": "chair", "raw": _m(0.4, None, 0.5, False, None),
         "completed": _m(0.3, 0.2, None, True, True), "gain": -0.1, "silhouette_iou": None,
         "program": ""},
        {"name": "c", "category": "bed", "raw": _m(None), "completed": _m(0.9, 0.3, 0.4, None, False),
         "gain": None, "silhouette_iou": 0.5, "program": "x"},
        {"name": "d | e", "category": "table", "raw": _m(0.6, 0.2, 0.2, True, True),
         "completed": _m(0.6, 0.2, 0.2, True, True), "gain": 0.0, "silhouette_iou": 0.9,
         "program": "y"},
    ]


def _result() -> dict:
    rows = _rows()
    return {"source": "renders/tiny", "kind": "renders", "attribution": "Pix3D (CC BY 4.0) & co",
            **summarize(rows), "inputs": rows}


def _pictures() -> dict:
    pics = {r["name"]: {k: _png(10 * i + j) for j, k in enumerate(KINDS)} for i, r in enumerate(_rows())}
    del pics["c"]["truth"]  # a missing kind: an empty cell
    return pics


def test_summarize_means_none_and_shares():
    s = summarize(_rows())
    assert list(s["categories"]) == ["bed", "chair", "table"]
    chair = s["categories"]["chair"]
    assert chair["count"] == 2
    assert chair["raw"]["iou"] == pytest.approx(0.3)
    assert chair["raw"]["chamfer"] == pytest.approx(0.1)  # None left out of the mean
    assert chair["completed"]["emd"] == pytest.approx(0.2)
    assert chair["raw"]["stable"] == pytest.approx(0.5)
    assert chair["raw"]["connected"] == pytest.approx(0.0)  # one known, False
    assert chair["completed"]["connected"] == pytest.approx(1.0)
    bed = s["categories"]["bed"]
    assert bed["raw"] == {k: None for k in ("iou", "chamfer", "emd", "stable", "connected")}
    assert bed["completed"]["connected"] == 0.0
    overall = s["overall"]
    assert overall["count"] == 4
    assert overall["raw"]["iou"] == pytest.approx(0.4)  # (0.2 + 0.4 + 0.6) / 3
    assert overall["completed"]["iou"] == pytest.approx(0.575)
    assert overall["raw"]["stable"] == pytest.approx(2 / 3)
    assert summarize([])["overall"]["count"] == 0


class _Page(HTMLParser):
    """Rows of the inputs table (their <img> srcs), header cells, and every src/href."""

    def __init__(self):
        super().__init__()
        self.table = None
        self.rows: list[dict] = []
        self.headers: list[dict] = []
        self.links: list[str] = []
        self.in_td = False
        self.td_count = 0

    def handle_starttag(self, tag, attrs):
        a = dict(attrs)
        self.links += [v for k, v in attrs if k in ("src", "href") and v]
        if tag == "table":
            self.table = a.get("id")
        if self.table != "inputs":
            return
        if tag == "th":
            self.headers.append(a)
        elif tag == "tr":
            self.rows.append({"imgs": [], "cells": []})
        elif tag == "td":
            self.in_td = True
            self.rows[-1]["cells"].append("")
        elif tag == "img":
            self.rows[-1]["imgs"].append(a["src"])

    def handle_endtag(self, tag):
        if tag == "td":
            self.in_td = False

    def handle_data(self, data):
        if self.table == "inputs" and self.in_td:
            self.rows[-1]["cells"][-1] += data


def test_report_html_self_contained_and_sortable():
    result, pics = _result(), _pictures()
    page = report_html(result, pics)
    assert "http://" not in page and "https://" not in page
    parser = _Page()
    parser.feed(page)
    assert not any(link.startswith(("http:", "https:", "//")) for link in parser.links)
    rows = [r for r in parser.rows if r["cells"]]
    names = [r["cells"][0] for r in rows]
    assert sorted(names) == sorted(r["name"] for r in result["inputs"])  # one row each, unescaped
    assert names[:2] == ["a<1>", "d | e"] and names[-1] == "c"  # gain descending, unknown last
    for row in rows:
        name = row["cells"][0]
        want = [pics[name][k] for k in KINDS if k in pics[name]]
        assert len(row["imgs"]) == len(want) == (3 if name == "c" else 4)
        for src, data in zip(row["imgs"], want):
            assert src.startswith("data:image/png;base64,")
            assert base64.b64decode(src.split(",", 1)[1]) == data
    sortable = [h for h in parser.headers if h.get("data-type")]
    assert len(sortable) >= 10
    assert all(h.get("onclick") == "sortBy(this)" for h in sortable)
    assert [h.get("aria-sort") for h in sortable].count("descending") == 1
    assert "function sortBy" in page and "<details>" in page
    assert "<script src" not in page and "<link" not in page
    assert "draw(&quot;x&quot; &amp; y)" in page and "a&lt;1&gt;" in page  # escaped text


def test_report_html_rejects_non_png():
    with pytest.raises(InputError):
        report_html(_result(), {"b": {"raw": b"not a png"}})


def test_report_markdown_holds_every_category():
    md = report_markdown(_result())
    for cat in ("bed", "chair", "table", "overall"):
        assert f"| {cat} |" in md or f"| **{cat}** |" in md
    assert "renders/tiny" in md and "Pix3D (CC BY 4.0) & co" in md
    assert "| IoU raw | IoU completed | gain |" in md
    assert "| chair | 2 | 0.300 | 0.400 | +0.100 | 0.100 | 0.125 | 0.400 | 0.200 | 0.500 / 1.000 |" in md
    assert "| bed | 1 | - | 0.900 | - |" in md
    gains, losses = md.split("## Largest gains")[1].split("## Largest losses")
    assert "a<1>" in gains and "| b |" in losses and "d \\| e" not in gains + losses  # zero gain: neither


def test_write_report_writes_both(tmp_path):
    out = tmp_path / "a" / "b"
    write_report(_result(), out, _pictures())
    assert sorted(p.name for p in out.iterdir()) == ["report.html", "report.md"]
    assert (out / "report.md").read_text(encoding="utf-8") == report_markdown(_result())
    assert (out / "report.html").read_text(encoding="utf-8").startswith("<!DOCTYPE html>")
