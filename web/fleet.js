// The fleet page: one card per robot on the bus, from GET /api/robots (polled), Stop all and
// per-robot Stop and E-stop through the fleet's API (which sends them over the bus). An ES module; its
// HTTP calls go through the dashboard's api.js (the fleet's token as the bearer token).

import { api, useCredentials } from './api.js';

const $ = (id) => document.getElementById(id);
let token = sessionStorage.getItem('trident-fleet-token') || '';
let polling = null;
useCredentials(() => ({ token }));

function fmt(v, scale, digits, unit) {
  return v === null || v === undefined || !Number.isFinite(v) ? '—' : `${(v * scale).toFixed(digits)} ${unit}`;
}

function el(tag, attrs, ...children) {
  const e = document.createElement(tag);
  for (const [k, v] of Object.entries(attrs || {})) {
    if (k === 'class') e.className = v; else if (k === 'text') e.textContent = v; else e.setAttribute(k, v);
  }
  for (const c of children) e.append(c);
  return e;
}

// A card's fixed parts are made once; each poll fills them in.
function makeCard(name) {
  const id = `robot-${name}`;
  const card = el('article', { class: 'card', id, 'aria-labelledby': `${id}-name`, 'data-robot': name });
  const badge = el('span', { class: 'badge', 'data-field': 'mode', role: 'status', 'aria-label': `${name} mode` });
  card.append(el('h2', {}, el('span', { id: `${id}-name`, text: name }), badge));
  const dl = el('dl');
  for (const [key, label] of [['age', 'Status'], ['fault', 'Fault'], ['lease', 'Lease'], ['controller', 'Controller'],
    ['trajectory', 'Trajectory'], ['run', 'Run'], ['rms', 'RMS error'], ['p99', 'Loop p99'], ['overruns', 'Overruns']]) {
    dl.append(el('dt', { text: label }), el('dd', { 'data-field': key, text: '—' }));
  }
  card.append(dl);
  const svg = document.createElementNS('http://www.w3.org/2000/svg', 'svg');
  svg.setAttribute('class', 'spark');
  svg.setAttribute('viewBox', '0 0 250 48');
  svg.setAttribute('preserveAspectRatio', 'none');
  svg.setAttribute('role', 'img');
  svg.setAttribute('aria-label', `${name} tracking error, last 10 s`);
  svg.append(document.createElementNS('http://www.w3.org/2000/svg', 'polyline'));
  card.append(svg);
  card.append(el('p', { class: 'spark-note', 'data-field': 'spark-note', text: 'tracking error |e|, last 10 s' }));
  const link = el('a', { 'data-field': 'dashboard', text: 'Open dashboard', href: '#' });
  const stop = el('button', { class: 'stop-one', type: 'button', 'aria-label': `Stop ${name}`, title: 'A controlled stop of this robot', text: 'Stop' });
  stop.addEventListener('click', () => command(name, 'stop'));
  const estop = el('button', { class: 'estop', type: 'button', 'aria-label': `E-stop ${name}`, text: 'E-STOP' });
  estop.addEventListener('click', () => command(name, 'estop'));
  card.append(el('div', { class: 'actions' }, link, el('span', { class: 'stops' }, stop, estop)));
  card.append(el('p', { class: 'reply', 'data-field': 'reply', role: 'status', 'aria-live': 'polite' }));
  return card;
}

function replyText(r) {
  if (!r) return '';
  return r.accepted ? `${r.command}: accepted (${r.mode || '—'})` : `${r.command}: refused — ${r.error ? r.error.message : ''}`;
}

