// The Bode panel: the frequency response of the loop on one axis, measured on the live robot
// (POST /api/frf: a job that moves the robot, operator and lease; asked first), its progress
// from the job, and the measurements the server keeps (GET /api/frf, newest first) drawn as a
// Bode plot — magnitude [dB] and phase [°] on a log frequency axis, the coherence below; the
// measurement solid, its model dashed, the points of low coherence marked with hollow rings
// (kept, not hidden) —, one or two of them (overlaid in two colours, before and after a gain
// change), with the margins read out, measured beside the model. NCT's response depends on the
// amplitude: the panel says so and gives the amplitude used. Loaded when the tab opens; the
// job polled every second while the tab is open (and while one started here runs: its result
// comes as a note).

import { api } from './api.js';
import { $, confirmDialog, css, showError } from './dom.js';
import { clearFieldErrors, fieldNumber, setFieldError, showFieldError } from './fields.js';
import { command } from './lease.js';
import { loadJobs } from './jobs.js';
import { isOperator, state } from './state.js';
import { toast } from './toast.js';

// Coherence under this marks a point as unreliable (the server's `low_coherence`; each report
// says its own `coherence_threshold`).
const LOW_COHERENCE = 0.95;
const threshold = (r) => (Number.isFinite(r.coherence_threshold) ? r.coherence_threshold : LOW_COHERENCE);
// How many measurements can be overlaid.
const MAX_SHOWN = 2;

const bode = {
  // GET /api/frf's reports, newest first; the ids ticked to plot (the first drawn in the first
  // colour); the frf job shown (the newest), the finished frf jobs seen (a new one reloads).
  measurements: [],
  selected: [],
  job: null,
  mine: null,
  doneKey: '',
  loaded: false,
  // The three uPlot objects and what they were made for.
  plots: null,
  plotKey: '',
};

function el(tag, className, text) {
  const e = document.createElement(tag);
  if (className) e.className = className;
  if (text !== undefined) e.textContent = text;
  return e;
}

const LAWS = { nct: 'NCT', ct: 'CT', apd: 'APD', pd: 'PD', npd: 'NPD' };
const law = (r) => `${LAWS[r.controller] || r.controller || '?'} v${r.gains_version ?? '?'}`;
const amplitudeText = (r) => (r.amplitude_unit === 'N' || r.input === 'force'
  ? `${+r.amplitude.toPrecision(3)} N` : `${+(r.amplitude * 1e3).toPrecision(3)} mm`);
// A number to `digits` places (no "-0.0"), or null when there is none.
const num = (v, digits = 1) => {
  if (v === null || v === undefined || !Number.isFinite(v)) return null;
  const text = v.toFixed(digits);
  return Number(text) === 0 ? (0).toFixed(digits) : text;
};
const hz = (v) => (v === null || v === undefined || !Number.isFinite(v) ? null : String(+v.toPrecision(3)));
const clock = (ms) => (ms ? new Date(ms).toLocaleTimeString() : '—');

// The two colours of overlaid measurements (light and dark mode through CSS variables).
const colours = () => [css('--accent') || '#1f5fbf', css('--trail') || '#e07b00'];

// ---- the form --------------------------------------------------------------------------------

// The server's default amplitudes (0.3 mm of reference, 15 N of force): the field switches
// between them with the input.
const DEFAULT_AMPLITUDE = { reference: '0.0003', force: '15' };

// The amplitude's unit follows the input (a reference in m, a force in N), its value too when
// it still holds the other input's default.
function inputChanged() {
  const force = $('bode-input').value === 'force';
  $('bode-amplitude-unit').textContent = force ? '[N]' : '[m]';
  const a = $('bode-amplitude');
  if (force && a.value === DEFAULT_AMPLITUDE.reference) a.value = DEFAULT_AMPLITUDE.force;
  if (!force && a.value === DEFAULT_AMPLITUDE.force) a.value = DEFAULT_AMPLITUDE.reference;
  setFieldError(a, null);
}

