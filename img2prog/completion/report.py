"""The report of ``img2prog compare``: raw vs program-completed voxels, scored against the truth.

The caller builds a result dict (also written as ``compare.json``)::

    {"source": str, "kind": "renders" | "pix3d", "attribution": str | None,
     "overall": {"count": n, "raw": METRICS, "completed": METRICS},
     "categories": {name: {"count": n, "raw": METRICS, "completed": METRICS}},
     "inputs": [{"name", "category", "raw": METRICS, "completed": METRICS,
                 "gain": completed iou - raw iou, "silhouette_iou": float | None,
                 "program": ".prog text", "pictures": {"photo", "raw", "completed", "truth"}}]}

with ``METRICS = {"iou", "chamfer", "emd", "stable", "connected"}``: floats and bools per
input, means and shares in [0, 1] in the summaries; any value may be None.

This module turns it into ``report.md`` (summary, largest gains and losses) and one
self-contained ``report.html`` (no network: pictures embedded as data URIs, inline
CSS/JS, sortable columns).  Only the standard library is used.
"""
from __future__ import annotations

import base64
import html
import math
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any

from img2prog.core.errors import InputError
from img2prog.io.atomic import atomic_write_bytes

__all__ = ["METRICS", "PICTURE_KINDS", "summarize", "report_markdown", "report_html", "write_report"]

METRICS: tuple[str, ...] = ("iou", "chamfer", "emd", "stable", "connected")
"""Metric keys of every raw/completed block."""

PICTURE_KINDS: tuple[str, ...] = ("photo", "raw", "completed", "truth")
"""Picture kinds of every input, in the order of the HTML columns."""

_MEANS = ("iou", "chamfer", "emd")
_SHARES = ("stable", "connected")
_PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
_TOP = 10  # inputs listed under largest gains / losses

_SUMMARY_HEADER = ("category", "inputs", "IoU raw", "IoU completed", "gain", "CD raw", "CD completed",
                   "EMD raw", "EMD completed", "stable raw / completed", "connected raw / completed")


# --------------------------------------------------------------------------- numbers

def _value(x: Any) -> float | None:
    """``x`` as a float, or None for None/NaN (NaN marks a metric that could not be computed)."""
    if x is None:
        return None
    v = float(x)
    return None if math.isnan(v) else v


def _mean(values: Iterable[Any]) -> float | None:
    kept = [v for v in (_value(x) for x in values) if v is not None]
    return sum(kept) / len(kept) if kept else None


def _fmt(x: Any, *, sign: bool = False) -> str:
    v = _value(x)
    if v is None:
        return "-"
    if math.isinf(v):
        return "inf" if v > 0 else "-inf"
    return f"{v:+.3f}" if sign else f"{v:.3f}"


def _flag(x: Any) -> str:
    return "-" if x is None else ("yes" if bool(x) else "no")


def _gain(row: Mapping[str, Any]) -> float | None:
    """The row's gain, else completed IoU - raw IoU where both are known."""
    if row.get("gain") is not None:
        return _value(row["gain"])
    raw, done = _value(_block(row, "raw").get("iou")), _value(_block(row, "completed").get("iou"))
    return None if raw is None or done is None else done - raw


def _block(row: Mapping[str, Any], key: str) -> Mapping[str, Any]:
    return row.get(key) or {}


# --------------------------------------------------------------------------- summary

def _stage_summary(rows: list[Mapping[str, Any]], stage: str) -> dict[str, float | None]:
    blocks = [_block(r, stage) for r in rows]
    out: dict[str, float | None] = {k: _mean(b.get(k) for b in blocks) for k in _MEANS}
    for k in _SHARES:  # bools -> share of True among the inputs where it is known
        out[k] = _mean(None if b.get(k) is None else float(bool(b.get(k))) for b in blocks)
    return out


def _group(rows: list[Mapping[str, Any]]) -> dict[str, Any]:
    return {"count": len(rows), "raw": _stage_summary(rows, "raw"),
            "completed": _stage_summary(rows, "completed")}


def _category(row: Mapping[str, Any]) -> str:
    return str(row.get("category") or "unknown")


def summarize(inputs: list[dict]) -> dict:
    """The ``overall`` and ``categories`` blocks of a result from its per-input rows.

    Means of iou/chamfer/emd and shares of stable/connected are taken over the
    inputs where the value is known (not None, not NaN); a block with none is None.
    Categories are sorted by name.

    Returns:
        ``{"overall": {"count", "raw", "completed"}, "categories": {name: {...}}}``.
    """
    rows = list(inputs)
    by_cat: dict[str, list[Mapping[str, Any]]] = {}
    for row in rows:
        by_cat.setdefault(_category(row), []).append(row)
    return {"overall": _group(rows),
            "categories": {name: _group(by_cat[name]) for name in sorted(by_cat)}}


