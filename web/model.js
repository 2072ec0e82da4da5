// The model panel: the model the controllers cancel (GET /api/model: its version, where its
// values came from, every application), the dynamic identification on the live robot
// (POST /api/identify {"kind": "dynamics"}: a job, its progress here and in the Jobs panel),
// its result as a table (value ± 2σ, nominal, change), Apply (confirmed first: POST /api/model
// {"job"}) and Revert to an earlier version (confirmed: {"version"}). Loaded when the tab opens
// and polled every second while it is open.

import { api } from './api.js';
import { $, confirmDialog, showError } from './dom.js';
import { command } from './lease.js';
import { loadJobs } from './jobs.js';
import { isOperator, state } from './state.js';
import { toast } from './toast.js';

// The job shown: the newest dynamics identification.
let shownJob = null;
let modelKey = '';

function el(tag, className, text) {
  const e = document.createElement(tag);
  if (className) e.className = className;
  if (text !== undefined) e.textContent = text;
  return e;
}

const fmt = (v) => (Math.abs(v) >= 0.01 || v === 0 ? v.toFixed(4) : v.toExponential(3));

// (parameter, unit, value, stderr, nominal) of a report, in the order of the CLI's table.
function rows(report) {
  const out = [];
  const n = report.nominal;
  report.chains.forEach((c, i) => {
    out.push([`α chain ${i + 1}`, 'kg·m²', c.alpha_kg_m2, c.alpha_stderr_kg_m2, n.chains[i].alpha_kg_m2]);
  });
  report.chains.forEach((c, i) => {
    out.push([`β chain ${i + 1}`, 'kg·m²', c.beta_kg_m2, c.beta_stderr_kg_m2, n.chains[i].beta_kg_m2]);
  });
  out.push(['μ', 'kg', report.mu_kg, report.mu_stderr_kg, n.mu_kg]);
  report.joints.forEach((j, i) => {
    out.push([`Coulomb joint ${i + 1}`, 'N·m', j.coulomb_nm, j.coulomb_stderr_nm, n.joints[i].coulomb_nm]);
  });
  report.joints.forEach((j, i) => {
    out.push([`viscous joint ${i + 1}`, 'N·m·s/rad', j.viscous_nm_s_per_rad, j.viscous_stderr_nm_s_per_rad, n.joints[i].viscous_nm_s_per_rad]);
  });
  return out;
}

function renderResult(job) {
  const box = $('model-result-box');
  if (!job || job.state !== 'done' || !job.result) {
    box.hidden = true;
    return;
  }
  const r = job.result;
  box.hidden = false;
  $('model-result-summary').textContent = `${job.id}: ${r.samples} cycles fitted, ${r.validation_samples} held out, `
    + `validation relative RMS ${r.validation_relative_rms.toFixed(4)}, condition number ${r.condition_number.toFixed(1)}, `
    + `residual ${r.residual_rms_nm.toFixed(4)} N·m RMS`;
  $('model-result').replaceChildren(...rows(r).map(([name, unit, v, se, nominal]) => {
    const tr = el('tr');
    const change = Math.abs(nominal) > 1e-12 ? `${(100 * (v / nominal - 1)).toFixed(1)} %` : '—';
    const th = el('th', '', name);
    th.scope = 'row';
    tr.append(th, el('td', '', se === undefined ? fmt(v) : `${fmt(v)} ± ${fmt(2 * se)}`),
      el('td', '', fmt(nominal)), el('td', '', change), el('td', 'unit', unit));
    return tr;
  }));
  $('model-apply').disabled = !isOperator();
  $('model-apply').dataset.job = job.id;
}

function renderJob(job) {
  const running = job && (job.state === 'queued' || job.state === 'running');
  $('model-progress-box').hidden = !running;
  if (running) {
    const bar = $('model-progress');
    const pct = Math.round(100 * Math.max(0, Math.min(1, job.progress || 0)));
    bar.value = Math.max(0, Math.min(1, job.progress || 0));
    bar.setAttribute('aria-label', `dynamics identification ${job.id}: ${job.message || job.state}, ${pct} %`);
    $('model-progress-text').textContent = `${job.id}: ${job.message || job.state} (${pct} %)`;
  }
  const ended = job && (job.state === 'failed' || job.state === 'cancelled');
  $('model-job-outcome').textContent = ended
    ? `${job.id} ${job.state}: ${job.error ? job.error.message : job.message}` : '';
  $('model-identify').disabled = !isOperator() || running;
  renderResult(job);
}

function renderModel(m) {
  const key = JSON.stringify([m.version, m.history.length]);
  $('model-version').textContent = `v${m.version}`;
  $('model-source').textContent = m.source;
  if (key === modelKey) return;
  modelKey = key;
  const time = (ms) => { const d = new Date(ms); return `${d.toLocaleDateString()} ${d.toLocaleTimeString()}`; };
  $('model-history').replaceChildren(...m.history.map((h, i) => {
    const tr = el('tr');
    const cell = el('td');
    if (h.version !== m.version && !m.history.slice(0, i).some((o) => o.version === h.version)) {
      const b = el('button', 'small', 'Revert');
      b.type = 'button';
      b.dataset.operator = '';
      b.disabled = !isOperator();
      b.setAttribute('aria-label', `Revert to model v${h.version}`);
      b.addEventListener('click', () => revert(h.version, h.source));
      cell.append(b);
    }
    tr.append(el('td', '', `v${h.version}`), el('td', '', h.source), el('td', '', time(h.applied_unix_ms)),
      el('td', '', h.by), cell);
    return tr;
  }));
}

// GET /api/model and the newest dynamics identification job.
export async function loadModel() {
  if (!state.role) return;
  try {
    const [m, { jobs }] = await Promise.all([api('GET', '/api/model'), api('GET', '/api/jobs')]);
    renderModel(m);
    shownJob = jobs.find((j) => j.kind === 'identify-dynamics') || null;
    renderJob(shownJob);
    showError('model-error', null);
  } catch (e) {
    showError('model-error', e);
  }
}

async function identify() {
  try {
    await command(() => api('POST', '/api/identify', { kind: 'dynamics' }), 'model-error');
  } catch {
    return; // shown by command
  }
  await Promise.all([loadModel(), loadJobs()]);
}

async function apply() {
  const id = $('model-apply').dataset.job;
  if (!id) return;
  const running = state.latest && state.latest.mode === 'running';
  if (!(await confirmDialog('Apply the identified model',
    `The controllers will cancel the inertia and friction identified by ${id} from now on (the gains in effect are rebuilt on them, bumplessly${running ? ', while the robot moves' : ''}). Revert goes back.`,
    'Apply the model'))) return;
  try {
    const r = await command(() => api('POST', '/api/model', { job: id }), 'model-error');
    toast(`Model v${r.version} applied (gains v${r.gains_version})`);
  } catch {
    return;
  }
  await loadModel();
}

async function revert(version, source) {
  if (!(await confirmDialog(`Revert to model v${version}`,
    `The controllers will cancel the values of v${version} (${source}) again.`, 'Revert'))) return;
  try {
    const r = await command(() => api('POST', '/api/model', { version }), 'model-error');
    toast(`Model v${r.version} in effect again (gains v${r.gains_version})`);
  } catch {
    return;
  }
  await loadModel();
}

export function setupModel() {
  $('model-identify').addEventListener('click', identify);
  $('model-apply').addEventListener('click', apply);
  window.addEventListener('trident-tab', (e) => { if (e.detail === 'model') loadModel(); });
  setInterval(() => {
    if (!$('model-panel').hidden && document.visibilityState === 'visible') loadModel();
  }, 1000);
}
