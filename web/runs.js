// The recorded runs: the list (the run id stays in view as the table scrolls sideways, the
// downloads beside it; how each ended, RMS and peak values), downloads (CSV, rerun's
// .rrd, MCAP), two runs compared on one plot, and a run replayed or re-simulated: Replay runs
// its recorded inputs through the loop again and compares every cycle bit for bit; What if…
// re-simulates its commands with another law, other gains or another plant (a new run) and
// overlays the two runs' errors and torques (POST /api/runs/{id}/replay, a job followed here).

import { api, apiBlob, apiText } from './api.js';
import { $, css, showError } from './dom.js';
import { clearFieldErrors, setFieldError, showFieldError } from './fields.js';
import { isOperator, state } from './state.js';

const KIND_LABELS = { nct: 'NCT', ct: 'CT', apd: 'APD', pd: 'PD', npd: 'NPD' };
const VIEWER_TITLE = 'needs the operator token (viewers watch, stop and e-stop)';

// The runs listed, by id (the what-if dialog reads the run's laws from it).
let listed = new Map();
// Runs whose replay is being followed (their Replay button stays disabled across reloads).
const replaying = new Set();
// What the browser tests read: the last replay's and what-if's outcome, what was plotted.
const shown = { replay: null, whatIf: null };
window.tridentRuns = shown;

// GET /api/runs: the last 30, with their end flagged when it was not clean.
export async function loadRuns() {
  if (!state.role) return;
  const { runs, retention } = await api('GET', '/api/runs');
  $('runs-retention').textContent = retentionText(retention);
  listed = new Map(runs.map((r) => [r.id, r]));
  const body = $('runs');
  body.innerHTML = '';
  const um = (m) => (m * 1e6).toFixed(0);
  const cell = (text, className) => { const td = document.createElement('td'); td.textContent = text; if (className) td.className = className; return td; };
  for (const r of runs.slice(0, 30)) {
    const s = r.summary;
    const tr = document.createElement('tr');
    const check = document.createElement('td');
    check.innerHTML = `<input type="checkbox" data-run="${r.id}" aria-label="compare ${r.id}">`;
    const started = new Date(r.started_unix_ms);
    const duration = r.ended_unix_ms ? `${((r.ended_unix_ms - r.started_unix_ms) / 1000).toFixed(1)} s` : 'recording';
    // The end told apart (end_kind: completed, stopped by the operator, disabled mid-run,
    // e-stop, a fault with its kind); anything but a clean end (and a recording that is not
    // whole) flagged.
    const kind = r.end_kind || (r.status === 'recording' ? 'running' : '');
    const reason = r.end_reason || kind || r.status;
    const bad = ['fault', 'estop', 'disabled'].includes(kind) || /fault|estop|e-stop/.test(reason)
      || (r.status !== 'complete' && r.status !== 'recording');
    const ended = `${bad ? '⚠ ' : ''}${reason}${r.status !== 'complete' && r.status !== 'recording' ? ` (${r.status}${r.failure ? `: ${r.failure}` : ''})` : ''}`;
    const downloads = document.createElement('td');
    downloads.innerHTML = `<button type="button" class="link" data-csv="${r.id}" aria-label="CSV of ${r.id}">CSV</button>` +
      `<button type="button" class="link" data-rrd="${r.id}" aria-label="rerun recording of ${r.id}" title="rerun recording: open with rerun FILE.rrd">rrd</button>` +
      `<button type="button" class="link" data-mcap="${r.id}" aria-label="MCAP recording of ${r.id}" title="MCAP recording: open in Foxglove">mcap</button>` +
      // A run still recording has no whole record to replay yet; a what-if's run is a
      // re-simulation without a replay record of its own (its origin is named instead).
      (r.status === 'recording' ? '' : r.derived_from ? '' : replayButtons(r.id));
    const idCell = cell(r.id);
    if (r.derived_from) {
      const from = document.createElement('small');
      from.className = 'derived';
      from.textContent = ` what-if of ${r.derived_from}`;
      idCell.appendChild(from);
    }
    tr.append(idCell, downloads, check, cell(`${started.toLocaleDateString()} ${started.toLocaleTimeString()}`), cell(duration),
      cell(ended, bad ? 'flag' : ''), cell([...new Set(r.controllers)].join('→')), cell(r.trajectories.join(', ')),
      cell(s ? `${um(s.rms_error_m[0])}/${um(s.rms_error_m[1])}` : '—'), cell(s ? um(Math.max(...s.max_error_m)) : '—'),
      cell(s ? Math.max(...s.peak_torque_nm).toFixed(1) : '—'));
    body.appendChild(tr);
  }
  for (const a of body.querySelectorAll('[data-csv]')) a.addEventListener('click', () => downloadCsv(a.dataset.csv));
  for (const a of body.querySelectorAll('[data-rrd]')) a.addEventListener('click', () => downloadRecording(a.dataset.rrd, 'rrd'));
  for (const a of body.querySelectorAll('[data-mcap]')) a.addEventListener('click', () => downloadRecording(a.dataset.mcap, 'mcap'));
  for (const b of body.querySelectorAll('[data-replay]')) b.addEventListener('click', () => replayRun(b.dataset.replay));
  for (const b of body.querySelectorAll('[data-whatif]')) b.addEventListener('click', () => openWhatIf(b.dataset.whatif));
  for (const c of body.querySelectorAll('[data-run]')) c.addEventListener('change', updateCompare);
  updateCompare();
}

