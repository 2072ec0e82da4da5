// The motion buttons: Enable, Disable, Reset, Start (loading the selected trajectory first when
// needed), Stop, and the E-stop (also on Escape, see jog.js).

import { api, ApiError } from './api.js';
import { $, showError } from './dom.js';
import { showFieldError } from './fields.js';
import { loadAlarms } from './alarms.js';
import { command } from './lease.js';
import { state } from './state.js';
import { formTrajectory, showPreview } from './trajectory.js';

const motion = (action) => api('POST', `/api/motion/${action}`);

async function waitForMode(mode, ms) {
  const until = Date.now() + ms;
  while (Date.now() < until) {
    const s = await api('GET', '/api/state');
    if (s.mode === mode) return;
    await new Promise((r) => setTimeout(r, 30));
  }
}

// The E-stop: torque off at once. Logged out it cannot reach the robot: the note beside it says
// so louder and the token field takes the focus.
export function estop() {
  if (!state.token) {
    $('estop-note').classList.add('urgent');
    $('token').focus();
    return Promise.resolve();
  }
  return motion('estop').catch((e) => showError('motion-error', e));
}

// The motion panel's buttons and the E-stop.
export function setupMotion() {
  $('enable').addEventListener('click', () => command(() => motion('enable'), 'motion-error').catch(() => {}));
  $('disable').addEventListener('click', () => command(() => motion('disable'), 'motion-error').catch(() => {}));
  $('reset').addEventListener('click', () => command(() => motion('reset'), 'motion-error').then(() => loadAlarms()).catch(() => {}));
  // Start does what it says in one press: the trajectory selected is loaded first when it is not
  // the one loaded (validated before anything else happens: a path the server refuses never
  // enables the robot), then a disabled robot is enabled, then it starts. The server runs only the
  // motion it validated at load time; if the robot has moved since (a jog, a stop), Start is
  // refused with start_away, and the loaded trajectory is planned again from here (its new
  // approach validated and previewed) and started.
  // A job that moved the robot (an identification, a frequency response) loaded a path of its
  // own: the server's trajectory version is then not the one this page loaded, and Start loads
  // the selected trajectory again (it started the job's path before).
  $('start').addEventListener('click', () => command(async () => {
    // A program loaded by the Program panel stays the selection until the trajectory form is
    // touched again (program.js).
    const selected = state.loadedBody && state.loadedBody.program != null ? state.loadedBody : formTrajectory();
    if (!selected) throw new Error('fix the trajectory fields marked first');
    const now = await api('GET', '/api/state');
    const replaced = state.loadedVersion != null && now.trajectory_version != null && now.trajectory_version !== state.loadedVersion;
    if (!state.loadedBody || replaced || JSON.stringify(selected) !== JSON.stringify(state.loadedBody)) {
      showError('trajectory-error', null);
      try {
        const p = await api('POST', '/api/trajectory', selected);
        state.loadedBody = selected;
        state.loadedVersion = p.version;
        showPreview(p, ' — loaded by Start');
      } catch (e) {
        showFieldError($('trajectory-fields'), 'trajectory-error', e);
        throw new ApiError(e.status, e.code, `not started: the trajectory was refused (${e.message})`, e.field);
      }
    }
    const mode = state.latest ? state.latest.mode : now.mode;
    if (mode === 'disabled') { await motion('enable'); await waitForMode('enabled', 1500); }
    state.trail = [];
    try {
      return await motion('start');
    } catch (e) {
      if (e.code !== 'start_away' || !state.loadedBody) throw e;
      const p = await api('POST', '/api/trajectory', state.loadedBody);
      state.loadedVersion = p.version;
      showPreview(p, ' — planned again from here');
      return motion('start');
    }
  }, 'motion-error').catch(() => {}));
  $('stop').addEventListener('click', () => motion('stop').catch((e) => showError('motion-error', e)));
  $('estop').addEventListener('click', estop);
}
