// The session: logging in with a token (its role decides what the page lets one do), logging
// out, and the controls each role may use.

import { api } from './api.js';
import { $, showError } from './dom.js';
import { loadAlarms } from './alarms.js';
import { loadConnect } from './connect.js';
import { loadController } from './controller.js';
import { loadEvents } from './events.js';
import { loadJobs } from './jobs.js';
import { ensureLease } from './lease.js';
import { loadRuns } from './runs.js';
import { holderName, isOperator, state } from './state.js';
import { pollState } from './status.js';
import { connect } from './stream.js';
import { loadRobot } from './view.js';

export async function login(token) {
  state.token = token;
  try {
    const s = await api('GET', '/api/state');
    state.role = s.role;
    sessionStorage.setItem('trident-token', token);
    showError('session-error', null);
  } catch (e) {
    state.role = null;
    state.token = '';
    sessionStorage.removeItem('trident-token');
    showError('session-error', e.status === 401 ? new Error('unknown token') : e);
    applyRole();
    return;
  }
  applyRole();
  await Promise.all([loadRobot(), loadController(), loadRuns(), loadAlarms(), loadJobs(), loadEvents(), loadConnect()]);
  if (isOperator()) ensureLease().catch(() => {});
  connect();
  pollState();
}

function logout() {
  if (state.lease) api('DELETE', '/api/lease').catch(() => {});
  state.token = '';
  state.role = null;
  state.lease = '';
  sessionStorage.clear();
  if (state.ws) state.ws.close();
  state.lastFrameMs = 0;
  applyRole();
}

// Enable what the role may use: viewers watch, stop and e-stop; operators command.
export function applyRole() {
  const viewer = state.role === 'viewer';
  const loggedIn = !!state.role;
  $('login-form').hidden = loggedIn;
  document.body.classList.toggle('logged-out', !loggedIn);
  $('who').hidden = !loggedIn;
  $('role').textContent = state.role || '';
  $('who-name').textContent = loggedIn ? `(${holderName()})` : '';
  $('viewer-note').hidden = !viewer;
  for (const el of document.querySelectorAll('[data-motion], [data-operator], #gain-fields input, #trajectory-fields input')) {
    if (el.closest('#trajectory-fields')) continue; // viewers may still preview paths
    el.disabled = !isOperator();
    el.title = isOperator() ? '' : 'needs the operator token (viewers watch, stop and e-stop)';
  }
  $('stop').disabled = !loggedIn;
  $('preview').disabled = !loggedIn;
  // The E-stop is never disabled; logged out it cannot reach the robot, and says so.
  $('estop-note').hidden = loggedIn;
}

// The login form (the name is remembered on this browser) and the logout button.
export function setupSession() {
  $('operator-name').value = localStorage.getItem('trident-name') || '';
  $('login-form').addEventListener('submit', (ev) => {
    ev.preventDefault();
    const name = $('operator-name').value.trim();
    if (name) localStorage.setItem('trident-name', name.slice(0, 64));
    login($('token').value.trim());
  });
  $('logout').addEventListener('click', logout);
}