// Replay and What if… of run `id`: operator commands (data-operator: the session enables them
// by role; a viewer sees them disabled, the title saying why).
function replayButtons(id) {
  const off = isOperator() ? '' : ` disabled title="${VIEWER_TITLE}"`;
  const busy = replaying.has(id) ? ' disabled' : '';
  return `<button type="button" class="small" data-operator data-replay="${id}" aria-label="Replay ${id}"${off || busy}>Replay</button>` +
    `<button type="button" class="small" data-operator data-whatif="${id}" aria-label="What if… ${id}"${off}>What if…</button>`;
}

// What the runs directory keeps (recorder.max_runs, recorder.max_total_bytes) and holds.
export function retentionText({ max_runs: runs, max_total_bytes: bytes, total_bytes: now }) {
  const size = (b) => (b >= 1e9 ? `${(b / 1e9).toFixed(1)} GB` : `${(b / 1e6).toFixed(1)} MB`);
  const limits = [runs ? `the newest ${runs} runs` : null, bytes ? `at most ${size(bytes)}` : null].filter(Boolean);
  const keeps = limits.length ? `Keeps ${limits.join(', ')} (oldest deleted first)` : 'Keeps every run (no retention limit)';
  return `${keeps}; ${size(now)} on disk now.`;
}

function checkedRuns() {
  return [...document.querySelectorAll('[data-run]:checked')].map((c) => c.dataset.run);
}
function updateCompare() { $('compare').disabled = checkedRuns().length !== 2; }

const fetchCsv = (id) => apiText(`/api/runs/${encodeURIComponent(id)}/samples.csv`);

async function downloadCsv(id) {
  const text = await fetchCsv(id);
  const url = URL.createObjectURL(new Blob([text], { type: 'text/csv' }));
  const a = Object.assign(document.createElement('a'), { href: url, download: `${id}.csv` });
  a.click();
  setTimeout(() => URL.revokeObjectURL(url), 1000);
}

// A run's recording: `rrd` (rerun) or `mcap` (Foxglove, the mcap libraries).
async function downloadRecording(id, ext) {
  let blob;
  try { blob = await apiBlob(`/api/runs/${id}/recording.${ext}`); } catch { return; }
  const url = URL.createObjectURL(blob);
  const a = Object.assign(document.createElement('a'), { href: url, download: `${id}.${ext}` });
  a.click();
  setTimeout(() => URL.revokeObjectURL(url), 1000);
}

