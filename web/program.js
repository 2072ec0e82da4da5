// The Program panel: a motion program (G-code, or a waypoint CSV) in an editor with line
// numbers, checked whole by the server (POST /api/programs: every error on its line and column,
// the duration, length and peak torques timed under the limits); the programs the server keeps
// (open one, delete one); Load (POST /api/trajectory {"program": id}, operator and lease, through
// the same `command` as the Trajectory panel: Start then runs it) and Resume past an M0 pause.
// While this tab shows a checked program, its path is drawn on the mechanism view coloured by
// how close the model's torque comes to the limit. While a program runs (or holds at an M0),
// GET /api/state's `program` is read four times a second and its line is highlighted in the
// editor. The browser tests read window.tridentProgram (what the view drew, the line shown).

import { api } from './api.js';
import { $, css, showError } from './dom.js';
import { clearFieldErrors, fieldNumber, showFieldError } from './fields.js';
import { command } from './lease.js';
import { isOperator, state } from './state.js';
import { openTab } from './tabs.js';
import { showPreview } from './trajectory.js';
import { setOverlay } from './view.js';

// The editor's line height [px] and top padding (style.css's .code-editor has the same).
const LINE_PX = 18;
const PAD_PX = 4;
// How often the running line is read [ms], and only while something runs.
const FOLLOW_MS = 250;
// The view's colours by max |τᵢ| / the torque limit: under 0.6, under 0.8, from 0.8 on.
const RATIO_BANDS = [[0.6, '--ok'], [0.8, '--warn'], [Infinity, '--bad']];

const SAMPLES = {
  gcode: 'G21 G90\nG0 X260 Y250\nG1 X320 Y250 F6000\nM0\nG3 X320 Y250 I-30 J0 F6000\nM2\n',
  waypoints: 'x_m,y_m,speed_m_s,dwell_s\n0.26,0.25,,\n0.32,0.25,0.05,0.5\n0.32,0.28,0.05,\n0.26,0.28,,\n',
};

// What the panel shows: the program checked (GET /api/programs/{id}'s detail) and the form it
// was checked with (edited since: the check is stale), the one this page loaded, the line the
// server said it runs (and whether the motion running is no program), the gutter's marks.
const panel = {
  shown: null,
  checked: null,
  loadedId: null,
  progress: null,
  following: false,
  notProgram: false,
  listLoaded: false,
  marks: { errors: new Map(), warnings: new Map(), run: 0 },
};

const editor = () => $('program-text');
const lineCount = () => editor().value.split('\n').length;
// The form as checked: the text and everything that times it (not the name).
const formKey = () => JSON.stringify(['program-format', 'program-text', 'program-origin-x', 'program-origin-y', 'program-timing', 'program-margin']
  .map((id) => $(id).value));
const fresh = () => !!panel.shown && panel.checked === formKey();

// ---- the editor: gutter, bands, caret -------------------------------------------------------

// One gutter row per line; the marks put back.
function renderGutter() {
  const gutter = $('program-gutter');
  const n = lineCount();
  while (gutter.children.length < n) {
    const row = document.createElement('div');
    row.textContent = String(gutter.children.length + 1);
    gutter.append(row);
  }
  while (gutter.children.length > n) gutter.lastChild.remove();
  gutter.parentElement.style.setProperty('--digits', String(Math.max(2, String(n).length)));
  markGutter();
}

// The gutter's marks (an error, a warning, the running line) and the bands behind the text.
function markGutter() {
  const rows = $('program-gutter').children;
  for (const row of $('program-gutter').querySelectorAll('.err, .warn, .run')) { row.className = ''; row.removeAttribute('title'); }
  const { errors, warnings, run } = panel.marks;
  const mark = (line, cls, title) => {
    const row = rows[line - 1];
    if (!row) return;
    row.classList.add(cls);
    if (title) row.title = title;
  };
  for (const [line, text] of warnings) mark(line, 'warn', text);
  for (const [line, text] of errors) mark(line, 'err', text);
  if (run) mark(run, 'run');
  const bands = [...errors.keys()].map((line) => band(line, 'err'));
  if (run) bands.push(band(run, 'run'));
  $('program-bands').replaceChildren(...bands);
  syncScroll();
}

function band(line, cls) {
  const b = document.createElement('div');
  b.className = `band ${cls}`;
  b.style.top = `${PAD_PX + (line - 1) * LINE_PX}px`;
  return b;
}

// The gutter and the bands follow the text's scroll.
function syncScroll() {
  const ta = editor();
  $('program-gutter').scrollTop = ta.scrollTop;
  $('program-bands').style.transform = `translateY(${-ta.scrollTop}px)`;
}

