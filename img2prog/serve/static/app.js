// img2prog serve: the page's glue. Each edit is sent (debounced) to POST /api/execute,
// where the project's executor runs it; the answer is drawn, or its error is marked at
// its line and column while the last good mesh stays.
//
// window.img2prog.state tells tests and curious people what the page shows:
//   version   meshes drawn so far (one per good answer)
//   vertices, faces, voxels, primitives, bounds  of the mesh shown (bounds in a0, a1, a2)
//   error     null, or {message, line, col} of the text in the editor
//   webgl     whether the views draw; frames: renders of the main view
//   roundTripMs, serverMs  of the last answer
//   settled   no edit waits for its debounce or its answer (what is shown is the text's)
//   editToDrawMs  from the last keystroke drawn to its redraw (the debounce included);
//   drawMs  of building and rendering the mesh
//   raw       {vertices, voxels} of a photo's raw voxels, when shown
import { View, bounds, PART_COLORS } from './view.js';
import { Editor } from './editor.js';

const DEBOUNCE_MS = 100;

const state = {
  version: 0, vertices: 0, faces: 0, voxels: null, primitives: 0, bounds: null, error: null,
  webgl: false, roundTripMs: null, serverMs: null, editToDrawMs: null, settled: false, raw: null, program: null,
};
const $ = (id) => document.getElementById(id);

/** POST JSON, answering {status, body}; a network failure answers status 0. */
async function postJson(url, obj, signal) {
  try {
    const r = await fetch(url, { method: 'POST', headers: { 'Content-Type': 'application/json' },
                                 body: JSON.stringify(obj), signal });
    return { status: r.status, body: await r.json() };
  } catch (e) {
    if (e.name === 'AbortError') throw e;
    return { status: 0, body: { error: 'the server does not answer (is `img2prog serve` still running?)' } };
  }
}

function statsText(d, ms) {
  const parts = [`${d.voxels} voxels`, `${d.primitives} part${d.primitives === 1 ? '' : 's'}`,
                 `${d.vertices.length / 3} vertices`];
  return parts.join(' \u00b7 ') + ` \u00b7 ${ms.toFixed(0)} ms`;
}

/** The main view's caption: what it shows and a swatch per kind of part. */
function legendHtml(label, parts) {
  const seen = new Map();
  for (const [id, name] of Object.entries(parts || {})) {
    const word = name.split(' ')[0], hex = (PART_COLORS[id] ?? 0x999999).toString(16).padStart(6, '0');
    if (!seen.has(word)) seen.set(word, hex);
  }
  const items = [...seen].map(([w, hex]) => `<span><i style="background:#${hex}"></i>${w}</span>`);
  return `${label}<span class="legend">${items.join('')}</span>`;
}

function showStatus(error) {
  const el = $('status');
  if (error) {
    const where = error.line ? `line ${error.line}, col ${error.col}: ` : '';
    el.textContent = `\u26a0 ${where}${error.message}`;
    el.className = 'error';
  } else {
    el.textContent = '\u2713 drawn';
    el.className = 'ok';
  }
}

class Page {
  constructor() {
    this.seq = 0;
    this.timer = null;
    this.inflight = null;
    this.fitNext = true;
    this.mainLabel = 'program';
    this.syncing = false;
    this.main = new View($('view'), { onCamera: (v) => this.sync(v) });
    this.raw = null;
    state.webgl = this.main.webgl;
    this.editor = new Editor({ text: $('text'), gutter: $('gutter'), backdrop: $('backdrop') },
                             () => { this.lastInput = performance.now(); this.schedule(); });
    $('show-voxels').addEventListener('change', () => this.runNow());
  }

  /** Views of one session turn together. */
  sync(from) {
    if (this.syncing) return;
    this.syncing = true;
    for (const v of [this.main, this.raw]) if (v && v !== from) v.copyCamera(from);
    this.syncing = false;
  }

  schedule() {
    clearTimeout(this.timer);
    state.settled = false;
    this.timer = setTimeout(() => this.runNow(), DEBOUNCE_MS);
  }