// A run's samples.csv as columns: time [s], errors [µm], torques [N·m]. `runningOnly` (Compare)
// keeps the rows while running and times them from the first; otherwise every row, timed from
// the run's first (a what-if and its run share the clock, so their rows line up).
function parseRun(text, { runningOnly = true } = {}) {
  const lines = text.trim().split('\n');
  const header = lines[0].split(',');
  const col = (n) => header.indexOf(n);
  const [it, im] = [col('t'), col('mode')];
  const rows = lines.slice(1).map((l) => l.split(',')).filter((r) => !runningOnly || r[im] === 'running');
  const t0 = rows.length ? Number(rows[0][it]) : 0;
  const column = (name, scale = 1) => { const i = col(name); return rows.map((r) => (i < 0 ? null : Number(r[i]) * scale)); };
  return {
    // Rounded to the µs: uPlot.join matches the two runs' times exactly.
    t: rows.map((r) => Math.round((Number(r[it]) - t0) * 1e6) / 1e6),
    ex: column('ex', 1e6),
    ey: column('ey', 1e6),
    tau: [column('tau1'), column('tau2'), column('tau3')],
  };
}

// The two runs checked, their tracking errors on one plot from each run's start, and a table.
async function compareRuns() {
  const ids = checkedRuns();
  const [a, b] = await Promise.all(ids.map(fetchCsv)).then((t) => t.map((x) => parseRun(x)));
  const { runs } = await api('GET', '/api/runs');
  const meta = ids.map((id) => runs.find((r) => r.id === id));
  // Each run on its own time from its start; uPlot.join aligns them (gaps where one has ended).
  const data = uPlot.join([[a.t, a.ex, a.ey], [b.t, b.ex, b.ey]]);
  const label = (m) => `${m.id.slice(-9)} ${[...new Set(m.controllers)].join('→')}`;
  $('compare-plot').innerHTML = '';
  $('compare-dialog').showModal();
  new uPlot({
    title: 'Tracking error while running, from each run\'s start', width: $('compare-plot').clientWidth || 900, height: 300,
    scales: { x: { time: false } },
    axes: [{ label: 'time since start [s]' }, { label: 'error [µm]', size: 60 }],
    series: [{ label: 't' },
      { label: `ex ${label(meta[0])}`, stroke: '#1f5fbf' }, { label: `ey ${label(meta[0])}`, stroke: '#7aa7e6' },
      { label: `ex ${label(meta[1])}`, stroke: '#c62828' }, { label: `ey ${label(meta[1])}`, stroke: '#f08c8c' }],
  }, data, $('compare-plot'));
  const um = (m) => (m * 1e6).toFixed(1);
  $('compare-table').innerHTML = '<tr><th><span class="visually-hidden">row</span></th><th>run</th><th>RMS x µm</th><th>RMS y µm</th><th>max x µm</th><th>max y µm</th><th>peak τ N·m</th></tr>' +
    meta.map((m) => `<tr><td></td><td>${label(m)}</td><td>${um(m.summary.rms_error_m[0])}</td><td>${um(m.summary.rms_error_m[1])}</td>` +
      `<td>${um(m.summary.max_error_m[0])}</td><td>${um(m.summary.max_error_m[1])}</td><td>${Math.max(...m.summary.peak_torque_nm).toFixed(2)}</td></tr>`).join('');
}

// ---- Replay and what-if: a job each, followed until it ends ----

const active = (job) => job.state === 'queued' || job.state === 'running';
const percent = (job) => Math.round(100 * Math.max(0, Math.min(1, job.progress || 0)));

// GET /api/jobs/{id} every 300 ms until the job has ended (done, failed or cancelled);
// `onPoll(job)` sees it at each poll. A refused poll (the server gone) throws.
async function followJob(id, onPoll) {
  for (;;) {
    const job = await api('GET', `/api/jobs/${encodeURIComponent(id)}`);
    onPoll(job);
    if (!active(job)) return job;
    await new Promise((resolve) => setTimeout(resolve, 300));
  }
}