// The request the form describes, or null with each bad field marked at the field.
function formBody() {
  const box = $('bode-form');
  clearFieldErrors(box);
  let ok = true;
  const read = (id, check) => {
    const input = $(id);
    const v = fieldNumber(input);
    if (v === null) { ok = false; return null; }
    const bad = check ? check(v) : null;
    if (bad) { setFieldError(input, bad); ok = false; }
    return v;
  };
  const force = $('bode-input').value === 'force';
  const unit = force ? 'N' : 'm';
  const amplitude = read('bode-amplitude', (v) => (v > 0 ? null : `the amplitude must be above 0 ${unit}`));
  // The server's own bounds, checked here first: f max at most 0.4/period, an average at least
  // four periods of f min, 1 to 20 averages (what it measures against the limits it checks).
  const fMin = read('bode-fmin', (v) => (v > 0 ? null : 'f min must be above 0 Hz'));
  const period = state.robot && state.robot.period_s;
  const fTop = period ? 0.4 / period : Infinity;
  const fMax = read('bode-fmax', (v) => {
    if (fMin !== null && v <= fMin) return `f max must be above f min (${fMin} Hz)`;
    if (v > fTop) return `f max must be at most 0.4/period = ${+fTop.toPrecision(4)} Hz`;
    return null;
  });
  const duration = read('bode-duration', (v) => {
    if (!(v > 0)) return 'the duration must be above 0 s';
    if (fMin > 0 && v < 4 / fMin) return `at least four periods of f min: ${+(4 / fMin).toPrecision(3)} s`;
    return null;
  });
  const averages = read('bode-averages', (v) => (Number.isInteger(v) && v >= 1 && v <= 20 ? null : 'a whole number from 1 to 20'));
  // The point: both coordinates or neither (the server's default).
  const [ax, ay] = [$('bode-at-x'), $('bode-at-y')];
  let at = null;
  if (ax.value.trim() !== '' || ay.value.trim() !== '') {
    const x = fieldNumber(ax);
    const y = fieldNumber(ay);
    if (x === null || y === null) ok = false;
    else at = [x, y];
  }
  if (!ok) return null;
  const body = {
    input: $('bode-input').value, axis: $('bode-axis').value, signal: $('bode-signal').value,
    amplitude, f_min_hz: fMin, f_max_hz: fMax, duration_s: duration, averages,
  };
  if (at) body.at_m = at;
  return body;
}

async function start() {
  showError('bode-error', null);
  const body = formBody();
  if (!body) return;
  const unit = body.input === 'force' ? 'N' : 'm';
  const total = body.duration_s * body.averages;
  const mode = state.latest && state.latest.mode;
  const notReady = mode && mode !== 'enabled' ? ` It needs the robot enabled and standing still (it is ${mode}).` : '';
  if (!(await confirmDialog('Measure the frequency response',
    `The robot moves: a ${body.signal} ${body.input === 'force' ? 'force' : 'reference'} on ${body.axis} of ${body.amplitude} ${unit}, `
    + `${body.f_min_hz}–${body.f_max_hz} Hz, for about ${+total.toPrecision(3)} s (${body.averages} × ${body.duration_s} s)`
    + `${body.at_m ? ` around (${body.at_m[0]}, ${body.at_m[1]}) m` : ' around its home'}, after an approach move. `
    + `Stop and E-stop end it.${notReady}`, 'Start the measurement'))) return;
  try {
    const job = await command(() => api('POST', '/api/frf', body), 'bode-error');
    bode.job = job;
    bode.mine = job.id;
    renderJob(job);
  } catch (e) {
    // The server names the field in its message (`f_max_hz` must be …; lower `amplitude` …).
    const named = e.field || ((e.message || '').match(/`(\w+)`/) || [])[1] || '';
    showFieldError($('bode-form'), 'bode-error', { message: e.message, field: named === 'at' ? 'at_m' : named });
    return;
  }
  loadJobs().catch(() => {});
}

// ---- the job ---------------------------------------------------------------------------------

function renderJob(job) {
  const running = !!job && (job.state === 'queued' || job.state === 'running');
  $('bode-progress-box').hidden = !running;
  if (running) {
    const p = Math.max(0, Math.min(1, job.progress || 0));
    const pct = Math.round(100 * p);
    const bar = $('bode-progress');
    bar.value = p;
    bar.setAttribute('aria-label', `frequency response ${job.id}: ${job.message || job.state}, ${pct} %`);
    $('bode-progress-text').textContent = `${job.id}: ${job.message || job.state} (${pct} %)`;
  }
  const ended = job && (job.state === 'failed' || job.state === 'cancelled');
  $('bode-job-outcome').textContent = ended ? `${job.id} ${job.state}: ${job.error ? job.error.message : job.message}` : '';
  $('bode-start').disabled = !isOperator() || running;
  $('bode-start-hint').textContent = running ? 'one measurement at a time' : '';
}