def _summary_of(result: Mapping[str, Any]) -> tuple[dict, dict]:
    """(overall, categories) of a result; computed from the inputs where the result lacks them."""
    overall, categories = result.get("overall"), result.get("categories")
    if overall is None or categories is None:
        s = summarize(result.get("inputs") or [])
        overall = s["overall"] if overall is None else overall
        categories = s["categories"] if categories is None else categories
    return overall, {k: categories[k] for k in sorted(categories)}


def _summary_cells(name: str, group: Mapping[str, Any]) -> list[str]:
    raw, done = _block(group, "raw"), _block(group, "completed")
    r_iou, d_iou = _value(raw.get("iou")), _value(done.get("iou"))
    # Gain of the means: equal to the mean of the per-input gains when both IoUs are known for all.
    gain = None if r_iou is None or d_iou is None else d_iou - r_iou
    return [name, str(group.get("count", 0)), _fmt(r_iou), _fmt(d_iou), _fmt(gain, sign=True),
            _fmt(raw.get("chamfer")), _fmt(done.get("chamfer")),
            _fmt(raw.get("emd")), _fmt(done.get("emd")),
            f"{_fmt(raw.get('stable'))} / {_fmt(done.get('stable'))}",
            f"{_fmt(raw.get('connected'))} / {_fmt(done.get('connected'))}"]


def _ranked(inputs: list[Mapping[str, Any]]) -> tuple[list, list]:
    """(largest gains, largest losses): the top inputs with a positive / negative gain."""
    scored = [(g, str(r.get("name", "")), r) for r in inputs if (g := _gain(r)) is not None]
    gains = sorted((s for s in scored if s[0] > 0), key=lambda s: (-s[0], s[1]))[:_TOP]
    losses = sorted((s for s in scored if s[0] < 0), key=lambda s: (s[0], s[1]))[:_TOP]
    return gains, losses


def _source_line(result: Mapping[str, Any]) -> tuple[str, str | None]:
    source = str(result.get("source", "?"))
    kind = result.get("kind")
    n = len(result.get("inputs") or [])
    line = f"{source}" + (f" ({kind})" if kind else "") + f", {n} input{'s' if n != 1 else ''}"
    attribution = result.get("attribution")
    return line, (None if attribution is None else str(attribution))


# --------------------------------------------------------------------------- markdown

def _md(text: Any) -> str:
    """Text safe inside a markdown table cell (a bare | would split the cell)."""
    return " ".join(str(text).split()).replace("|", "\\|")


def _md_row(cells: Iterable[str]) -> str:
    return "| " + " | ".join(_md(c) for c in cells) + " |"


def report_markdown(result: dict) -> str:
    """``report.md``: title, source and attribution, the summary table, largest gains and losses."""
    overall, categories = _summary_of(result)
    line, attribution = _source_line(result)
    out = ["# img2prog compare: raw vs program-completed voxels", "",
           f"Source: {line}."]
    if attribution:
        out += ["", f"Attribution: {attribution}"]
    out += ["", "## Summary", "", _md_row(_SUMMARY_HEADER),
            "|" + "|".join(["---"] * 2 + ["---:"] * (len(_SUMMARY_HEADER) - 2)) + "|"]
    out += [_md_row(_summary_cells(name, g)) for name, g in categories.items()]
    out += [_md_row(_summary_cells("**overall**", overall)), "",
            "IoU higher is better; CD (Chamfer distance) and EMD lower is better; "
            "stable / connected are shares of the inputs; gain = IoU completed - IoU raw."]
    gains, losses = _ranked(result.get("inputs") or [])
    for title, ranked in ((f"Largest gains (top {_TOP})", gains), (f"Largest losses (top {_TOP})", losses)):
        out += ["", f"## {title}", ""]
        if not ranked:
            out.append("None.")
            continue
        out += [_md_row(("input", "category", "IoU raw", "IoU completed", "gain")),
                "|---|---|---:|---:|---:|"]
        for g, name, row in ranked:
            out.append(_md_row((name, _category(row), _fmt(_block(row, "raw").get("iou")),
                                _fmt(_block(row, "completed").get("iou")), _fmt(g, sign=True))))
    return "\n".join(out) + "\n"


# --------------------------------------------------------------------------- html