// POST /api/runs/{id}/replay with `body`: the job started (202).
const startReplay = (id, body) => api('POST', `/api/runs/${encodeURIComponent(id)}/replay`, body);

// The runs panel's job line: a progress bar while the replay runs, its outcome after
// (`flag`: a mismatch or a failure, marked).
function showRunsJob(job, what) {
  const bar = $('runs-progress');
  $('runs-job').hidden = !job || !active(job);
  if (job && active(job)) {
    bar.value = Math.max(0, Math.min(1, job.progress || 0));
    bar.setAttribute('aria-label', `${what}: ${job.message || job.state}, ${percent(job)} %`);
  }
}
function showRunsStatus(text, flag = false, notes = []) {
  $('runs-status').textContent = text;
  $('runs-status').classList.toggle('flag', flag);
  $('runs-warnings').replaceChildren(...notes.map((n) => Object.assign(document.createElement('li'), { textContent: n })));
}

// A value of the first mismatch in words (numbers as the server sent them, bit for bit).
const value = (v) => (typeof v === 'string' ? v : JSON.stringify(v));

// A replay's outcome: "0 mismatches over N cycles", or where it first differed.
export function replayText(r) {
  const notes = [r.truncated ? 'truncated' : null, r.build_matches ? null : 'another build'].filter(Boolean);
  const about = notes.length ? ` (${notes.join(', ')})` : '';
  if (!r.mismatches) return `Replay of ${r.run}: 0 mismatches over ${r.cycles} cycles${about}: the loop reproduced every cycle bit for bit.`;
  const m = r.first_mismatch;
  const first = m ? `; first mismatch at cycle ${m.cycle}: ${m.field} recorded ${value(m.recorded)}, replayed ${value(m.replayed)}` : '';
  return `⚠ Replay of ${r.run}: ${r.mismatches} mismatch${r.mismatches > 1 ? 'es' : ''} over ${r.cycles} cycles${about}${first}.`;
}

// Replay run `id` (POST {}): its progress in the panel's job line, then its outcome there.
async function replayRun(id) {
  if (replaying.has(id)) return;
  replaying.add(id);
  const button = document.querySelector(`[data-replay="${CSS.escape(id)}"]`);
  if (button) button.disabled = true;
  showError('runs-error', null);
  showRunsStatus(`Replaying ${id}…`);
  try {
    const started = await startReplay(id, {});
    const job = await followJob(started.id, (j) => showRunsJob(j, `replay of ${id}`));
    if (job.state === 'done') {
      shown.replay = job.result;
      showRunsStatus(replayText(job.result), job.result.mismatches > 0, job.result.warnings || []);
    } else {
      const why = job.error ? job.error.message : job.message;
      const old = job.error && job.error.code === 'not_replayable' ? ' (not replayable: recorded before replay existed, or without its record)' : '';
      showRunsStatus(`⚠ Replay of ${id} ${job.state}${old}: ${why}`, true);
    }
  } catch (e) {
    showRunsStatus('');
    showError('runs-error', e);
  } finally {
    replaying.delete(id);
    showRunsJob(null);
    const again = document.querySelector(`[data-replay="${CSS.escape(id)}"]`);
    if (again) again.disabled = !isOperator();
  }
}

// ---- What if… ----

// The run the dialog re-simulates, and a count that tells a stale job's answer from the
// current one (the dialog opened again on another run meanwhile).
let whatIfOf = null;
let whatIfTurn = 0;