// GET /api/jobs: the newest frf job; a newly finished one reloads the measurements and is shown.
async function pollJob() {
  if (!state.role) return;
  let jobs;
  try {
    ({ jobs } = await api('GET', '/api/jobs'));
  } catch (e) {
    if (e.status !== 404) showError('bode-error', e);
    return;
  }
  const frf = jobs.filter((j) => j.kind === 'frf');
  bode.job = frf[0] || null;
  renderJob(bode.job);
  const done = frf.filter((j) => j.state === 'done').map((j) => j.id);
  const key = done.join(',');
  if (key !== bode.doneKey || !bode.loaded) {
    const fresh = bode.loaded ? done.filter((id) => !bode.doneKey.split(',').includes(id)) : [];
    bode.doneKey = key;
    await loadMeasurements(fresh[0]);
    // The one this page started: its result in a note (the tab may be closed by then).
    const r = fresh.includes(bode.mine) && bode.measurements.find((m) => m.id === bode.mine);
    if (r) {
      toast(`Frequency response ${r.id}: bandwidth ${hz(r.bandwidth_hz) ?? '—'} Hz, phase margin ${num(r.phase_margin_deg) ?? '—'}° (model ${hz(r.model?.bandwidth_hz) ?? '—'} Hz, ${num(r.model?.phase_margin_deg) ?? '—'}°)`);
      bode.mine = null;
    }
  }
}

// ---- the measurements ------------------------------------------------------------------------

// GET /api/frf. `show`: a measurement just finished, plotted alone.
export async function loadMeasurements(show) {
  if (!state.role) return;
  let r;
  try {
    r = await api('GET', '/api/frf');
  } catch (e) {
    if (e.status === 404) { bode.loaded = true; renderList(); return; } // an older server
    showError('bode-error', e);
    return;
  }
  bode.loaded = true;
  bode.measurements = r.measurements || [];
  const ids = new Set(bode.measurements.map((m) => m.id));
  if (show && ids.has(show)) bode.selected = [show];
  bode.selected = bode.selected.filter((id) => ids.has(id));
  if (!bode.selected.length && bode.measurements.length) bode.selected = [bode.measurements[0].id];
  renderList();
  renderResult();
}

function renderList() {
  const body = $('bode-list');
  // The row focused (a checkbox ticked by keyboard) keeps the focus across the redraw.
  const focused = body.contains(document.activeElement) ? document.activeElement.dataset.frf : null;
  $('bode-none').hidden = bode.measurements.length > 0;
  $('bode-summary').textContent = bode.measurements.length ? `${bode.measurements.length} kept` : '';
  body.replaceChildren(...bode.measurements.map((m) => {
    const tr = el('tr');
    const i = bode.selected.indexOf(m.id);
    if (i >= 0) tr.className = `shown shown-${i}`;
    const check = el('td');
    const box = Object.assign(el('input'), { type: 'checkbox', checked: i >= 0 });
    box.dataset.frf = m.id;
    box.setAttribute('aria-label', `plot ${m.id}`);
    box.addEventListener('change', () => toggle(m.id, box.checked));
    check.append(box);
    if (i >= 0) check.append(el('i', `sw shown-sw shown-sw-${i}`));
    const idCell = el('td', '', m.id);
    tr.append(idCell, check, el('td', '', clock(m.finished_unix_ms)),
      el('td', '', `${m.input === 'force' ? 'force' : 'reference'} ${m.axis}`), el('td', '', law(m)),
      el('td', '', amplitudeText(m)), el('td', '', `${hz(m.f_min_hz)}–${hz(m.f_max_hz)}`),
      el('td', '', hz(m.bandwidth_hz) ?? '—'), el('td', '', num(m.phase_margin_deg) ?? '—'));
    return tr;
  }));
  if (focused) body.querySelector(`[data-frf="${CSS.escape(focused)}"]`)?.focus();
}