function fill(card, robot) {
  const s = robot.status;
  const set = (field, text) => { card.querySelector(`[data-field="${field}"]`).textContent = text; };
  const badge = card.querySelector('[data-field="mode"]');
  // A robot alive on the bus whose status stopped (a hung process) is not shown as fine.
  const stale = robot.status_age_s !== null && robot.status_age_s > 1.5;
  badge.textContent = s ? (stale ? `${s.mode}?` : s.mode) : 'no status yet';
  // The mode's class is prefixed: a bare `estop` would take the E-STOP button's red block.
  badge.className = `badge ${s && !stale ? `mode-${s.mode}` : ''}`;
  set('age', robot.status_age_s === null ? 'none yet' : stale ? `none for ${robot.status_age_s.toFixed(1)} s` : 'live');
  // What stopped it: the latched fault with its detail, or the e-stop (which latches no fault
  // of its own), so the card says why the robot stands.
  set('fault', s && s.fault !== 'none' ? `${s.fault}${s.fault_detail ? ` — ${s.fault_detail}` : ''}`
    : s && s.mode === 'estop' ? 'e-stop (torque off until a reset on the robot)' : 'none');
  card.querySelector('[data-field="fault"]').classList.toggle('cause', !!s && (s.fault !== 'none' || s.mode === 'estop'));
  set('lease', (s && s.lease_holder) || 'free');
  set('controller', s ? `${s.controller} (gains v${s.gains_version})` : '—');
  set('trajectory', (s && s.trajectory) || 'none');
  set('run', (s && s.run_id) || 'none');
  set('rms', s ? fmt(s.run_rms_error_m, 1000, 3, 'mm') : '—');
  set('p99', s ? fmt(s.period_error_p99_us, 1, 1, 'µs') : '—');
  set('overruns', s ? String(s.overruns) : '—');
  const link = card.querySelector('[data-field="dashboard"]');
  if (s && s.dashboard_url) link.href = s.dashboard_url;
  const e = robot.spark_error_m;
  const max = Math.max(1e-6, ...e);
  const points = e.map((v, i) => `${(i * 250) / Math.max(1, e.length - 1)},${46 - (v / max) * 44}`).join(' ');
  card.querySelector('polyline').setAttribute('points', points);
  const now = e.length ? e[e.length - 1] : null;
  const note = `tracking error |e|, last 10 s: now ${fmt(now, 1000, 3, 'mm')}, max ${e.length ? fmt(max, 1000, 3, 'mm') : '—'}`;
  set('spark-note', note);
  card.querySelector('svg').setAttribute('aria-label', `${robot.name} ${note}`);
  const reply = card.querySelector('[data-field="reply"]');
  const r = robot.last_reply;
  reply.textContent = replyText(r);
  reply.classList.toggle('bad', !!r && !r.accepted);
}

function render(robots) {
  const cards = $('cards');
  const names = new Set(robots.map((r) => r.name));
  for (const card of [...cards.children]) if (!names.has(card.dataset.robot)) card.remove();
  for (const robot of robots) {
    let card = document.getElementById(`robot-${robot.name}`);
    if (!card) { card = makeCard(robot.name); cards.append(card); }
    fill(card, robot);
  }
  $('robot-count').textContent = robots.length;
  $('empty').hidden = robots.length > 0;
}

async function poll() {
  try {
    const body = await api('GET', '/api/robots');
    render(body.robots);
    $('connection').textContent = 'live';
    $('connection').className = 'conn on';
  } catch (e) {
    $('connection').textContent = e.status === 401 ? 'token refused' : 'fleet server unreachable';
    $('connection').className = 'conn off';
    if (e.status === 401) stopPolling();
  }
}

function stopPolling() { if (polling) clearInterval(polling); polling = null; }
function startPolling() { stopPolling(); poll(); polling = setInterval(poll, 250); }

async function command(name, what) {
  const card = document.getElementById(`robot-${name}`);
  const reply = card && card.querySelector('[data-field="reply"]');
  try {
    const r = await api('POST', `/api/robots/${encodeURIComponent(name)}/${what}`);
    if (reply) { reply.textContent = replyText(r); reply.classList.remove('bad'); }
  } catch (e) {
    if (reply) { reply.textContent = `${what}: ${e.message}`; reply.classList.add('bad'); }
  }
}

$('stop-all').addEventListener('click', async () => {
  const out = $('all-reply');
  try {
    const r = await api('POST', '/api/stop-all');
    const taken = r.replies.filter((x) => x.accepted).map((x) => x.robot);
    const refused = r.replies.filter((x) => !x.accepted).map((x) => `${x.robot} (${x.error ? x.error.code : 'refused'})`);
    out.textContent = `Stop all: accepted by ${taken.join(', ') || 'none'}` +
      (refused.length ? `; refused by ${refused.join(', ')}` : '') +
      (r.no_reply.length ? `; no reply from ${r.no_reply.join(', ')}` : '');
  } catch (e) {
    out.textContent = `Stop all: ${e.message}`;
  }
});

$('login').addEventListener('submit', (ev) => {
  ev.preventDefault();
  token = $('token').value.trim();
  sessionStorage.setItem('trident-fleet-token', token);
  startPolling();
});

if (token) startPolling();