// The what-if dialog for run `id`: its laws named in "same as the run", the last result gone.
function openWhatIf(id) {
  whatIfOf = id;
  whatIfTurn += 1;
  const run = listed.get(id);
  const laws = run ? [...new Set(run.controllers)].map((k) => KIND_LABELS[k] || k).join('→') : '';
  $('whatif-of').textContent = `${id}${laws ? ` · ${laws}` : ''}`;
  $('whatif-law-same').textContent = `same as the run${laws ? ` (${laws})` : ''}`;
  clearFieldErrors($('whatif-form'));
  showError('whatif-error', null);
  $('whatif-status').textContent = '';
  $('whatif-progress').hidden = true;
  $('whatif-result').hidden = true;
  $('whatif-go').disabled = false;
  updateGainsHint();
  $('whatif-dialog').showModal();
  $('whatif-law').focus();
}

// The selected law's default gains, as the body PUT /api/controller takes (null: none chosen
// or the laws not loaded).
function defaultBody(law) {
  const info = state.controller && state.controller.kinds.find((k) => k.kind === law);
  return info ? { kind: law, gains: info.default.gains } : null;
}

// The gains field's placeholder follows the law (its defaults as an example); Default gains
// fills them in.
function updateGainsHint() {
  const law = $('whatif-law').value;
  const example = defaultBody(law || 'ct');
  $('whatif-gains').placeholder = example ? JSON.stringify(example) : '{"kind":"ct","gains":{"klp":20000,"kld":150}}';
  $('whatif-defaults').disabled = !law;
}

// The what-if's changes as the server takes them, only those set; null with the field marked
// when the gains are not JSON, not an object, or of another law than the one chosen.
function whatIfBody() {
  const law = $('whatif-law').value;
  const plant = $('whatif-plant').value;
  const field = $('whatif-gains');
  const text = field.value.trim();
  const body = {};
  if (law) body.controller = law;
  if (plant) body.plant = plant;
  if (!text) return body;
  let gains;
  try { gains = JSON.parse(text); } catch (e) {
    setFieldError(field, `not JSON: ${e.message}`);
    return null;
  }
  if (!gains || typeof gains !== 'object' || Array.isArray(gains)) {
    setFieldError(field, 'give an object: {"kind": …, "gains": {…}}, or only the gains for the law chosen');
    return null;
  }
  // Only the gains: the law chosen says whose they are.
  if (!('kind' in gains)) {
    if (!law) {
      setFieldError(field, 'choose the law these gains are for, or give {"kind": …, "gains": {…}}');
      return null;
    }
    gains = { kind: law, gains };
  } else if (law && gains.kind !== law) {
    setFieldError(field, `these are ${gains.kind} gains, and the law chosen is ${law}`);
    return null;
  }
  body.gains = gains;
  return body;
}