// The caret to `line`, `column` (1-based), scrolled into view.
function goToLine(line, column = 1) {
  const ta = editor();
  const lines = ta.value.split('\n');
  const l = Math.max(1, Math.min(line, lines.length));
  let offset = 0;
  for (let i = 0; i < l - 1; i++) offset += lines[i].length + 1;
  offset += Math.max(0, Math.min(column - 1, lines[l - 1].length));
  ta.focus();
  ta.setSelectionRange(offset, offset);
  scrollToLine(l, true);
}

// Scroll the editor so that `line` is in view (`always`: a third down even when it is).
function scrollToLine(line, always = false) {
  const ta = editor();
  const top = PAD_PX + (line - 1) * LINE_PX;
  if (!always && top >= ta.scrollTop && top + LINE_PX <= ta.scrollTop + ta.clientHeight) return;
  ta.scrollTop = Math.max(0, top - ta.clientHeight / 3);
  syncScroll();
}

// ---- checking -------------------------------------------------------------------------------

// The request the form describes, or null (a bad number marked at its field).
function programBody() {
  const box = $('program-form');
  clearFieldErrors(box);
  const numbers = ['program-origin-x', 'program-origin-y', 'program-margin'].map((id) => fieldNumber($(id)));
  if (numbers.includes(null)) return null;
  return {
    name: $('program-name').value.trim() || 'program',
    format: $('program-format').value,
    text: editor().value,
    origin_m: [numbers[0], numbers[1]],
    timing: $('program-timing').value,
    torque_margin: numbers[2],
  };
}

// Check: the program kept by the server, what it found shown. A re-check replaces the program
// shown before (unless it is the one loaded), so that editing does not fill the server's list.
async function check() {
  showError('program-error', null);
  const body = programBody();
  if (!body) return;
  const key = formKey();
  $('program-check').disabled = true;
  try {
    const p = await api('POST', '/api/programs', body);
    const previous = panel.shown && panel.shown.id;
    showProgram(p, key);
    if (previous && previous !== p.id && previous !== panel.loadedId) {
      await api('DELETE', `/api/programs/${encodeURIComponent(previous)}`).catch(() => {});
    }
    loadPrograms();
  } catch (e) {
    showFieldError($('program-form'), 'program-error', e);
  } finally {
    $('program-check').disabled = !isOperator();
  }
}

// A checked program shown (`key`: the form as it was checked): its verdict and figures, its
// errors and warnings on their lines, its path on the view.
function showProgram(p, key = formKey()) {
  panel.shown = p;
  panel.checked = key;
  panel.marks.errors = byLine(p.errors);
  panel.marks.warnings = byLine(p.warnings);
  renderGutter();
  renderDiagnostics('program-errors', p.errors);
  renderDiagnostics('program-warnings', p.warnings);
  $('program-errors-title').hidden = p.errors.length === 0;
  $('program-warnings-title').hidden = p.warnings.length === 0;
  renderVerdict();
  drawOnView();
  updateButtons();
}

// Diagnostics by line (the gutter's tooltip: each of the line's, by column).
function byLine(list) {
  const lines = new Map();
  for (const d of list) lines.set(d.line, [lines.get(d.line), `column ${d.column}: ${d.message}`].filter(Boolean).join('; '));
  return lines;
}

// The list of errors (or warnings): each a button that puts the caret on its line and column.
function renderDiagnostics(id, list) {
  $(id).replaceChildren(...list.map((d) => {
    const li = document.createElement('li');
    const b = document.createElement('button');
    b.type = 'button';
    b.className = 'link';
    b.textContent = `line ${d.line}, column ${d.column}: ${d.message}`;
    b.addEventListener('click', () => goToLine(d.line, d.column));
    li.append(b);
    return li;
  }));
}

const fmt = (v, digits) => (v == null ? '—' : v.toFixed(digits));