// Tick or untick a measurement: at most MAX_SHOWN, the oldest ticked dropped.
function toggle(id, on) {
  bode.selected = bode.selected.filter((s) => s !== id);
  if (on) bode.selected.push(id);
  while (bode.selected.length > MAX_SHOWN) bode.selected.shift();
  renderList();
  renderResult();
}

const shownReports = () => bode.selected.map((id) => bode.measurements.find((m) => m.id === id)).filter(Boolean);

// ---- the plot --------------------------------------------------------------------------------

// Axis labels at 1, 2 and 5 of each decade (the grid keeps every line).
function logTicks(u, splits) {
  return splits.map((v) => {
    if (!(v > 0)) return '';
    const mant = v / 10 ** Math.floor(Math.log10(v) + 1e-9);
    return [1, 2, 5].some((k) => Math.abs(mant - k) < 1e-6) ? String(+v.toPrecision(3)) : '';
  });
}

// Every split of the log axis kept (uPlot drops those it finds crowded): a grid line at each
// 1…9 of a decade, labelled by logTicks.
const allSplits = (u, splits) => splits;

// A padded range around the data (never empty).
function padRange(min, max, pad, floor = 1) {
  if (min == null || max == null) return [-1, 1];
  const span = Math.max(max - min, floor);
  return [min - pad * span, max + pad * span];
}

// Horizontal reference lines drawn over a plot: [value, label] (the label under the line at
// the left, where the curves of a closed loop lie flat, away from its roll-off).
function refLines(lines) {
  return (u) => {
    const { ctx } = u;
    const { left, top, width, height } = u.bbox;
    ctx.save();
    ctx.strokeStyle = css('--muted');
    ctx.fillStyle = css('--muted');
    ctx.lineWidth = 1;
    ctx.setLineDash([2, 3]);
    ctx.font = `${Math.round(10 * devicePixelRatio)}px system-ui, sans-serif`;
    for (const [v, label] of lines()) {
      const y = u.valToPos(v, 'y', true);
      if (!(y >= top && y <= top + height)) continue;
      ctx.beginPath();
      ctx.moveTo(left, y);
      ctx.lineTo(left + width, y);
      ctx.stroke();
      // Under the line, or over it near the bottom edge.
      const below = y + 12 * devicePixelRatio <= top + height;
      if (label) ctx.fillText(label, left + 40 * devicePixelRatio, below ? y + 11 * devicePixelRatio : y - 3 * devicePixelRatio);
    }
    ctx.restore();
  };
}

// The three plots' data: one x (every measurement's frequencies joined) and per measurement
// the measured line, the model (dashed) and the low-coherence points (rings only).
function plotData(reports) {
  const tables = reports.map((r) => {
    const f = r.frequencies_hz;
    const low = r.low_coherence || r.coherence.map((c) => c < threshold(r));
    const mark = (ys) => ys.map((y, i) => (low[i] ? y : null));
    const model = (ys) => (ys && ys.length === f.length ? ys : f.map(() => null));
    return [f, r.magnitude_db, model(r.model_magnitude_db), mark(r.magnitude_db),
      r.phase_deg, model(r.model_phase_deg), mark(r.phase_deg), r.coherence, mark(r.coherence)];
  });
  const joined = tables.length === 1 ? tables[0] : uPlot.join(tables);
  // Columns: x, then per measurement 8 (mag, model mag, mag low, phase, model phase, phase low,
  // coherence, coherence low).
  const x = joined[0];
  return {
    x,
    mag: [x, ...reports.flatMap((_, i) => [joined[1 + 8 * i], joined[2 + 8 * i], joined[3 + 8 * i]])],
    phase: [x, ...reports.flatMap((_, i) => [joined[4 + 8 * i], joined[5 + 8 * i], joined[6 + 8 * i]])],
    coherence: [x, ...reports.flatMap((_, i) => [joined[7 + 8 * i], joined[8 + 8 * i]])],
  };
}

