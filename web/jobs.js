// The jobs panel: the server's long work (identification, tuning, …: GET /api/jobs) with a
// progress bar and a Cancel button (operator and lease: DELETE /api/jobs/{id}) for each queued
// or running job, and the last few finished ones with their outcome. Polled every second while
// the page is visible and logged in; a server without the route (404) shows no jobs, silently.

import { api } from './api.js';
import { $ } from './dom.js';
import { command } from './lease.js';
import { isOperator, state } from './state.js';

// How many finished jobs the panel keeps in view.
const FINISHED_SHOWN = 5;

const active = (job) => job.state === 'queued' || job.state === 'running';
const percent = (job) => Math.round(Math.max(0, Math.min(1, job.progress || 0)) * 100);
const time = (ms) => (ms ? new Date(ms).toLocaleTimeString() : '—');

// Ids of the jobs shown as queued or running at the last poll: one that has finished since is
// announced.
let shownActive = new Set();

// GET /api/jobs, and the panel drawn from it.
export async function loadJobs() {
  if (!state.role) return;
  try {
    const { jobs } = await api('GET', '/api/jobs');
    state.jobs = jobs;
    showJobsError(null);
  } catch (e) {
    // No such route yet (an older server): no jobs, and nothing to say about it.
    if (e.status === 404) state.jobs = [];
    else showJobsError(e);
  }
  renderJobs();
}

// The poll's error (written only when it changes: the line is an alert).
function showJobsError(e) {
  const text = e ? `jobs: ${e.message}` : '';
  if ($('jobs-error').textContent !== text) $('jobs-error').textContent = text;
}

function el(tag, className, text) {
  const e = document.createElement(tag);
  if (className) e.className = className;
  if (text !== undefined) e.textContent = text;
  return e;
}

// A queued or running job's row: made once, filled in at each poll (so a focused Cancel button
// keeps its focus).
function makeActiveRow(job) {
  const li = el('li', 'job');
  li.dataset.job = job.id;
  const head = el('div', 'job-head');
  const name = el('span', 'job-name');
  const cancel = el('button', 'small', 'Cancel');
  cancel.type = 'button';
  cancel.dataset.cancel = job.id;
  cancel.addEventListener('click', () => cancelJob(job.id));
  head.append(name, el('span', 'job-state hint'), el('span', 'job-pct'), cancel);
  const bar = el('progress');
  bar.max = 1;
  li.append(head, bar, el('p', 'job-message hint'));
  return li;
}

function fillActiveRow(li, job) {
  const pct = percent(job);
  const what = `${job.kind} ${job.id}`;
  li.querySelector('.job-name').textContent = what;
  li.querySelector('.job-state').textContent = `${job.state}${job.moves_robot ? ' · moves the robot' : ''}`;
  li.querySelector('.job-pct').textContent = `${pct} %`;
  const bar = li.querySelector('progress');
  bar.value = Math.max(0, Math.min(1, job.progress || 0));
  bar.setAttribute('aria-label', `${job.kind}: ${job.message || job.state}, ${pct} %`);
  li.querySelector('.job-message').textContent = job.message || (job.state === 'queued' ? 'waiting to start' : '');
  const cancel = li.querySelector('button');
  cancel.setAttribute('aria-label', `Cancel ${what}`);
  cancel.disabled = !isOperator();
  cancel.title = isOperator() ? '' : 'needs the operator token (viewers watch, stop and e-stop)';
}

function outcome(job) {
  if (job.state === 'failed') return `failed: ${job.error ? job.error.message : 'no reason given'}`;
  return job.state;
}

function finishedRow(job) {
  const li = el('li', `job finished ${job.state}`);
  const took = job.finished_unix_ms && job.started_unix_ms
    ? ` after ${((job.finished_unix_ms - job.started_unix_ms) / 1000).toFixed(1)} s` : '';
  li.append(el('span', 'job-name', `${job.kind} ${job.id}`),
    el('span', 'job-outcome', `${outcome(job)}${took}, at ${time(job.finished_unix_ms)}`));
  return li;
}

function renderJobs() {
  const jobs = state.jobs;
  const running = jobs.filter(active);
  const finished = jobs.filter((j) => !active(j)).slice(0, FINISHED_SHOWN);
  // Queued and running: rows kept by id, in the server's order (newest first).
  const list = $('jobs-active');
  const ids = new Set(running.map((j) => j.id));
  for (const li of [...list.children]) if (!ids.has(li.dataset.job)) li.remove();
  for (const job of running) {
    let li = list.querySelector(`[data-job="${CSS.escape(job.id)}"]`);
    if (!li) li = makeActiveRow(job);
    list.append(li);
    fillActiveRow(li, job);
  }
  $('jobs-none').hidden = running.length > 0;
  // Finished: drawn again only when they changed.
  const key = JSON.stringify(finished.map((j) => [j.id, j.state, j.finished_unix_ms]));
  const done = $('jobs-finished');
  if (done.dataset.key !== key) {
    done.dataset.key = key;
    done.replaceChildren(...finished.map(finishedRow));
  }
  $('jobs-finished-box').hidden = finished.length === 0;
  $('jobs-summary').textContent = jobs.length ? `${running.length} running or queued` : '';
  const badge = $('jobs-badge');
  badge.hidden = running.length === 0;
  badge.textContent = running.length ? String(running.length) : '';
  // Say when a job this page showed running has finished (a screen reader hears it).
  const ended = jobs.filter((j) => !active(j) && shownActive.has(j.id));
  if (ended.length) $('jobs-note').textContent = ended.map((j) => `${j.kind} ${j.id}: ${outcome(j)}`).join('; ');
  shownActive = ids;
}

async function cancelJob(id) {
  try {
    await command(() => api('DELETE', `/api/jobs/${encodeURIComponent(id)}`), 'jobs-cancel-error');
  } catch {
    return; // shown by command
  }
  await loadJobs();
}

// The poll: every second while logged in and the page is visible, and at once when it becomes
// visible again.
export function setupJobs() {
  setInterval(() => { if (document.visibilityState === 'visible') loadJobs(); }, 1000);
  document.addEventListener('visibilitychange', () => { if (document.visibilityState === 'visible') loadJobs(); });
}