// Valid or not, and a valid program's figures: duration, length, peak speed, the peak torque
// of each actuator against the limit it was held to, the time the check took.
function renderVerdict() {
  const p = panel.shown;
  const verdict = $('program-verdict');
  const figures = $('program-figures');
  if (!p) { verdict.textContent = ''; verdict.className = 'program-verdict'; figures.replaceChildren(); return; }
  const n = p.errors.length;
  const stale = fresh() ? '' : ' — edited since: Check again';
  verdict.className = `program-verdict ${p.valid ? 'valid' : 'invalid'}${fresh() ? '' : ' outdated'}`;
  verdict.textContent = `${p.id} ${p.valid ? 'valid' : `invalid: ${n} error${n === 1 ? '' : 's'}`}${stale}`;
  const s = p.summary;
  const rows = [['checked in', `${fmt(p.compute_ms, 1)} ms`]];
  if (p.valid && s) {
    const limit = s.torque_bound_nm / p.torque_margin;
    rows.unshift(
      ['duration', `${fmt(p.duration_s, 2)} s (${s.moves} move${s.moves === 1 ? '' : 's'})`],
      ['length', `${fmt(p.length_m * 1000, 1)} mm`],
      ['peak speed', `${fmt(p.peak_speed_m_s, 3)} m/s`],
      ['peak torque', `${p.peak_torque_nm.map((t) => Math.abs(t).toFixed(2)).join(' / ')} N·m of ${fmt(s.torque_bound_nm, 2)} ` +
        `(${Math.round(p.torque_margin * 100)} % of the ${fmt(limit, 2)} N·m limit)`],
    );
  }
  figures.replaceChildren(...rows.flatMap(([k, v]) => {
    const dt = document.createElement('dt');
    dt.textContent = k;
    const dd = document.createElement('dd');
    dd.textContent = v;
    return [dt, dd];
  }));
}

// ---- the path on the mechanism view ---------------------------------------------------------

const bandOf = (ratio) => RATIO_BANDS.findIndex(([under]) => ratio < under);

// The preview drawn on the view while this tab is open, the program is checked and unedited,
// and "on the view" is ticked; otherwise removed.
function drawOnView() {
  const p = panel.shown;
  const on = openTab() === 'program' && $('program-on-view').checked && fresh() && p && p.valid && p.preview.length > 1;
  if (!on) {
    window.tridentProgram = { ...window.tridentProgram, drawn: null };
    setOverlay('program', null);
    return;
  }
  setOverlay('program', (ctx, P) => drawPreview(ctx, P, p.preview));
}

// The preview as a polyline, each stretch in its torque band's colour; what was drawn (a few
// points in canvas pixels with their colour) goes to window.tridentProgram.
function drawPreview(ctx, P, points) {
  const colours = RATIO_BANDS.map(([, name]) => css(name));
  const samples = [];
  ctx.save();
  ctx.lineWidth = 3;
  ctx.lineCap = 'round';
  ctx.lineJoin = 'round';
  let i = 0;
  while (i < points.length - 1) {
    const b = bandOf(points[i].torque_ratio);
    ctx.beginPath();
    ctx.moveTo(...P(points[i].position_m));
    let j = i;
    while (j < points.length - 1 && bandOf(points[j].torque_ratio) === b) {
      j += 1;
      ctx.lineTo(...P(points[j].position_m));
    }
    ctx.strokeStyle = colours[b];
    ctx.stroke();
    const mid = points[Math.floor((i + j) / 2)];
    samples.push({ at: P(mid.position_m), band: b, colour: colours[b], ratio: mid.torque_ratio });
    i = j;
  }
  drawLegend(ctx, colours);
  ctx.restore();
  window.tridentProgram = { ...window.tridentProgram, drawn: { id: panel.shown.id, points: points.length, samples } };
}

// The colours' key in the view's bottom-left corner, above the scale bar (the error inset
// keeps to the other corners).
function drawLegend(ctx, colours) {
  const H = ctx.canvas.getBoundingClientRect().height || ctx.canvas.height;
  const y = H - 52;
  ctx.font = '11px system-ui';
  ctx.textBaseline = 'middle';
  ctx.fillStyle = css('--muted');
  ctx.fillText('program, max |τ| / limit:', 20, y);
  let x = 20 + ctx.measureText('program, max |τ| / limit:').width + 8;
  ['< 60 %', '60–80 %', '≥ 80 %'].forEach((label, i) => {
    ctx.strokeStyle = colours[i];
    ctx.beginPath(); ctx.moveTo(x, y); ctx.lineTo(x + 16, y); ctx.stroke();
    ctx.fillStyle = css('--muted');
    ctx.fillText(label, x + 20, y);
    x += 20 + ctx.measureText(label).width + 10;
  });
  ctx.textBaseline = 'alphabetic';
}

// ---- loading, running, resuming -------------------------------------------------------------

// Load: the checked program becomes the trajectory (with its approach), drawn and described
// as the Trajectory panel's are; Start runs it.
async function load() {
  const p = panel.shown;
  if (!p || !fresh() || !p.valid) return;
  try {
    const body = { program: p.id };
    const r = await command(() => api('POST', '/api/trajectory', body), 'program-error');
    state.loadedBody = body;
    state.loadedVersion = r.version;
    panel.loadedId = p.id;
    showPreview(r, ` — program ${p.id}`);
    $('program-progress').textContent = `${p.id} loaded as v${r.version}: Start runs it`;
  } catch { /* shown by command */ }
}