  /** Send the editor's text now; answers that come back out of order are dropped. */
  async runNow() {
    clearTimeout(this.timer);
    this.timer = null;
    this.inflight?.abort();
    const ctl = new AbortController();
    this.inflight = ctl;
    const seq = ++this.seq, t0 = performance.now(), inputAt = this.lastInput ?? t0;
    state.settled = false;
    let answer;
    try {
      answer = await postJson('/api/execute', { text: this.editor.value, voxel_mesh: $('show-voxels').checked },
                              ctl.signal);
    } catch (e) {
      return;  // aborted: a newer edit is on its way
    }
    if (seq < this.seq) return;
    this.apply(answer, performance.now() - t0, inputAt);
    state.settled = seq === this.seq && this.timer === null;
  }

  apply({ status, body }, ms, inputAt) {
    if (status !== 200) {
      state.error = { message: body.error || `HTTP ${status}`, line: body.line ?? null, col: body.col ?? null };
      this.editor.markError(state.error);
      showStatus(state.error);
      this.main.setStale(true);
      return;
    }
    const t0 = performance.now();
    this.main.setMesh(body, { fit: this.fitNext });
    this.main.setOverlay(body.voxel_mesh || null);
    state.drawMs = performance.now() - t0;
    this.main.setStale(false);
    this.fitNext = false;
    Object.assign(state, {
      vertices: body.vertices.length / 3, faces: body.faces.length / 3, voxels: body.voxels,
      primitives: body.primitives, bounds: bounds(body.vertices), voxelBounds: body.voxel_bounds,
      error: null, roundTripMs: ms, serverMs: body.ms.total, editToDrawMs: performance.now() - inputAt,
    });
    state.version += 1;
    this.editor.markError(null);
    showStatus(null);
    $('stats').textContent = statsText(body, ms);
    $('main-caption').innerHTML = legendHtml(this.mainLabel, body.parts);
  }

  /** Open program `i` of the session: its text, its picture, a fresh camera. */
  pick(session, i) {
    const p = session.programs[i];
    state.program = p.name;
    this.editor.set(p.text);
    this.fitNext = true;
    if (p.picture) this.showPicture(p.picture, p.picture, `${p.name}: input | execution`);
    else if (session.kind !== 'photo') $('photo-panel').hidden = true;
    this.runNow();
  }

  showPicture(src, href, caption) {
    $('photo').src = src;
    $('photo-link').href = href;
    $('photo-caption').textContent = caption;
    $('photo-panel').hidden = false;
  }

  /** A photo result: its crop (or summary), the raw voxels' view, the program's view. */
  async showPhoto(photo) {
    $('view-pane').classList.add('compare');
    this.mainLabel = 'completed (the program, live)';
    if (photo.crop || photo.summary) {
      this.showPicture(photo.crop || photo.summary, photo.summary || photo.crop,
                       photo.crop ? 'photo (crop; click for the summary)' : 'summary');
    }
    if (!photo.raw) return;
    $('raw-panel').hidden = false;
    this.raw = new View($('raw-view'), { onCamera: (v) => this.sync(v) });
    const data = await (await fetch(photo.raw)).json();
    this.raw.setMesh(data, { color: 0x9a9a9a });
    this.raw.copyCamera(this.main);
    $('raw-caption').textContent = `raw voxels (${data.voxels} on)`;
    state.raw = { vertices: data.vertices.length / 3, voxels: data.voxels, bounds: bounds(data.vertices) };
  }

  async start() {
    const session = await (await fetch('/api/session')).json();
    $('title').textContent = session.title;
    document.title = `img2prog serve: ${session.title}`;
    if (session.programs.length > 1) {
      const sel = $('pick');
      session.programs.forEach((p, i) => sel.add(new Option(p.name, String(i))));
      sel.addEventListener('change', () => this.pick(session, Number(sel.value)));
      $('pick-label').hidden = false;
    }
    const photo = session.photo ? this.showPhoto(session.photo) : null;  // captions first, then the program
    this.pick(session, 0);
    await photo;
  }
}

const page = new Page();
Object.defineProperty(state, 'frames', { get: () => page.main.frames, enumerable: true });
window.img2prog = { state, page };
page.start();