function makePlots(reports) {
  for (const p of Object.values(bode.plots || {})) p.destroy();
  const ink = css('--ink');
  const grid = css('--line');
  const panelBg = css('--panel');
  const cs = colours();
  const axis = { stroke: ink, grid: { stroke: grid }, ticks: { stroke: grid } };
  const width = $('bode-mag').clientWidth || 380;
  const fMin = Math.min(...reports.map((r) => r.frequencies_hz[0]));
  const fMax = Math.max(...reports.map((r) => r.frequencies_hz[r.frequencies_hz.length - 1]));
  // Log x (uPlot's distr 3), over the data's band exactly (not whole decades); zoom passes through.
  const x = { time: false, distr: 3, log: 10, range: (u, a, b) => [a ?? fMin, b ?? fMax] };
  const line = (c, label, dash) => ({ label, stroke: c, width: dash ? 1.2 : 1.6, dash, spanGaps: true, points: { show: false } });
  const rings = (c, label) => ({
    label, stroke: c, width: 0, paths: () => null, spanGaps: false,
    points: { show: true, size: 7, width: 1.5, stroke: c, fill: panelBg },
  });
  const series = (kind) => [{ label: 'f [Hz]' }, ...reports.flatMap((r, i) => {
    const c = cs[i];
    if (kind === 'coherence') return [line(c, `${r.id} coherence`), rings(c, `${r.id} low coherence`)];
    return [line(c, `${r.id} measured`), line(c, `${r.id} model`, [6, 4]), rings(c, `${r.id} low coherence`)];
  })];
  const sync = { key: 'trident-bode', setSeries: false };
  // A drag zooms all three (uPlot's sync replays it; setSelect makes sure), a double-click
  // shows the whole band again.
  const plots = {};
  const zoom = (u) => {
    if (u.select.width <= 0) return;
    for (const q of Object.values(plots)) if (q !== u) q.setScale('x', { min: u.scales.x.min, max: u.scales.x.max });
  };
  const hover = { hooks: { setCursor: [(u) => showHover(u, reports)], setSelect: [zoom] } };
  const common = (height, yLabel, ySize, showX) => ({
    width, height, legend: { show: false },
    cursor: { sync, drag: { x: true, y: false, setScale: true }, points: { show: false } },
    axes: [
      showX ? { ...axis, values: logTicks, filter: allSplits, label: 'frequency [Hz]', size: 40, labelSize: 16 } : { ...axis, values: () => [], filter: allSplits, size: 6 },
      { ...axis, label: yLabel, size: ySize, labelSize: 16 },
    ],
    ...hover,
  });
  const magLines = () => (reports.every((r) => r.input !== 'force') ? [[0, ''], [-3, '−3 dB']] : []);
  const mag = new uPlot({
    ...common(170, 'magnitude [dB]', 48, false),
    scales: { x, y: { range: (u, a, b) => padRange(a, b, 0.08, 6) } },
    series: series('mag'),
    hooks: { ...hover.hooks, draw: [refLines(magLines)] },
  }, null, $('bode-mag'));
  const phase = new uPlot({
    ...common(140, 'phase [°]', 48, false),
    scales: { x, y: { range: (u, a, b) => padRange(a, b, 0.08, 30) } },
    axes: [{ ...axis, values: () => [], filter: allSplits, size: 6 }, { ...axis, label: 'phase [°]', size: 48, labelSize: 16, incrs: [15, 30, 45, 90, 180, 360] }],
    series: series('phase'),
    hooks: { ...hover.hooks, draw: [refLines(() => [[-180, '−180°']])] },
  }, null, $('bode-phase'));
  const coherence = new uPlot({
    ...common(130, 'coherence', 48, true),
    scales: { x, y: { range: () => [0, 1.05] } },
    axes: [{ ...axis, values: logTicks, filter: allSplits, label: 'frequency [Hz]', size: 40, labelSize: 16 },
      { ...axis, label: 'coherence', size: 48, labelSize: 16, incrs: [0.25, 0.5], values: (u, v) => v.map((t) => t.toFixed(2)) }],
    series: series('coherence'),
    hooks: { ...hover.hooks, draw: [refLines(() => [[threshold(reports[0]), `${threshold(reports[0])}`]])] },
  }, null, $('bode-coherence'));
  Object.assign(plots, { mag, phase, coherence });
  for (const p of Object.values(plots)) {
    p.over.addEventListener('dblclick', () => { for (const q of Object.values(plots)) q.setScale('x', { min: fMin, max: fMax }); });
  }
  return plots;
}