const resume = () => command(() => api('POST', '/api/motion/resume'), 'program-error').then(followProgram).catch(() => {});

// Read the running line while a program runs or holds (and once after it stops, to say so);
// a motion that is no program is asked about once.
async function followProgram() {
  const mode = state.latest && state.latest.mode;
  const moving = mode === 'running' || mode === 'stopping';
  const was = panel.progress && panel.progress.running;
  if (!moving) panel.notProgram = false;
  if (!state.role || panel.following || !(moving || was) || (moving && panel.notProgram && !was)) return;
  panel.following = true;
  try {
    const { program } = await api('GET', '/api/state');
    panel.notProgram = moving && !(program && program.running);
    showProgress(program);
  } catch { /* the status bar says when the server is gone */ }
  finally { panel.following = false; }
}

// The M0 a program holds at: the server names the line it has run up to (the move before the
// M0), so the first line from there that reads M0 (comments left out) when the editor shows
// the program checked; else the line the server names.
function pauseLine(line) {
  if (!fresh() || $('program-format').value !== 'gcode') return line;
  const lines = editor().value.split('\n');
  for (let i = line - 1; i < lines.length; i++) {
    const code = lines[i].replace(/\([^)]*\)/g, ' ').replace(/;.*$/, '');
    if (/(^|[^A-Z])M\s*0*0(?![\d.])/i.test(code)) return i + 1;
  }
  return line;
}

// GET /api/state's `program`: its line highlighted (when it is the one shown), the line and the
// pause in words, Resume enabled while it holds.
function showProgress(given) {
  const before = panel.progress;
  const mine = given && panel.shown && given.id === panel.shown.id;
  const pr = given && given.paused && mine ? { ...given, line: pauseLine(given.line) } : given;
  panel.progress = pr;
  const run = pr && pr.running && mine ? pr.line : 0;
  if (run !== panel.marks.run) {
    panel.marks.run = run;
    markGutter();
    if (run) scrollToLine(run);
  }
  let text = '';
  if (pr && pr.paused) text = `${pr.id}: paused at M0 (line ${pr.line}) — Resume goes on`;
  else if (pr && pr.running) text = `${pr.id}: running, line ${pr.line}`;
  else if (before && before.running) text = `${before.id}: ended after line ${before.line}`;
  if (text) $('program-progress').textContent = text;
  const note = pr && pr.paused ? text : before && before.running && !(pr && pr.running) ? text : null;
  if (note !== null && $('program-note').textContent !== note) $('program-note').textContent = note;
  $('program-progress').classList.toggle('paused', !!(pr && pr.paused));
  window.tridentProgram = { ...window.tridentProgram, line: run, paused: !!(pr && pr.paused) };
  updateButtons();
}

// Check needs the operator; Load a checked, valid, unedited program; Resume a pause.
function updateButtons() {
  const op = isOperator();
  const set = (id, disabled, why) => {
    const b = $(id);
    if (b.disabled !== disabled) b.disabled = disabled;
    const title = !op ? 'needs the operator token (viewers watch, stop and e-stop)' : disabled ? why : '';
    if (b.title !== title) b.title = title;
  };
  const p = panel.shown;
  set('program-load', !op || !p || !p.valid || !fresh(), !p ? 'Check the program first' : !p.valid ? 'the program has errors' : 'edited since the check: Check again');
  set('program-resume', !op || !(panel.progress && panel.progress.paused), 'no program holds at an M0 pause');
}

// ---- the programs the server keeps ----------------------------------------------------------

// GET /api/programs, as a table: open one into the editor, delete one.
async function loadPrograms() {
  if (!state.role) return;
  panel.listLoaded = true;
  try {
    const list = await api('GET', '/api/programs');
    renderList(list);
    showError('program-list-error', null);
  } catch (e) {
    showError('program-list-error', e);
  }
}

function cell(tr, content) {
  const td = document.createElement('td');
  if (content instanceof Node) td.append(content); else td.textContent = content;
  tr.append(td);
}

function smallButton(text, label, onClick, operatorOnly) {
  const b = document.createElement('button');
  b.type = 'button';
  b.className = 'link';
  b.textContent = text;
  b.setAttribute('aria-label', label);
  if (operatorOnly && !isOperator()) { b.disabled = true; b.title = 'needs the operator token'; }
  b.addEventListener('click', onClick);
  return b;
}

