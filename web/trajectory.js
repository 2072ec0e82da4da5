// The trajectory panel: a form per trajectory kind (each number checked before it is sent),
// Preview (a dry run) and Load; the planned path is drawn in the mechanism view.

import { api } from './api.js';
import { $, showError } from './dom.js';
import { clearFieldErrors, fieldNumber, setFieldError, showFieldError } from './fields.js';
import { command } from './lease.js';
import { state } from './state.js';

const TRAJECTORY_FIELDS = {
  'paper-circle': [],
  'paper-line': [],
  line: [
    ['from', 'from x [m]', 0.25, 0], ['from', 'from y [m]', 0.22, 1], ['to', 'to x [m]', 0.33, 0], ['to', 'to y [m]', 0.28, 1],
    ['vmax', 'vmax [m/s]', 0.3], ['amax', 'amax [m/s²]', 5], ['jmax', 'jmax [m/s³]', 200],
  ],
  circle: [
    ['center', 'centre x [m]', 0.29, 0], ['center', 'centre y [m]', 0.25, 1], ['start', 'start x [m]', 0.29, 0],
    ['start', 'start y [m]', 0.30, 1], ['speed', 'speed [m/s]', 0.3], ['turns', 'turns', 8],
  ],
  waypoints: [['vmax', 'vmax [m/s]', 0.3], ['amax', 'amax [m/s²]', 5], ['jmax', 'jmax [m/s³]', 200]],
};

// The selected trajectory kind's fields (and its note for the paper's paths).
function renderTrajectoryFields() {
  const kind = $('trajectory').value;
  const box = $('trajectory-fields');
  box.innerHTML = '';
  TRAJECTORY_FIELDS[kind].forEach(([field, label, value, index]) => {
    const id = `traj-${field}-${index ?? 'v'}`;
    box.insertAdjacentHTML('beforeend',
      `<div class="field" data-field="${field}"><label for="${id}">${label}</label>` +
      `<input id="${id}" type="number" step="any" value="${value}" data-name="${field}" data-index="${index ?? ''}" aria-describedby="${id}-error"><p class="error" id="${id}-error"></p></div>`);
  });
  if (kind === 'circle') {
    box.insertAdjacentHTML('beforeend',
      '<div class="field" data-field="direction"><label for="traj-direction">direction</label>' +
      '<select id="traj-direction"><option value="ccw">ccw</option><option value="cw">cw</option></select><p class="error"></p></div>');
  }
  if (kind === 'waypoints') {
    box.insertAdjacentHTML('afterbegin',
      '<div class="field wide" data-field="points" style="grid-column: 1 / -1"><label for="traj-points">points (x, y per line) [m]</label>' +
      '<textarea id="traj-points" rows="4" aria-describedby="traj-points-error">0.26, 0.22\n0.32, 0.22\n0.32, 0.28\n0.26, 0.28</textarea><p class="error" id="traj-points-error"></p></div>');
  }
  if (kind.startsWith('paper')) {
    box.insertAdjacentHTML('beforeend', `<p class="hint" style="grid-column: 1 / -1">${kind === 'paper-circle'
      ? 'The paper\'s circle: centre (0.29, 0.25) m, radius 60 mm, 0.5 m/s, counter-clockwise.'
      : 'The paper\'s line: (0.22, 0.19) → (0.35, 0.29) m, S-curve 0.5 m/s, 10 m/s², 400 m/s³.'}</p>`);
  }
}

// The trajectory the form describes, or null (each bad field marked).
export function formTrajectory() {
  const box = $('trajectory-fields');
  clearFieldErrors(box);
  let ok = true;
  for (const input of box.querySelectorAll('input[data-name]')) if (fieldNumber(input) === null) ok = false;
  if ($('trajectory').value === 'waypoints') {
    const rows = $('traj-points').value.split('\n').map((l) => l.trim()).filter(Boolean);
    const bad = rows.findIndex((l) => { const v = l.split(/[ ,;]+/).map(Number); return v.length !== 2 || !v.every(Number.isFinite); });
    if (rows.length < 2 || bad >= 0) {
      setFieldError($('traj-points'), rows.length < 2 ? 'give at least two points' : `line ${bad + 1}: two numbers, x and y`);
      ok = false;
    }
  }
  return ok ? trajectoryBody() : null;
}

function trajectoryBody() {
  const kind = $('trajectory').value;
  const body = { kind, approach: $('approach').checked };
  for (const input of $('trajectory-fields').querySelectorAll('input[data-name]')) {
    const name = input.dataset.name;
    const value = Number(input.value);
    if (input.dataset.index !== '') {
      body[name] = body[name] || [0, 0];
      body[name][Number(input.dataset.index)] = value;
    } else {
      body[name] = value;
    }
  }
  if (kind === 'circle') body.direction = $('traj-direction').value;
  if (kind === 'waypoints') {
    body.points = $('traj-points').value.split('\n').map((l) => l.trim()).filter(Boolean).map((l) => l.split(/[ ,;]+/).map(Number));
  }
  return body;
}

function describePreview(p) {
  const torque = p.peak_torque_nm.map((t) => t.toFixed(1)).join(' / ');
  return `duration ${p.duration_s.toFixed(2)} s${p.approach_s > 0 ? ` (approach ${p.approach_s.toFixed(2)} s)` : ''}, ` +
    `peak speed ${p.peak_speed_m_s.toFixed(2)} m/s, peak torque ${torque} N·m (limit ${p.torque_limit_nm})` +
    (p.version ? ` — loaded as v${p.version}` : ' — preview');
}

// The planned path drawn and described (with `note` after the description).
export function showPreview(p, note) {
  state.path = p.points_m;
  $('trajectory-info').textContent = describePreview(p) + note;
  state.dirty = true;
}

async function sendTrajectory(dryRun) {
  const box = $('trajectory-fields');
  showError('trajectory-error', null);
  try {
    const body = formTrajectory();
    if (!body) return;
    const p = dryRun
      ? await api('POST', '/api/trajectory?dry_run=true', body)
      : await command(() => api('POST', '/api/trajectory', body), 'trajectory-error');
    if (!dryRun) { state.loadedBody = body; state.loadedVersion = p.version; }
    showPreview(p, '');
  } catch (e) {
    showFieldError(box, 'trajectory-error', e);
  }
}

// The form for the selected kind, and its buttons.
export function setupTrajectory() {
  renderTrajectoryFields();
  $('trajectory').addEventListener('change', () => { renderTrajectoryFields(); clearFieldErrors($('trajectory-fields')); showError('trajectory-error', null); });
  $('preview').addEventListener('click', () => sendTrajectory(true));
  $('load').addEventListener('click', () => sendTrajectory(false));
}
