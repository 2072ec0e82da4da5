// The recorded runs: the list (the run id stays in view as the table scrolls sideways, the
// downloads beside it; how each ended, RMS and peak values), downloads (CSV, rerun's
// .rrd, MCAP) and two runs compared on one plot.

import { api, apiBlob, apiText } from './api.js';
import { $ } from './dom.js';
import { state } from './state.js';

// GET /api/runs: the last 30, with their end flagged when it was not clean.
export async function loadRuns() {
  if (!state.role) return;
  const { runs, retention } = await api('GET', '/api/runs');
  $('runs-retention').textContent = retentionText(retention);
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
      `<button type="button" class="link" data-mcap="${r.id}" aria-label="MCAP recording of ${r.id}" title="MCAP recording: open in Foxglove">mcap</button>`;
    tr.append(cell(r.id), downloads, check, cell(`${started.toLocaleDateString()} ${started.toLocaleTimeString()}`), cell(duration),
      cell(ended, bad ? 'flag' : ''), cell([...new Set(r.controllers)].join('→')), cell(r.trajectories.join(', ')),
      cell(s ? `${um(s.rms_error_m[0])}/${um(s.rms_error_m[1])}` : '—'), cell(s ? um(Math.max(...s.max_error_m)) : '—'),
      cell(s ? Math.max(...s.peak_torque_nm).toFixed(1) : '—'));
    body.appendChild(tr);
  }
  for (const a of body.querySelectorAll('[data-csv]')) a.addEventListener('click', () => downloadCsv(a.dataset.csv));
  for (const a of body.querySelectorAll('[data-rrd]')) a.addEventListener('click', () => downloadRecording(a.dataset.rrd, 'rrd'));
  for (const a of body.querySelectorAll('[data-mcap]')) a.addEventListener('click', () => downloadRecording(a.dataset.mcap, 'mcap'));
  for (const c of body.querySelectorAll('[data-run]')) c.addEventListener('change', updateCompare);
  updateCompare();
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

const fetchCsv = (id) => apiText(`/api/runs/${id}/samples.csv`);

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

function parseRun(text) {
  const lines = text.trim().split('\n');
  const header = lines[0].split(',');
  const col = (n) => header.indexOf(n);
  const [it, im, iex, iey] = [col('t'), col('mode'), col('ex'), col('ey')];
  const rows = lines.slice(1).map((l) => l.split(',')).filter((r) => r[im] === 'running');
  const t0 = rows.length ? Number(rows[0][it]) : 0;
  return {
    t: rows.map((r) => Number(r[it]) - t0),
    ex: rows.map((r) => Number(r[iex]) * 1e6),
    ey: rows.map((r) => Number(r[iey]) * 1e6),
  };
}

// The two runs checked, their tracking errors on one plot from each run's start, and a table.
async function compareRuns() {
  const ids = checkedRuns();
  const [a, b] = await Promise.all(ids.map(fetchCsv)).then((t) => t.map(parseRun));
  const { runs } = await api('GET', '/api/runs');
  const meta = ids.map((id) => runs.find((r) => r.id === id));
  // Each run on its own time from its start; uPlot.join aligns them (gaps where one has ended).
  const round = (t) => t.map((x) => Math.round(x * 1e6) / 1e6);
  const data = uPlot.join([[round(a.t), a.ex, a.ey], [round(b.t), b.ex, b.ey]]);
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

// Compare, Close and Refresh.
export function setupRuns() {
  $('compare').addEventListener('click', compareRuns);
  $('compare-close').addEventListener('click', () => $('compare-dialog').close());
  $('runs-refresh').addEventListener('click', () => loadRuns().catch(() => {}));
}
