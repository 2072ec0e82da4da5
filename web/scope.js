// The Scope panel: a triggered capture of every control cycle (POST /api/captures: the run's
// columns, a trigger — a signal crossing a level on an edge, or a fault, an e-stop, a mode
// change, a manual press —, the pre-trigger share, the window, single / normal / auto; operator
// role, no lease: it moves nothing), its state (armed → triggered → done; normal and auto arm
// again and the window is refreshed), the captured window plotted against the time from the
// trigger [ms] with the trigger level and instant drawn, two cursors (A and B: click, drag or
// type) reading Δt and Δvalue per signal, the wheel zooming the time, Force trigger, Re-arm, Delete, the CSV and MCAP
// downloads, and the list of captures — the operator's and the flight recorder's (the seconds
// around each fault and e-stop, linked from the Alarms panel). The capture open is polled every
// 300 ms while it is armed or triggered and the tab is open (one that holds a window already —
// normal and auto, armed again — through the list, its window fetched when a new one came); the
// list every 2 s (10 s with the tab closed, for its badge).

import { api, apiBlob } from './api.js';
import { $, confirmDialog, css, showError } from './dom.js';
import { clearFieldErrors, fieldNumber, setFieldError, showFieldError } from './fields.js';
import { isOperator, state } from './state.js';
import { showTab } from './tabs.js';

// The run CSV's columns that a capture can hold: [name, group, unit shown, scale from SI, what].
// Errors are shown in µm (as everywhere on the dashboard), the rest in SI.
const SIGNALS = [
  ['xd', 'position', 'm', 1, 'desired x'], ['yd', 'position', 'm', 1, 'desired y'],
  ['x', 'position', 'm', 1, 'actual x'], ['y', 'position', 'm', 1, 'actual y'],
  ['ex', 'error', 'µm', 1e6, 'tracking error x'], ['ey', 'error', 'µm', 1e6, 'tracking error y'],
  ['vxd', 'velocity', 'm/s', 1, 'desired velocity x'], ['vyd', 'velocity', 'm/s', 1, 'desired velocity y'],
  ['vx', 'velocity', 'm/s', 1, 'velocity x'], ['vy', 'velocity', 'm/s', 1, 'velocity y'],
  ['axd', 'acceleration', 'm/s²', 1, 'desired acceleration x'], ['ayd', 'acceleration', 'm/s²', 1, 'desired acceleration y'],
  ['tau1', 'torque', 'N·m', 1, 'actuator torque 1'], ['tau2', 'torque', 'N·m', 1, 'actuator torque 2'],
  ['tau3', 'torque', 'N·m', 1, 'actuator torque 3'],
  ['qa1', 'joint', 'rad', 1, 'active joint 1'], ['qa2', 'joint', 'rad', 1, 'active joint 2'], ['qa3', 'joint', 'rad', 1, 'active joint 3'],
  ['V', 'lyapunov', '–', 1, 'Lyapunov function V (NCT)'],
  ['period_error_us', 'period', 'µs', 1, 'loop period error'],
];
// Each plot's axis title (short: a plot is 120 px high when there are many).
const GROUP_TITLES = {
  position: 'position [m]', error: 'error [µm]', velocity: 'speed [m/s]', acceleration: 'accel. [m/s²]',
  torque: 'torque [N·m]', joint: 'joint [rad]', lyapunov: 'V', period: 'period err. [µs]', other: 'other',
};
const DEFAULT_SIGNALS = ['xd', 'x', 'ex'];
const info = (name) => {
  const s = SIGNALS.find(([n]) => n === name);
  return s ? { name, group: s[1], unit: s[2], scale: s[3], what: s[4] } : { name, group: 'other', unit: '', scale: 1, what: name };
};
const signalLabel = (name) => { const i = info(name); return i.unit && i.unit !== '–' ? `${name} [${i.unit}]` : name; };

const scope = {
  captures: [],
  // The capture open: its view (with data), the key of what the plots were made for and of
  // the data drawn, the plots (one per group of signals), the cursors [ms from the trigger].
  open: null,
  plotKey: '',
  dataKey: '',
  plots: [],
  cursors: { a: null, b: null },
  // The time shown [ms from the trigger] when zoomed with the wheel (null: the whole window).
  zoom: null,
  // The window in plot form: t [ms from the trigger] and each signal scaled to its unit.
  view: null,
  // The id asked for (the capture open once its answer comes), a poll on its way, and where
  // the marks were drawn, per group of signals [CSS px] (for the tests).
  openId: null,
  pollBusy: false,
  drawn: {},
};

