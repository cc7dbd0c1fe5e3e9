// The program editor: a plain textarea with line numbers, and an error marked where the
// parser put it (line, column) on a backdrop drawn behind the text in the same font.
// Pure text helpers first (exported for reuse), then the Editor that wires the DOM.

/** 1-based {line, col} of a character index in `text`. */
export function lineCol(text, index) {
  const before = text.slice(0, index);
  const line = before.split('\n').length;
  return { line, col: index - before.lastIndexOf('\n') };
}

/** The integer token (optional sign, digits) at or just before `caret`, as
 *  {start, end, value}, or null when the caret is not on one. */
export function numberAt(text, caret) {
  const re = /(?<![A-Za-z_0-9])[+-]?\d+/g;  // not the digit of a name such as a0
  let m;
  while ((m = re.exec(text)) !== null) {
    const start = m.index, end = start + m[0].length;
    if (start > caret) break;
    if (caret <= end) return { start, end, value: parseInt(m[0], 10) };
  }
  return null;
}

/** `text` with the number at `caret` changed by `delta` -> {text, start, end}, or null. */
export function stepNumber(text, caret, delta) {
  const n = numberAt(text, caret);
  if (!n) return null;
  let s = String(n.value + delta);
  if (text[n.start] === '+' && n.value + delta >= 0) s = '+' + s;  // keep a written plus
  return { text: text.slice(0, n.start) + s + text.slice(n.end), start: n.start, end: n.start + s.length };
}

export function escapeHtml(s) {
  return s.replace(/&/g, '&amp;').replace(/</g, '&lt;').replace(/>/g, '&gt;');
}

/** The backdrop's HTML: the text (drawn transparent) with the error's line shaded, its
 *  column underlined and the message after the line's end. */
export function backdropHtml(text, error) {
  const lines = text.split('\n');
  if (!error || !error.line || error.line > lines.length) return escapeHtml(text) + '\n';
  const i = error.line - 1, line = lines[i];
  const c = Math.max(0, Math.min((error.col || 1) - 1, line.length));
  const mark = c < line.length
    ? `<span class="err-col">${escapeHtml(line[c])}</span>${escapeHtml(line.slice(c + 1))}`
    : '<span class="err-col eol"></span>';
  lines[i] = `<span class="err-line">${escapeHtml(line.slice(0, c))}${mark}` +
             `<span class="err-msg">  \u2190 ${escapeHtml(error.message)}</span></span>`;
  return lines.map((l, k) => (k === i ? l : escapeHtml(l))).join('\n') + '\n';
}

/** The gutter's HTML: line numbers 1..n, the error's one marked. */
export function gutterHtml(n, errorLine) {
  const out = [];
  for (let k = 1; k <= n; k++) {
    out.push(k === errorLine ? `<span class="err" title="error on this line">${k}</span>` : String(k));
  }
  return out.join('\n') + '\n';
}

export class Editor {
  /** Wires the textarea `text`, `gutter` and `backdrop`; `onChange(text)` hears each edit. */
  constructor({ text, gutter, backdrop }, onChange) {
    this.ta = text;
    this.gutter = gutter;
    this.backdrop = backdrop;
    this.onChange = onChange;
    this.error = null;
    this.ta.addEventListener('input', () => { this.redraw(); this.onChange(this.ta.value); });
    this.ta.addEventListener('scroll', () => this.syncScroll());
    this.ta.addEventListener('keydown', (e) => this.keydown(e));
  }

  get value() { return this.ta.value; }

  /** Replace the whole text (a program picked), without an undo step to it. */
  set(text) {
    this.ta.value = text;
    this.error = null;
    this.redraw();
  }

  /** Mark {message, line, col} (or clear with null). */
  markError(error) {
    this.error = error;
    this.redraw();
  }

  redraw() {
    const text = this.ta.value;
    this.gutter.innerHTML = gutterHtml(text.split('\n').length, this.error?.line ?? null);
    this.backdrop.innerHTML = backdropHtml(text, this.error);
    this.syncScroll();
  }

  syncScroll() {
    this.backdrop.scrollTop = this.ta.scrollTop;
    this.backdrop.scrollLeft = this.ta.scrollLeft;
    this.gutter.scrollTop = this.ta.scrollTop;
  }

  /** Alt+Up/Down steps the number at the cursor by 1 (Shift: 4), as one edit. */
  keydown(e) {
    if (!e.altKey || (e.key !== 'ArrowUp' && e.key !== 'ArrowDown')) return;
    const delta = (e.key === 'ArrowUp' ? 1 : -1) * (e.shiftKey ? 4 : 1);
    const step = stepNumber(this.ta.value, this.ta.selectionStart, delta);
    if (!step) return;
    e.preventDefault();
    const old = numberAt(this.ta.value, this.ta.selectionStart);
    this.ta.setRangeText(step.text.slice(step.start, step.end), old.start, old.end, 'select');
    this.ta.dispatchEvent(new Event('input'));
  }
}