_CSS = """
body{font-family:system-ui,sans-serif;margin:1.5em;color:#222}
table{border-collapse:collapse;margin:1em 0}
th,td{border:1px solid #ccc;padding:3px 6px;vertical-align:top}
td.n{text-align:right;font-variant-numeric:tabular-nums}
th.s{cursor:pointer;background:#eef;user-select:none}
th.s[aria-sort=ascending]::after{content:" \\25B2"}
th.s[aria-sort=descending]::after{content:" \\25BC"}
td.pic img{width:128px;height:auto;display:block}
tfoot td{font-weight:bold}
pre{margin:0;font-size:85%}
"""

# Missing values (empty data-v) always sort last; numbers compare as numbers.
_JS = """
function sortBy(th){
  const tr=th.parentNode, col=[...tr.children].indexOf(th), body=th.closest('table').tBodies[0];
  const dir=th.getAttribute('aria-sort')==='ascending'?'descending':'ascending', num=th.dataset.type==='num';
  const key=r=>r.cells[col].dataset.v;
  const rows=[...body.rows].sort((a,b)=>{
    const x=key(a), y=key(b);
    if(x===''||y==='') return (x==='')-(y==='');
    const p=num?parseFloat(x):x, q=num?parseFloat(y):y;
    const c=num?(p<q?-1:p>q?1:0):p.localeCompare(q);
    return dir==='ascending'?c:-c;});
  for(const h of tr.children) h.removeAttribute('aria-sort');
  th.setAttribute('aria-sort',dir);
  rows.forEach(r=>body.appendChild(r));
}
"""


def _esc(text: Any) -> str:
    return html.escape(str(text), quote=True)


def _num_key(x: Any) -> str:
    """Sort key of a number for the page's script: '' when missing, else text parseFloat reads."""
    v = _value(x)
    if v is None:
        return ""
    if math.isinf(v):
        return "Infinity" if v > 0 else "-Infinity"
    return repr(v)


def _th(label: str, *, kind: str | None = None, sort: str | None = None) -> str:
    """A header cell; sortable ones (``kind`` 'num' or 'text') sort their table when clicked."""
    if kind is None:
        return f"<th>{_esc(label)}</th>"
    extra = f' aria-sort="{sort}"' if sort else ""
    return (f'<th class="s" data-type="{kind}" onclick="sortBy(this)" title="click to sort"{extra}>'
            f"{_esc(label)}</th>")


def _td(text: str, key: str, *, num: bool) -> str:
    cls = ' class="n"' if num else ""
    return f'<td{cls} data-v="{_esc(key)}">{_esc(text)}</td>'


def _summary_html(overall: Mapping[str, Any], categories: Mapping[str, Any]) -> str:
    head = "".join(_th(h, kind="text" if i == 0 else "num") for i, h in enumerate(_SUMMARY_HEADER))

    def row(name: str, group: Mapping[str, Any]) -> str:
        cells = _summary_cells(name, group)
        # Sort keys of the "a / b" share columns: the completed share, what the report is about.
        raw, done = _block(group, "raw"), _block(group, "completed")
        r_iou, d_iou = _value(raw.get("iou")), _value(done.get("iou"))
        keys = [name, _num_key(group.get("count", 0)), _num_key(r_iou), _num_key(d_iou),
                _num_key(None if r_iou is None or d_iou is None else d_iou - r_iou),
                _num_key(raw.get("chamfer")), _num_key(done.get("chamfer")),
                _num_key(raw.get("emd")), _num_key(done.get("emd")),
                _num_key(done.get("stable")), _num_key(done.get("connected"))]
        return "<tr>" + "".join(_td(c, k, num=i > 0) for i, (c, k) in enumerate(zip(cells, keys))) + "</tr>"

    body = "\n".join(row(name, g) for name, g in categories.items())
    return (f'<table id="summary">\n<thead><tr>{head}</tr></thead>\n<tbody>\n{body}\n</tbody>\n'
            f"<tfoot>{row('overall', overall)}</tfoot>\n</table>")


def _png_uri(data: Any, where: str) -> str:
    if not isinstance(data, (bytes, bytearray, memoryview)):
        raise InputError(f"{where}: expected PNG bytes, got {type(data).__name__}")
    data = bytes(data)
    if not data.startswith(_PNG_SIGNATURE):
        raise InputError(f"{where}: not a PNG picture")
    return "data:image/png;base64," + base64.b64encode(data).decode("ascii")