function el(tag, className, text) {
  const e = document.createElement(tag);
  if (className) e.className = className;
  if (text !== undefined) e.textContent = text;
  return e;
}

const clock = (ms) => (ms ? new Date(ms).toLocaleTimeString() : '—');
const live = (c) => c && (c.state === 'armed' || c.state === 'triggered');
// Colours per plot, readable in light and dark mode.
const palette = () => (matchMedia('(prefers-color-scheme: dark)').matches
  ? ['#7fb0ff', '#ff9d3d', '#5fd39a', '#ff7b7b', '#c3a3ff', '#4dd0e1', '#e6c74c', '#f48fb1']
  : ['#1f5fbf', '#e07b00', '#1c8a4a', '#c62828', '#6a3fb5', '#00838f', '#8d6e00', '#ad1457']);

// "xd rising through 0.3 m", "on a fault", …
export function triggerText(t) {
  if (!t) return '—';
  if (t.on) return { fault: 'on a fault', estop: 'on an e-stop', mode: 'on a mode change', manual: 'manual' }[t.on] || `on ${t.on}`;
  const i = info(t.signal);
  const level = t.level * i.scale;
  return `${t.signal} ${t.edge === 'either' ? 'crossing' : t.edge} ${t.edge === 'either' ? '' : 'through '}${+level.toPrecision(4)}${i.unit && i.unit !== '–' ? ` ${i.unit}` : ''}`.replace('  ', ' ');
}

// ---- the form --------------------------------------------------------------------------------

function renderForm() {
  const box = $('scope-signals');
  box.replaceChildren(...SIGNALS.map(([name, , , , what]) => {
    const label = el('label', name.length > 8 ? 'check wide' : 'check');
    const input = Object.assign(el('input'), { type: 'checkbox', value: name, checked: DEFAULT_SIGNALS.includes(name), id: `scope-sig-${name}` });
    label.title = `${what}${info(name).unit && info(name).unit !== '–' ? ` [${info(name).unit}]` : ''}`;
    label.append(input, ` ${name}`);
    return label;
  }));
  $('scope-trigger-signal').replaceChildren(...SIGNALS.map(([name, , , , what]) =>
    Object.assign(el('option', '', `${name} (${what})`), { value: name })));
  $('scope-trigger-signal').value = 'xd';
  triggerChanged();
}

function triggerChanged() {
  const level = $('scope-trigger').value === 'level';
  for (const f of document.querySelectorAll('#scope-form .scope-level')) f.hidden = !level;
  const i = info($('scope-trigger-signal').value);
  $('scope-level-unit').textContent = i.unit && i.unit !== '–' ? `[${i.unit}]` : '';
}

// The capture the form describes, or null with each bad field marked.
function formBody() {
  const form = $('scope-form');
  clearFieldErrors(form);
  let ok = true;
  const signals = [...$('scope-signals').querySelectorAll('input:checked')].map((c) => c.value);
  if (!signals.length) {
    setFieldError($('scope-signals').querySelector('input'), 'tick at least one signal');
    ok = false;
  }
  const read = (id, check) => {
    const input = $(id);
    const v = fieldNumber(input);
    if (v === null) { ok = false; return null; }
    const bad = check(v);
    if (bad) { setFieldError(input, bad); ok = false; }
    return v;
  };
  const pre = read('scope-pre', (v) => (v >= 0 && v <= 100 ? null : 'from 0 to 100 %'));
  const duration = read('scope-duration', (v) => (v > 0 ? null : 'the window must be above 0 s'));
  const on = $('scope-trigger').value;
  let trigger;
  if (on === 'level') {
    const signal = $('scope-trigger-signal').value;
    const level = read('scope-level', () => null);
    trigger = { signal, level: level === null ? null : level / info(signal).scale, edge: $('scope-edge').value };
  } else {
    trigger = { on };
  }
  if (!ok) return null;
  return { signals, trigger, pre_trigger_percent: pre, duration_s: duration, mode: $('scope-mode').value };
}