// The values under the pointer, in one line under the plots.
function showHover(u, reports) {
  const i = u.cursor.idx;
  const line = $('bode-hover');
  const d = bode.data;
  if (i == null || !d) { line.innerHTML = '&nbsp;'; return; }
  const f = d.x[i];
  const v = (x, digits, unit) => (x == null ? '—' : `${num(x, digits)}${unit}`);
  const parts = reports.map((r, k) => {
    const at = (j) => columns(d, k, j)[i];
    return `${r.id} ${v(at(0), 1, ' dB')} ${v(at(3), 0, '°')} coh ${v(at(6), 2, '')} (model ${v(at(1), 1, ' dB')} ${v(at(4), 0, '°')})`;
  });
  line.textContent = `${f == null ? '' : `${+f.toPrecision(3)} Hz: `}${parts.join(' · ')}`;
}

// Column j of measurement k (0 mag, 1 model mag, 2 mag low, 3 phase, 4 model phase, 5 phase
// low, 6 coherence, 7 coherence low).
function columns(d, k, j) {
  if (j < 3) return d.mag[1 + 3 * k + j];
  if (j < 6) return d.phase[1 + 3 * k + (j - 3)];
  return d.coherence[1 + 2 * k + (j - 6)];
}

// A line per measurement in its colour, and one key: solid measured, dashed model, rings where
// the coherence is low.
function renderLegend(reports) {
  const cs = colours();
  const items = reports.map((r, i) => {
    const item = el('li');
    const sw = el('i', 'sw line');
    sw.style.background = cs[i];
    item.append(sw, el('b', '', r.id), el('span', '', `${law(r)}, ${r.input === 'force' ? 'force' : 'reference'} on ${r.axis}, ${amplitudeText(r)}`));
    return item;
  });
  const key = el('li', 'key');
  key.append(el('i', 'sw line'), el('span', '', 'measured'), el('i', 'sw dashed'), el('span', '', 'model'),
    el('i', 'sw ring'), el('span', '', `coherence < ${threshold(reports[0])} (kept, marked)`));
  $('bode-legend').replaceChildren(...items, key);
}

// The margins, measured beside the model: a column pair per measurement shown, under its id.
function renderMargins(reports) {
  const cs = colours();
  const top = el('tr');
  const corner = el('th', '', 'quantity');
  corner.rowSpan = 2;
  corner.scope = 'col';
  top.append(corner);
  const sub = el('tr');
  for (const [i, r] of reports.entries()) {
    const th = el('th', 'group', r.id);
    th.colSpan = 2;
    th.scope = 'colgroup';
    top.append(th);
    for (const what of ['measured', 'model']) {
      const h = el('th');
      const sw = el('i', `sw ${what === 'model' ? 'dashed' : 'line'}`);
      if (what === 'model') sw.style.setProperty('--c', cs[i]); else sw.style.background = cs[i];
      h.append(sw, what);
      h.scope = 'col';
      sub.append(h);
    }
  }
  $('bode-margins-head').replaceChildren(top, sub);
  const rows = [
    ['bandwidth', 'bandwidth_hz', 'Hz', hz, 'where the magnitude falls 3 dB below its low-frequency value'],
    ['peak', 'resonance_peak_db', 'dB', (v) => num(v, 1), 'the resonance peak: the magnitude\'s maximum'],
    ['gain margin', 'gain_margin_db', 'dB', (v) => num(v, 1), 'of the open loop, at its −180° crossing'],
    ['phase margin', 'phase_margin_deg', '°', (v) => num(v, 1), 'of the open loop, at its 0 dB crossover'],
    ['crossover', 'crossover_hz', 'Hz', hz, 'where the open loop crosses 0 dB'],
    ['phase crossover', 'phase_crossover_hz', 'Hz', hz, 'where the open loop\'s phase crosses −180°'],
  ];
  $('bode-margins').replaceChildren(...rows.map(([label, key, unit, fmt, what]) => {
    const tr = el('tr');
    const th = el('th', '', `${label} [${unit}]`);
    th.scope = 'row';
    th.title = what;
    tr.append(th);
    for (const r of reports) {
      for (const v of [r[key], r.model ? r.model[key] : null]) {
        const text = fmt(v);
        const td = el('td', text === null ? 'none' : '', text ?? '—');
        if (text === null) td.title = r.input === 'force' ? 'not defined for a force input' : 'not measurable in this band';
        tr.append(td);
      }
    }
    return tr;
  }));
}