// The server's refusal at the field it names: its `field`, else the field its message starts
// with ("plant: unknown preset …").
function showWhatIfError(e) {
  const named = (e.message || '').match(/^(gains|plant|controller|robot)\b/);
  // `gains.kld` is the gains field's: the dialog has one field for them all.
  const field = (e.field || (named ? named[1] : '')).split(/[.[]/)[0];
  showFieldError($('whatif-form'), 'whatif-error', { message: e.message, field });
  // A refusal about a field the dialog does not show still reaches the general line.
  if (!$('whatif-form').querySelector('.field.invalid')) showError('whatif-error', e);
}

// Run the what-if: POST {"what_if": …}, its progress, then the comparison and the new run
// listed.
async function runWhatIf() {
  const id = whatIfOf;
  const turn = whatIfTurn;
  clearFieldErrors($('whatif-form'));
  showError('whatif-error', null);
  const what_if = whatIfBody();
  if (!what_if || !id) return;
  const mine = () => turn === whatIfTurn;
  $('whatif-go').disabled = true;
  $('whatif-status').textContent = 'starting…';
  try {
    const started = await startReplay(id, { what_if });
    const job = await followJob(started.id, (j) => {
      if (!mine()) return;
      const bar = $('whatif-progress');
      bar.hidden = !active(j);
      bar.value = Math.max(0, Math.min(1, j.progress || 0));
      bar.setAttribute('aria-label', `what-if ${j.id}: ${j.message || j.state}, ${percent(j)} %`);
      $('whatif-status').textContent = active(j) ? `${j.id}: ${j.message || j.state} (${percent(j)} %)` : '';
    });
    if (!mine()) return;
    if (job.state !== 'done') {
      showError('whatif-error', new Error(`what-if ${job.id} ${job.state}: ${job.error ? job.error.message : job.message}`));
      return;
    }
    await showWhatIf(job.result);
    $('whatif-status').textContent = `Done: ${job.result.run ? `new run ${job.result.run}` : 'not recorded (no runs directory)'}.`;
    // The new run joins the list.
    loadRuns().catch((e) => showError('runs-error', e));
  } catch (e) {
    if (mine()) { $('whatif-status').textContent = ''; showWhatIfError(e); }
  } finally {
    if (mine()) { $('whatif-go').disabled = false; $('whatif-progress').hidden = true; }
  }
}

// The comparison: the figures side by side, then both runs' errors and torques overlaid.
async function showWhatIf(result) {
  shown.whatIf = { result, plotted: false, series: [] };
  $('whatif-summary').textContent = `Changed: ${result.changes.length ? result.changes.join('; ') : 'nothing'}. Plant: ${result.plant}.` +
    ` Recorded ${result.derived_from}; what-if ${result.run || 'not recorded'}.`;
  $('whatif-table').replaceChildren(...figureRows(result.recorded, result.what_if));
  $('whatif-result').hidden = false;
  if (!result.run) {
    $('whatif-plot-error').textContent = 'The what-if was not recorded (the server keeps no runs): nothing to plot.';
    $('whatif-plot-torque').textContent = '';
    return;
  }
  const [rec, wif] = await Promise.all([fetchCsv(result.derived_from), fetchCsv(result.run)])
    .then((texts) => texts.map((t) => parseRun(t, { runningOnly: false })));
  plotOverlay(rec, wif);
}

// Figure rows: recorded, what-if, and the change between them.
function figureRows(a, b) {
  const um = (m) => (m * 1e6).toFixed(1);
  const nm = (v) => v.toFixed(2);
  const change = (x, y) => (Math.abs(x) > 1e-15 ? `${y >= x ? '+' : '−'}${Math.abs(100 * (y / x - 1)).toFixed(0)} %` : '—');
  const mode = (f) => `${f.final_mode}${f.fault ? ` (${f.fault})` : ''}`;
  const rows = [
    ['RMS error x [µm]', a.rms_error_m[0], b.rms_error_m[0], um],
    ['RMS error y [µm]', a.rms_error_m[1], b.rms_error_m[1], um],
    ['max error x [µm]', a.max_error_m[0], b.max_error_m[0], um],
    ['max error y [µm]', a.max_error_m[1], b.max_error_m[1], um],
    ...[0, 1, 2].map((i) => [`peak τ${i + 1} [N·m]`, a.peak_torque_nm[i], b.peak_torque_nm[i], nm]),
  ];
  const tr = (name, cells, className) => {
    const row = document.createElement('tr');
    const th = Object.assign(document.createElement('th'), { scope: 'row', textContent: name });
    row.append(th, ...cells.map((c) => Object.assign(document.createElement('td'), { textContent: c })));
    if (className) row.className = className;
    return row;
  };
  return [
    ...rows.map(([name, x, y, fmt]) => tr(name, [fmt(x), fmt(y), change(x, y)])),
    tr('final mode', [mode(a), mode(b), a.final_mode === b.final_mode && a.fault === b.fault ? '' : 'differs'],
      b.fault && !a.fault ? 'flag' : ''),
    tr('cycles', [String(a.cycles), String(b.cycles), '']),
  ];
}

// Two plots over the time since each run's start: the tracking errors (ex solid, ey dashed)
// and the torques (τ1 solid, τ2 dashed, τ3 dotted), the recorded run in the accent colour and
// the what-if in the trail's.
function plotOverlay(rec, wif) {
  const [recorded, whatIf] = [css('--accent') || '#1f5fbf', css('--trail') || '#e07b00'];
  const data = uPlot.join([[rec.t, rec.ex, rec.ey, ...rec.tau], [wif.t, wif.ex, wif.ey, ...wif.tau]]);
  const [t, rex, rey, rt1, rt2, rt3, wex, wey, wt1, wt2, wt3] = data;
  const dashes = [undefined, [6, 3], [1.5, 3]];
  const line = (label, stroke, dash, values) => ({ label, stroke, dash, values });
  const errors = [line('ex recorded', recorded, dashes[0], rex), line('ey recorded', recorded, dashes[1], rey),
    line('ex what-if', whatIf, dashes[0], wex), line('ey what-if', whatIf, dashes[1], wey)];
  const torques = [
    ...[rt1, rt2, rt3].map((v, i) => line(`τ${i + 1} recorded`, recorded, dashes[i], v)),
    ...[wt1, wt2, wt3].map((v, i) => line(`τ${i + 1} what-if`, whatIf, dashes[i], v)),
  ];
  // One time axis for both: named under the lower plot only.
  overlayPlot($('whatif-plot-error'), 'Tracking error', 'error [µm]', t, errors, { height: 190 });
  overlayPlot($('whatif-plot-torque'), 'Torque', 'torque [N·m]', t, torques, { height: 215, xLabel: 'time since the run\'s start [s]' });
  const end = (r) => (r.t.length ? r.t[r.t.length - 1].toFixed(1) : '0');
  $('whatif-plot-text').textContent = `Tracking errors ex, ey [µm] and torques τ1–τ3 [N·m] of the recorded run (${end(rec)} s) and the what-if (${end(wif)} s)` +
    ' overlaid against the time since each run\'s start; the table gives their figures.';
  shown.whatIf.plotted = true;
  shown.whatIf.series = [...errors, ...torques].map((s) => s.label);
}

// A plot of `series` ({label, stroke, dash, values}) over `t`, the legend's markers drawn with
// each line's dash (solid, dashed, dotted) so that ex and ey, τ1 to τ3 are told apart there too.
function overlayPlot(el, title, yLabel, t, series, { height, xLabel = null }) {
  const axis = { stroke: css('--ink'), grid: { stroke: css('--line'), width: 1 }, ticks: { stroke: css('--line'), width: 1 } };
  const markerDash = (u, i) => { const d = series[i - 1] && series[i - 1].dash; return !d ? 'solid' : d[0] > 3 ? 'dashed' : 'dotted'; };
  el.innerHTML = '';
  new uPlot({
    title, width: el.clientWidth || 600, height,
    scales: { x: { time: false } },
    legend: { markers: { width: 2, dash: markerDash } },
    axes: [{ ...axis, size: 32, ...(xLabel ? { label: xLabel, labelSize: 18 } : {}) }, { ...axis, label: yLabel, size: 56 }],
    series: [{ label: 't' }, ...series.map((s) => ({ label: s.label, stroke: s.stroke, dash: s.dash, width: 1.4, points: { show: false } }))],
  }, [t, ...series.map((s) => s.values)], el);
}

// Compare, Close, Refresh; the what-if dialog's controls.
export function setupRuns() {
  $('compare').addEventListener('click', compareRuns);
  $('compare-close').addEventListener('click', () => $('compare-dialog').close());
  $('runs-refresh').addEventListener('click', () => loadRuns().catch((e) => showError('runs-error', e)));
  $('whatif-close').addEventListener('click', () => $('whatif-dialog').close());
  $('whatif-go').addEventListener('click', runWhatIf);
  $('whatif-law').addEventListener('change', updateGainsHint);
  $('whatif-gains').addEventListener('input', () => setFieldError($('whatif-gains'), null));
  $('whatif-defaults').addEventListener('click', () => {
    const body = defaultBody($('whatif-law').value);
    if (body) { $('whatif-gains').value = JSON.stringify(body); setFieldError($('whatif-gains'), null); }
  });
}