// A server's refusal next to its field: the one it names (`trigger.level`, `signals[2]`), or the
// one its message starts with ("duration_s must be above 0 …"; "the pre-trigger part …").
function fieldError(e) {
  const named = e.field || (/^(signals|trigger\.\w+|trigger|pre_trigger_percent|duration_s|mode)\b/.exec(e.message || '') || [])[1]
    || (/pre-trigger/.test(e.message || '') ? 'pre_trigger_percent' : '');
  const field = named.replace(/\[.*$/, '').split('.').pop();
  const map = { on: 'trigger' };
  showFieldError($('scope-form'), 'scope-error', { message: e.message, field: map[field] || field });
}

async function arm() {
  showError('scope-error', null);
  const body = formBody();
  if (!body) return;
  try {
    const c = await api('POST', '/api/captures', body);
    await openCapture(c.id, { reveal: false, view: c });
    loadCaptures();
  } catch (e) {
    fieldError(e);
  }
}

// ---- the list --------------------------------------------------------------------------------

export async function loadCaptures() {
  if (!state.role) return;
  let r;
  try {
    r = await api('GET', '/api/captures');
  } catch (e) {
    if (e.status !== 404) showError('scope-error', e);
    return;
  }
  scope.captures = r.captures || [];
  if (Number.isFinite(r.history_s)) {
    $('scope-form-hint').textContent = `Levels in the units shown beside each signal (errors in µm). The pre-trigger part comes from the ${+r.history_s.toPrecision(3)} s of history the server keeps; a window of at most 60 s.`;
  }
  renderList();
}

function renderList() {
  const list = scope.captures;
  $('scope-none').hidden = list.length > 0;
  const armed = list.filter(live).length;
  $('scope-summary').textContent = list.length ? `${list.length} kept${armed ? `, ${armed} armed` : ''}` : '';
  const badge = $('scope-badge');
  badge.hidden = armed === 0;
  badge.textContent = armed ? String(armed) : '';
  badge.setAttribute('aria-label', `${armed} armed`);
  const key = JSON.stringify([list.map((c) => [c.id, c.state, c.windows]), scope.open && scope.open.id]);
  const body = $('scope-list');
  if (body.dataset.key === key) return;
  body.dataset.key = key;
  // An Open button focused (pressed by keyboard) keeps the focus across the redraw.
  const focused = body.contains(document.activeElement) ? document.activeElement.dataset.open : null;
  body.replaceChildren(...list.map((c) => {
    const tr = el('tr');
    if (scope.open && scope.open.id === c.id) tr.setAttribute('aria-current', 'true');
    const open = el('td');
    const b = Object.assign(el('button', 'link', 'Open'), { type: 'button' });
    b.setAttribute('aria-label', `Open capture ${c.id}`);
    b.dataset.open = c.id;
    b.addEventListener('click', () => openCapture(c.id));
    open.append(b);
    tr.append(el('td', '', c.id), open, el('td', '', c.source === 'flight' ? 'flight recorder' : 'scope'),
      el('td', '', c.trigger_text || triggerText(c.trigger)), el('td', `state ${c.state}`, c.state + (c.windows > 1 ? ` (${c.windows})` : '')),
      el('td', '', clock(c.created_unix_ms)), signalsCell(c.signals || []));
    return tr;
  }));
  if (focused) body.querySelector(`[data-open="${CSS.escape(focused)}"]`)?.focus();
}

// A few signals by name, many by their count (all named in the title).
function signalsCell(signals) {
  const td = el('td', '', signals.length > 4 ? `${signals.length} signals` : signals.join(' '));
  td.title = signals.join(', ');
  return td;
}

// ---- the capture open ------------------------------------------------------------------------

// Open capture `id` (from the list, from an alarm's Scope link: `reveal` opens the tab).
export async function openCapture(id, { reveal = true, view = null } = {}) {
  if (reveal) showTab('scope');
  if (scope.openId !== id) {
    scope.openId = id;
    scope.cursors = { a: null, b: null };
    scope.plotKey = '';
    scope.dataKey = '';
    $('scope-cursor-a').value = '';
    $('scope-cursor-b').value = '';
  }
  showError('scope-action-error', null);
  if (view) {
    scope.open = view;
    renderOpen();
  }
  await pollOpen(true);
  renderList();
  // From an alarm or the list: the window in view (the form to arm one is above it).
  if (scope.open && scope.open.id === id && !view) $('scope-open').scrollIntoView({ block: 'start' });
}

// GET /api/captures/{id} of the capture open (`force`: even while a poll is on its way).
async function pollOpen(force = false) {
  const id = scope.openId;
  if (!id || (scope.pollBusy && !force)) return;
  scope.pollBusy = true;
  try {
    const c = await api('GET', `/api/captures/${encodeURIComponent(id)}`);
    if (scope.openId !== id) return; // another one was opened meanwhile
    scope.open = c;
    renderOpen();
  } catch (e) {
    if (scope.openId !== id) return;
    if (e.status === 404) {
      showError('scope-action-error', new Error(`${id}: no such capture (deleted, or the server restarted)`));
      scope.open = null;
      scope.openId = null;
      renderOpen();
    } else {
      showError('scope-action-error', e);
    }
  } finally {
    scope.pollBusy = false;
  }
}

// A normal or auto capture armed again still holds its last window: its state is read from
// the list (no data), and the window fetched again only when a new one was taken.
async function pollLight() {
  const id = scope.openId;
  if (!id || scope.pollBusy) return;
  scope.pollBusy = true;
  let list;
  try {
    ({ captures: list } = await api('GET', '/api/captures'));
  } catch (e) {
    showError('scope-action-error', e);
    return;
  } finally {
    scope.pollBusy = false;
  }
  const c = list.find((x) => x.id === id);
  if (scope.openId !== id || !scope.open) return;
  scope.captures = list;
  renderList();
  const o = scope.open;
  if (!c || c.windows !== o.windows || c.trigger_seq !== o.trigger_seq || c.rows !== o.rows) { await pollOpen(true); return; }
  if (c.state !== o.state) { scope.open = { ...c, data: o.data }; renderOpen(); }
}

const STATES = {
  armed: 'armed: waiting for the trigger', triggered: 'triggered: recording the rest of the window',
  done: 'done', cancelled: 'cancelled',
};
function stateText(c) {
  const windows = c.windows > 0 && c.mode !== 'single' ? `, ${c.windows} window${c.windows > 1 ? 's' : ''} so far` : '';
  return `${STATES[c.state] || c.state}${windows}`;
}

function renderOpen() {
  const c = scope.open;
  $('scope-open').hidden = !c;
  if (!c) { destroyPlots(); window.tridentScope = null; return; }
  $('scope-title').textContent = `${c.id} · ${c.source === 'flight' ? 'flight recorder' : 'scope'}`;
  const st = $('scope-state');
  st.textContent = stateText(c);
  st.className = `capture-state ${c.state}`;
  const period = c.period_s ? `, every cycle (${+(c.period_s * 1e3).toPrecision(3)} ms)` : '';
  const notes = [c.forced ? 'the window held was taken without its trigger (forced, or auto\'s timeout)' : '',
    c.lost_cycles ? `${c.lost_cycles} cycles missing in it` : '', c.stored ? 'kept on disk' : ''].filter(Boolean);
  $('scope-about').textContent = `Trigger ${c.trigger_text || triggerText(c.trigger)}; ${+Number(c.pre_trigger_percent).toPrecision(3)} % before it, a ${+Number(c.duration_s).toPrecision(4)} s window${period}, ${c.mode}; `
    + `armed at ${clock(c.created_unix_ms)}${c.triggered_unix_ms ? `, triggered at ${clock(c.triggered_unix_ms)}` : ''}${c.rows ? `; ${c.rows} rows` : ''}`
    + `${notes.length ? ` (${notes.join('; ')})` : ''}.`;
  const scopeOwn = c.source !== 'flight';
  $('scope-force').disabled = !isOperator() || c.state !== 'armed';
  $('scope-rearm').disabled = !isOperator() || !scopeOwn || !(c.state === 'done' || c.state === 'cancelled');
  $('scope-delete').disabled = !isOperator();
  const has = !!(c.data && c.data.t && c.data.t.length);
  $('scope-csv').disabled = !has;
  $('scope-mcap').disabled = !has;
  for (const b of ['scope-force', 'scope-rearm', 'scope-delete']) {
    $(b).title = isOperator() ? '' : 'needs the operator token (viewers watch, stop and e-stop)';
  }
  $('scope-waiting').hidden = has;
  $('scope-waiting').textContent = has ? '' : c.state === 'armed' ? 'Waiting for the trigger…' : c.state === 'triggered' ? 'Triggered: recording…' : 'No window captured.';
  if (!has) { destroyPlots(); renderReadout(); exposeForTests(); return; }
  if ($('scope-panel').hidden) { scope.plotKey = ''; return; }
  drawWindow(c);
}

// The window in plot form: ms from the trigger, values in their units.
function windowView(c) {
  const d = c.data;
  let row = Number.isInteger(c.trigger_row) && c.trigger_row >= 0 && c.trigger_row < d.t.length ? c.trigger_row : -1;
  if (row < 0 && c.trigger_seq != null && d.seq) row = d.seq.indexOf(c.trigger_seq);
  const t0 = Number.isFinite(c.trigger_t_s) ? c.trigger_t_s : row >= 0 ? d.t[row] : d.t[0];
  const signals = (c.signals || Object.keys(d).filter((k) => k !== 't' && k !== 'seq')).filter((s) => Array.isArray(d[s]));
  const values = {};
  for (const s of signals) { const k = info(s).scale; values[s] = d[s].map((v) => (v == null ? null : v * k)); }
  return { t: d.t.map((t) => (t - t0) * 1e3), triggered: row >= 0, signals, values };
}

function destroyPlots() {
  for (const p of scope.plots) p.u.destroy();
  scope.plots = [];
  $('scope-plots').replaceChildren();
  scope.plotKey = '';
}

// Vertical marks (the trigger instant, the cursors) and the trigger level drawn over a plot.
function overlay(group) {
  return (u) => {
    const { ctx } = u;
    const { left, top, width, height } = u.bbox;
    const px = devicePixelRatio;
    ctx.save();
    ctx.font = `${Math.round(10 * px)}px system-ui, sans-serif`;
    // A vertical line at `ms`, labelled at the top (or the bottom: the trigger's T, so that a
    // cursor on the trigger keeps its letter readable).
    const vline = (ms, colour, dash, label, bottom = false) => {
      const x = u.valToPos(ms, 'x', true);
      if (!(x >= left - 1 && x <= left + width + 1)) return null;
      ctx.strokeStyle = colour;
      ctx.fillStyle = colour;
      ctx.lineWidth = 1.5 * px;
      ctx.setLineDash(dash.map((d) => d * px));
      ctx.beginPath();
      ctx.moveTo(x, top);
      ctx.lineTo(x, top + height);
      ctx.stroke();
      ctx.fillText(label, x + 3 * px, bottom ? top + height - 4 * px : top + 11 * px);
      return x / px;
    };
    const drawn = scope.drawn[group] = {};
    if (scope.view.triggered) drawn.instant = vline(0, css('--bad'), [4, 3], 'T', true);
    const t = scope.open.trigger;
    if (t && t.signal && info(t.signal).group === group && Number.isFinite(t.level)) {
      const level = t.level * info(t.signal).scale;
      const y = u.valToPos(level, 'y', true);
      if (y >= top - 1 && y <= top + height + 1) {
        ctx.strokeStyle = css('--bad');
        ctx.fillStyle = css('--bad');
        ctx.lineWidth = 1 * px;
        ctx.setLineDash([6 * px, 4 * px]);
        ctx.beginPath();
        ctx.moveTo(left, y);
        ctx.lineTo(left + width, y);
        ctx.stroke();
        const text = `trigger ${+level.toPrecision(4)}`;
        ctx.fillText(text, left + width - ctx.measureText(text).width - 4 * px, y - 3 * px);
        drawn.level = y / px;
      }
    }
    if (scope.cursors.a != null) drawn.a = vline(scope.cursors.a, css('--ink'), [], 'A');
    if (scope.cursors.b != null) drawn.b = vline(scope.cursors.b, css('--ink'), [2, 2], 'B');
    ctx.restore();
  };
}

// The nearest sample's index to `ms` (the times ascend).
function nearest(ms) {
  const t = scope.view.t;
  let lo = 0;
  let hi = t.length - 1;
  while (hi - lo > 1) { const mid = (lo + hi) >> 1; if (t[mid] < ms) lo = mid; else hi = mid; }
  return Math.abs(t[lo] - ms) <= Math.abs(t[hi] - ms) ? lo : hi;
}

function setCursor(which, ms) {
  if (!scope.view || ms == null || !Number.isFinite(ms)) {
    scope.cursors[which] = null;
  } else {
    scope.cursors[which] = scope.view.t[nearest(ms)];
  }
  $(`scope-cursor-${which}`).value = scope.cursors[which] == null ? '' : String(+scope.cursors[which].toFixed(3));
  for (const p of scope.plots) p.u.redraw(false);
  renderReadout();
  exposeForTests();
}

// Click places A, then B, then moves the nearer one; a press near a cursor drags it.
function cursorMouse(u) {
  const over = u.over;
  const toMs = (e) => u.posToVal(e.clientX - over.getBoundingClientRect().left, 'x');
  const nearCursor = (e) => {
    const x = e.clientX - over.getBoundingClientRect().left;
    for (const k of ['a', 'b']) {
      const ms = scope.cursors[k];
      if (ms != null && Math.abs(u.valToPos(ms, 'x') - x) <= 6) return k;
    }
    return null;
  };
  over.addEventListener('mousedown', (e) => {
    if (e.button !== 0) return;
    const grab = nearCursor(e);
    const startX = e.clientX;
    let moved = false;
    const move = (m) => {
      if (!grab) return;
      if (Math.abs(m.clientX - startX) > 2) moved = true;
      if (moved) setCursor(grab, toMs(m));
    };
    const up = (m) => {
      window.removeEventListener('mousemove', move);
      window.removeEventListener('mouseup', up);
      if (moved) return;
      const ms = toMs(m);
      const { a, b } = scope.cursors;
      if (grab) setCursor(grab, ms);
      else if (a == null) setCursor('a', ms);
      else if (b == null) setCursor('b', ms);
      else setCursor(Math.abs(a - ms) <= Math.abs(b - ms) ? 'a' : 'b', ms);
    };
    window.addEventListener('mousemove', move);
    window.addEventListener('mouseup', up);
  });
  // The wheel zooms every plot's time around the pointer (Whole window goes back).
  over.addEventListener('wheel', (e) => {
    e.preventDefault();
    const t = scope.view.t;
    const [lo, hi] = [t[0], t[t.length - 1]];
    const x = u.posToVal(e.clientX - over.getBoundingClientRect().left, 'x');
    const k = e.deltaY < 0 ? 0.8 : 1.25;
    const a = Math.max(lo, x - (x - u.scales.x.min) * k);
    const b = Math.min(hi, x + (u.scales.x.max - x) * k);
    if (b - a < 4 * (t[1] - t[0] || 1)) return;
    zoomTo(a <= lo && b >= hi ? null : [a, b]);
  }, { passive: false });
  over.style.cursor = 'crosshair';
}

// Show [a, b] ms of the window in every plot (null: all of it).
function zoomTo(range) {
  scope.zoom = range;
  const t = scope.view ? scope.view.t : [];
  const [a, b] = range || [t[0], t[t.length - 1]];
  for (const p of scope.plots) p.u.setScale('x', { min: a, max: b });
  $('scope-unzoom').disabled = !range;
  exposeForTests();
}

function drawWindow(c) {
  const v = windowView(c);
  scope.view = v;
  const groups = [...new Set(v.signals.map((s) => info(s).group))];
  const key = JSON.stringify([c.id, v.signals, matchMedia('(prefers-color-scheme: dark)').matches]);
  const box = $('scope-plots');
  if (key !== scope.plotKey) {
    destroyPlots();
    scope.plotKey = key;
    scope.zoom = null;
    $('scope-unzoom').disabled = true;
    const ink = css('--ink');
    const grid = css('--line');
    const axis = { stroke: ink, grid: { stroke: grid }, ticks: { stroke: grid } };
    const tidy = (u, vals) => vals.map((x) => (x === 0 ? '0' : Math.abs(x) < 0.01 || Math.abs(x) >= 1e5 ? x.toExponential(1) : String(+x.toPrecision(4))));
    const width = box.clientWidth || 380;
    groups.forEach((g, gi) => {
      const names = v.signals.filter((s) => info(s).group === g);
      const colours = palette();
      const div = el('div', 'plot scope-plot');
      box.append(div);
      const last = gi === groups.length - 1;
      const u = new uPlot({
        width, height: groups.length > 2 ? 130 : 150,
        scales: { x: { time: false }, y: { range: (self, a, b) => { if (a == null) return [0, 1]; const pad = Math.max((b - a) * 0.1, Math.abs(a) * 1e-3, 1e-9); return [a - pad, b + pad]; } } },
        axes: [
          { ...axis, label: last ? 'time from the trigger [ms]' : undefined, size: last ? 40 : 26, labelSize: 16 },
          { ...axis, label: GROUP_TITLES[g] || g, size: 62, labelSize: 16, labelFont: '600 11px system-ui, sans-serif', values: tidy },
        ],
        series: [{ label: 't [ms]', value: (self, x) => (x == null ? '—' : x.toFixed(1)) },
          ...names.map((n, i) => ({ label: n, stroke: colours[i % colours.length], width: 1.4, spanGaps: true,
            value: (self, y) => (y == null ? '—' : String(+y.toPrecision(5))) }))],
        legend: { live: true },
        cursor: { sync: { key: 'trident-scope' }, drag: { x: false, y: false }, points: { size: 5 } },
        hooks: { draw: [overlay(g)] },
      }, null, div);
      cursorMouse(u);
      scope.plots.push({ u, group: g, names });
    });
  }
  const dataKey = JSON.stringify([c.id, c.windows, c.trigger_seq, c.rows, v.t.length]);
  scope.drawn = {};
  if (dataKey !== scope.dataKey) {
    scope.dataKey = dataKey;
    for (const p of scope.plots) p.u.setData([v.t, ...p.names.map((n) => v.values[n])]);
    if (scope.zoom) zoomTo(scope.zoom);
    // Cursors stay where they were, snapped to the new window's cycles.
    for (const k of ['a', 'b']) if (scope.cursors[k] != null) scope.cursors[k] = v.t[nearest(scope.cursors[k])];
  } else {
    for (const p of scope.plots) p.u.redraw(false);
  }
  renderReadout();
  $('scope-text').textContent = `${c.id}: ${v.signals.join(', ')} from ${v.t[0].toFixed(1)} to ${v.t[v.t.length - 1].toFixed(1)} ms around the trigger (${triggerText(c.trigger)}), ${v.t.length} cycles.`
    + v.signals.map((s) => { const ys = v.values[s].filter((y) => y != null); return ` ${s}: ${+Math.min(...ys).toPrecision(4)} to ${+Math.max(...ys).toPrecision(4)} ${info(s).unit}.`; }).join('');
  exposeForTests();
}

// The value of each signal at A and B and the difference; Δt and its frequency.
function renderReadout() {
  const v = scope.view;
  const { a, b } = scope.cursors;
  const has = v && scope.open && scope.open.data;
  const at = (s, ms) => (ms == null ? null : v.values[s][nearest(ms)]);
  const fmt = (x) => (x == null ? '—' : String(+x.toPrecision(5)));
  const colours = palette();
  $('scope-readout').replaceChildren(...(has ? v.signals : []).map((s) => {
    const tr = el('tr');
    const th = el('th');
    th.scope = 'row';
    const p = scope.plots.find((q) => q.names.includes(s));
    const sw = el('i', 'sw line');
    sw.style.background = p ? colours[p.names.indexOf(s) % colours.length] : 'transparent';
    th.append(sw, ` ${signalLabel(s)}`);
    const [va, vb] = [at(s, a), at(s, b)];
    tr.append(th, el('td', '', fmt(va)), el('td', '', fmt(vb)), el('td', '', va == null || vb == null ? '—' : fmt(vb - va)));
    return tr;
  }));
  const dt = a != null && b != null ? b - a : null;
  $('scope-dt').textContent = !has ? '' : dt == null
    ? (a == null ? 'Click the plot to place cursor A.' : 'Click again to place cursor B.')
    : `Δt = ${+dt.toFixed(3)} ms${Math.abs(dt) > 0 ? ` (1/Δt = ${+(1000 / Math.abs(dt)).toPrecision(4)} Hz)` : ''}; A at ${+a.toFixed(3)} ms, B at ${+b.toFixed(3)} ms from the trigger`;
}

// What the browser tests read (as window.tridentView for the mechanism).
function exposeForTests() {
  const c = scope.open;
  window.tridentScope = c ? {
    id: c.id, state: c.state, source: c.source, rows: scope.view && c.data ? scope.view.t.length : 0,
    groups: scope.plots.map((p) => p.group), drawn: scope.drawn || {}, cursors: { ...scope.cursors }, zoom: scope.zoom,
    span: scope.view && scope.view.t.length ? [scope.view.t[0], scope.view.t[scope.view.t.length - 1]] : null,
    dt_ms: scope.cursors.a != null && scope.cursors.b != null ? scope.cursors.b - scope.cursors.a : null,
  } : null;
}

function fitPlots() {
  const w = $('scope-plots').clientWidth;
  if (w > 0) for (const p of scope.plots) if (Math.abs(p.u.width - w) > 1) p.u.setSize({ width: w, height: p.u.height });
}

// ---- the actions -----------------------------------------------------------------------------

async function action(fn) {
  showError('scope-action-error', null);
  try {
    await fn();
  } catch (e) {
    showError('scope-action-error', e);
  }
  await pollOpen(true);
  loadCaptures();
}

async function download(ext) {
  const c = scope.open;
  if (!c) return;
  let blob;
  try { blob = await apiBlob(`/api/captures/${encodeURIComponent(c.id)}.${ext}`); } catch (e) { showError('scope-action-error', e); return; }
  const url = URL.createObjectURL(blob);
  const a = Object.assign(document.createElement('a'), { href: url, download: `capture-${c.id}.${ext}` });
  a.click();
  setTimeout(() => URL.revokeObjectURL(url), 1000);
}

export function setupScope() {
  renderForm();
  $('scope-trigger').addEventListener('change', triggerChanged);
  $('scope-trigger-signal').addEventListener('change', triggerChanged);
  $('scope-arm').addEventListener('click', arm);
  const id = () => scope.open && encodeURIComponent(scope.open.id);
  $('scope-force').addEventListener('click', () => action(() => api('POST', `/api/captures/${id()}/trigger`)));
  $('scope-rearm').addEventListener('click', () => action(() => api('POST', `/api/captures/${id()}/arm`)));
  $('scope-delete').addEventListener('click', async () => {
    const c = scope.open;
    if (!c || !(await confirmDialog(`Delete capture ${c.id}`,
      `${c.source === 'flight' ? 'The flight recorder\'s capture' : 'The capture'} ${c.id} (${triggerText(c.trigger)}) is deleted on the server; download it first to keep it.`, 'Delete'))) return;
    showError('scope-action-error', null);
    try {
      await api('DELETE', `/api/captures/${encodeURIComponent(c.id)}`);
      scope.open = null;
      scope.openId = null;
      renderOpen();
    } catch (e) {
      showError('scope-action-error', e);
    }
    loadCaptures();
  });
  $('scope-unzoom').addEventListener('click', () => zoomTo(null));
  $('scope-csv').addEventListener('click', () => download('csv'));
  $('scope-mcap').addEventListener('click', () => download('mcap'));
  for (const k of ['a', 'b']) {
    $(`scope-cursor-${k}`).addEventListener('change', (e) => {
      const raw = e.target.value.trim();
      setCursor(k, raw === '' ? null : Number(raw));
    });
  }
  window.addEventListener('trident-tab', (e) => {
    if (e.detail !== 'scope') return;
    loadCaptures();
    requestAnimationFrame(() => { if (scope.open) renderOpen(); });
  });
  new ResizeObserver(fitPlots).observe($('scope-plots'));
  window.matchMedia('(prefers-color-scheme: dark)').addEventListener('change', () => { scope.plotKey = ''; if (scope.open) renderOpen(); });
  const visible = () => !$('scope-panel').hidden && document.visibilityState === 'visible';
  // The capture open while it waits or records; the list (and the tab's badge) less often.
  setInterval(() => {
    if (!visible() || !live(scope.open)) return;
    if (scope.open.data) pollLight(); else pollOpen();
  }, 300);
  let ticks = 0;
  setInterval(() => {
    ticks += 1;
    if (visible() || (document.visibilityState === 'visible' && ticks % 5 === 0)) loadCaptures();
  }, 2000);
}