// What each measurement was, and NCT's amplitude dependence.
function renderAbout(reports) {
  $('bode-about').replaceChildren(...reports.map((r) => el('p', '',
    `${r.id}: ${r.signal} ${r.input === 'force' ? 'force' : 'reference'} on ${r.axis}, ${amplitudeText(r)}, ${hz(r.f_min_hz)}–${hz(r.f_max_hz)} Hz, `
    + `${r.averages} × ${r.duration_s} s${r.at_m ? ` around (${r.at_m.map((v) => v.toFixed(3)).join(', ')}) m` : ''}; ${law(r)}; `
    + `${r.frequencies_hz.length} frequencies, ${(r.low_coherence || []).filter(Boolean).length} of low coherence; finished ${clock(r.finished_unix_ms)}.`
    + `${(r.notes || []).length ? ` Notes: ${r.notes.join('; ')}.` : ''}`)));
  const dependent = reports.filter((r) => r.amplitude_dependent);
  const note = $('bode-amplitude-note');
  note.hidden = dependent.length === 0;
  const laws = [...new Set(dependent.map((r) => LAWS[r.controller] || r.controller))].join(', ');
  note.textContent = dependent.length
    ? `${laws}: the response depends on the amplitude (the nonlinear gains) — ${dependent.map((r) => `${r.id} measured at ${amplitudeText(r)}`).join(', ')}; `
      + 'another amplitude gives another response.'
    : '';
  const m = (v, unit, fmt) => { const t = fmt(v); return t === null ? 'not measurable' : `${t} ${unit}`; };
  $('bode-text').textContent = reports.map((r) => `${r.id}: bandwidth ${m(r.bandwidth_hz, 'Hz', hz)} (model ${m(r.model?.bandwidth_hz, 'Hz', hz)}), `
    + `peak ${m(r.resonance_peak_db, 'dB', num)}, gain margin ${m(r.gain_margin_db, 'dB', num)}, phase margin ${m(r.phase_margin_deg, '°', num)}.`).join(' ');
}

function renderResult() {
  const reports = shownReports();
  $('bode-result').hidden = reports.length === 0;
  window.tridentBode = { shown: reports.map((r) => r.id), plotted: false };
  if (!reports.length) return;
  renderLegend(reports);
  renderMargins(reports);
  renderAbout(reports);
  if ($('bode-panel').hidden) { bode.plotKey = ''; return; } // drawn when the tab opens (it has no width now)
  drawPlots(reports);
}

function drawPlots(reports) {
  const key = JSON.stringify([reports.map((r) => r.id), matchMedia('(prefers-color-scheme: dark)').matches]);
  bode.data = plotData(reports);
  if (key !== bode.plotKey || !bode.plots) {
    bode.plots = makePlots(reports);
    bode.plotKey = key;
  }
  bode.plots.mag.setData(bode.data.mag);
  bode.plots.phase.setData(bode.data.phase);
  bode.plots.coherence.setData(bode.data.coherence);
  window.tridentBode = {
    shown: reports.map((r) => r.id),
    plotted: true,
    series: bode.plots.mag.series.slice(1).map((s) => s.label),
    lowCoherence: reports.map((r) => (r.low_coherence || []).filter(Boolean).length),
    xDistr: bode.plots.mag.scales.x.distr,
  };
}

function fitPlots() {
  if (!bode.plots) return;
  const w = $('bode-mag').clientWidth;
  if (w > 0) for (const p of Object.values(bode.plots)) if (Math.abs(p.width - w) > 1) p.setSize({ width: w, height: p.height });
}

// Start, the input, the tab and the poll.
export function setupBode() {
  $('bode-start').addEventListener('click', start);
  $('bode-input').addEventListener('change', inputChanged);
  window.addEventListener('trident-tab', (e) => {
    if (e.detail !== 'bode') return;
    pollJob();
    requestAnimationFrame(() => { const r = shownReports(); if (r.length) drawPlots(r); });
  });
  new ResizeObserver(fitPlots).observe($('bode-mag'));
  window.matchMedia('(prefers-color-scheme: dark)').addEventListener('change', () => { bode.plotKey = ''; renderResult(); });
  setInterval(() => {
    if ((!$('bode-panel').hidden || bode.mine) && document.visibilityState === 'visible') pollJob();
  }, 1000);
}