function renderList({ programs, max_programs: max }) {
  $('program-kept').textContent = `${programs.length} of ${max} kept`;
  $('program-none').hidden = programs.length > 0;
  $('program-list').replaceChildren(...[...programs].reverse().map((p) => {
    const tr = document.createElement('tr');
    if (panel.shown && p.id === panel.shown.id) tr.setAttribute('aria-current', 'true');
    cell(tr, p.id);
    cell(tr, smallButton('open', `Open ${p.id}`, () => openProgram(p.id)));
    cell(tr, p.name);
    cell(tr, p.format === 'gcode' ? 'G-code' : 'CSV');
    cell(tr, p.valid ? `valid, ${fmt(p.duration_s, 2)} s` : `${p.errors.length} error${p.errors.length === 1 ? '' : 's'}`);
    cell(tr, smallButton('delete', `Delete ${p.id}`, () => deleteProgram(p.id), true));
    return tr;
  }));
}

// A kept program into the editor, its form and its verdict.
async function openProgram(id) {
  try {
    const p = await api('GET', `/api/programs/${encodeURIComponent(id)}`);
    editor().value = p.text;
    $('program-name').value = p.name;
    $('program-format').value = p.format;
    $('program-origin-x').value = String(p.origin_m[0]);
    $('program-origin-y').value = String(p.origin_m[1]);
    $('program-timing').value = p.timing;
    $('program-margin').value = String(p.torque_margin);
    showOriginFields();
    editor().scrollTop = 0;
    showProgram(p);
    loadPrograms();
  } catch (e) {
    showError('program-list-error', e);
  }
}

async function deleteProgram(id) {
  try {
    await api('DELETE', `/api/programs/${encodeURIComponent(id)}`);
    if (panel.shown && panel.shown.id === id) clearShown();
    loadPrograms();
  } catch (e) {
    showError('program-list-error', e);
  }
}

// The program shown deleted: no verdict, marks or path left.
function clearShown() {
  panel.shown = null;
  panel.marks.errors = new Map();
  panel.marks.warnings = new Map();
  markGutter();
  for (const id of ['program-errors', 'program-warnings']) $(id).replaceChildren();
  for (const id of ['program-errors-title', 'program-warnings-title']) $(id).hidden = true;
  renderVerdict();
  drawOnView();
  updateButtons();
}

// ---- wiring -----------------------------------------------------------------------------------

// An edit: the gutter follows; the check, the path on the view and Load wait for a new Check.
function onEdit() {
  renderGutter();
  renderVerdict();
  drawOnView();
  updateButtons();
}

// The format chosen: the other format's sample is swapped for this one's (a program typed in
// stays).
function onFormat() {
  const other = Object.entries(SAMPLES).find(([k]) => k !== $('program-format').value)[1];
  if (editor().value === other) {
    editor().value = SAMPLES[$('program-format').value];
    onEdit();
  }
  showOriginFields();
}

// A waypoint file is in the robot frame already: no origin.
function showOriginFields() {
  for (const id of ['program-origin-box', 'program-origin-y-box']) $(id).hidden = $('program-format').value !== 'gcode';
}

// The trajectory form touched after a program was loaded: Start runs the form's selection
// again, not the program.
function onTrajectoryForm() {
  if (state.loadedBody && state.loadedBody.program != null) state.loadedBody = null;
}

// The editor with its sample, the buttons, the follow-up of a running program, and the path on
// the view while this tab is open.
export function setupProgram() {
  editor().value = SAMPLES.gcode;
  renderGutter();
  for (const ev of ['input', 'change']) $('program-form').addEventListener(ev, onEdit);
  editor().addEventListener('scroll', syncScroll);
  $('program-format').addEventListener('change', onFormat);
  $('program-check').addEventListener('click', check);
  $('program-load').addEventListener('click', load);
  $('program-resume').addEventListener('click', resume);
  $('program-on-view').addEventListener('change', drawOnView);
  $('program-refresh').addEventListener('click', loadPrograms);
  for (const ev of ['input', 'change']) $('trajectory-panel').addEventListener(ev, onTrajectoryForm);
  window.addEventListener('trident-tab', (e) => {
    drawOnView();
    if (e.detail === 'program') loadPrograms();
  });
  window.tridentProgram = { drawn: null, line: 0, paused: false };
  setInterval(() => {
    if (openTab() === 'program' && state.role && !panel.listLoaded) loadPrograms();
    if (!state.role) panel.listLoaded = false;
    updateButtons();
    followProgram();
  }, FOLLOW_MS);
  updateButtons();
}