def _input_row(row: Mapping[str, Any], pics: Mapping[str, Any]) -> str:
    name, category = str(row.get("name", "")), _category(row)
    raw, done = _block(row, "raw"), _block(row, "completed")
    cells = [_td(name, name, num=False), _td(category, category, num=False)]
    for kind in PICTURE_KINDS:
        data = pics.get(kind)
        if data is None:
            cells.append('<td class="pic"></td>')  # missing picture: an empty cell
            continue
        uri = _png_uri(data, f"pictures[{name!r}][{kind!r}]")
        cells.append(f'<td class="pic"><img src="{uri}" alt="{_esc(f"{kind} of {name}")}"></td>')
    gain = _gain(row)
    for x, sign in ((raw.get("iou"), False), (done.get("iou"), False), (gain, True),
                    (raw.get("chamfer"), False), (done.get("chamfer"), False),
                    (row.get("silhouette_iou"), False)):
        cells.append(_td(_fmt(x, sign=sign), _num_key(x), num=True))
    for k in _SHARES:
        text = f"{_flag(raw.get(k))} / {_flag(done.get(k))}"
        cells.append(_td(text, text, num=False))
    program = row.get("program")
    if program:
        cells.append(f"<td><details><summary>program</summary><pre>{_esc(program)}</pre></details></td>")
    else:
        cells.append("<td>-</td>")
    return f'<tr data-name="{_esc(name)}">' + "".join(cells) + "</tr>"


def report_html(result: dict, pictures: dict[str, dict[str, bytes]]) -> str:
    """``report.html``: one self-contained page (inline CSS/JS, pictures as data URIs).

    Args:
        result: the compare result (see the module docstring).
        pictures: PNG bytes per input name and kind (photo/raw/completed/truth);
            a missing name or kind is shown as an empty cell.

    Returns:
        The page: a summary table, then one row per input (pictures, scores, program),
        sorted by gain, best first; clicking a column header sorts by that column.

    Raises:
        InputError: a picture that is not PNG bytes.
    """
    overall, categories = _summary_of(result)
    line, attribution = _source_line(result)
    inputs = list(result.get("inputs") or [])
    # Best gain first, unknown gains last, ties by name: the order the gain header claims.
    inputs.sort(key=lambda r: (_gain(r) is None, -(_gain(r) or 0.0), str(r.get("name", ""))))
    head = "".join([_th("name", kind="text"), _th("category", kind="text")]
                   + [_th(k) for k in PICTURE_KINDS]
                   + [_th("IoU raw", kind="num"), _th("IoU completed", kind="num"),
                      _th("gain", kind="num", sort="descending"),
                      _th("CD raw", kind="num"), _th("CD completed", kind="num"),
                      _th("silhouette IoU", kind="num"),
                      _th("stable raw / completed", kind="text"),
                      _th("connected raw / completed", kind="text"), _th("program")])
    rows = "\n".join(_input_row(r, (pictures or {}).get(str(r.get("name", ""))) or {}) for r in inputs)
    title = f"img2prog compare: {result.get('source', '?')}"
    parts = ["<!DOCTYPE html>", '<html lang="en">', "<head>", '<meta charset="utf-8">',
             f"<title>{_esc(title)}</title>", f"<style>{_CSS}</style>", f"<script>{_JS}</script>",
             "</head>", "<body>", "<h1>img2prog compare: raw vs program-completed voxels</h1>",
             f"<p>Source: {_esc(line)}.</p>"]
    if attribution:
        parts.append(f"<p>Attribution: {_esc(attribution)}</p>")
    parts += ["<h2>Summary</h2>", _summary_html(overall, categories),
              "<p>IoU higher is better; CD (Chamfer distance) and EMD lower is better; stable / connected "
              "are shares of the inputs; gain = IoU completed - IoU raw. Click a header to sort.</p>",
              "<h2>Inputs</h2>", f'<table id="inputs">\n<thead><tr>{head}</tr></thead>\n<tbody>\n{rows}\n'
              "</tbody>\n</table>", "</body>", "</html>"]
    return "\n".join(parts) + "\n"


# --------------------------------------------------------------------------- files

def write_report(result: dict, out: Path, pictures: dict[str, dict[str, bytes]]) -> None:
    """Write ``out/report.md`` and ``out/report.html`` (UTF-8), each atomically.

    Raises:
        InputError: ``out`` cannot be written, or a picture is not PNG bytes.
    """
    out = Path(out)
    page = report_html(result, pictures)  # first: a bad picture leaves no half-made report behind
    # Bytes, not text: names and attributions may be non-ASCII whatever the locale says.
    atomic_write_bytes(out / "report.md", report_markdown(result).encode("utf-8"))
    atomic_write_bytes(out / "report.html", page.encode("utf-8"))
