// The alarms panel: what was raised and when, in engineering terms (the value, the limit, for
// how long, on which gains), and in a row's details drawer what the loop did, what to do and
// who cleared it; a Scope link on an alarm the flight recorder captured (its `capture`: the
// Scope tab opens with it); the count of active alarms on the panel's tab; the safety limits in
// effect (GET /api/alarms's `limits`) in the Drive panel.

import { api } from './api.js';
import { $ } from './dom.js';
import { openCapture } from './scope.js';
import { state } from './state.js';

// Which alarm rows have their details open (by alarm id), kept across reloads of the list.
const open = new Set();
// The list drawn last (drawn again only when it changed: a focused button keeps its focus).
let shownKey = '';
// The flight recorder's capture of an alarm is named once its window is recorded (the seconds
// after the fault too): the list is read again until the newest alarm has it, a few times.
const captureWait = { id: null, tries: 0, timer: null };
const CAPTURE_TRIES = 8;

function awaitCapture(alarms) {
  const newest = alarms[alarms.length - 1];
  // A server without the flight recorder has no `capture` field: nothing to wait for.
  if (!newest || !('capture' in newest) || newest.capture || captureWait.timer) return;
  if (captureWait.id !== newest.id) Object.assign(captureWait, { id: newest.id, tries: 0 });
  if (captureWait.tries >= CAPTURE_TRIES) return;
  captureWait.tries += 1;
  captureWait.timer = setTimeout(() => { captureWait.timer = null; loadAlarms().catch(() => {}); }, 1000);
}

// GET /api/alarms: the last 50, newest first, and how many are active.
export async function loadAlarms() {
  if (!state.role) return;
  const { alarms, raised, active, limits } = await api('GET', '/api/alarms');
  awaitCapture(alarms);
  $('alarms-summary').textContent = raised === 0 ? 'none since start' : `${active} active of ${raised}`;
  const badge = $('alarms-badge');
  badge.hidden = !active;
  badge.textContent = active ? String(active) : '';
  badge.setAttribute('aria-label', `${active} active`);
  if (limits) showLimits(limits);
  const key = JSON.stringify(alarms.slice(-50));
  if (key === shownKey) return;
  shownKey = key;
  const body = $('alarms');
  body.innerHTML = '';
  const time = (ms) => new Date(ms).toLocaleTimeString();
  for (const a of alarms.slice(-50).reverse()) {
    const tr = document.createElement('tr');
    tr.className = a.cleared_by ? '' : 'active';
    for (const text of [a.id, time(a.raised_unix_ms), a.kind, a.detail,
      a.cleared_by ? `${time(a.cleared_unix_ms)} by ${a.cleared_by}` : 'not cleared']) {
      const td = document.createElement('td');
      td.textContent = text;
      tr.appendChild(td);
    }
    const td = document.createElement('td');
    const toggle = Object.assign(document.createElement('button'), { type: 'button', className: 'link', textContent: 'Details' });
    const detailsId = `alarm-${a.id}-details`;
    toggle.setAttribute('aria-expanded', String(open.has(a.id)));
    toggle.setAttribute('aria-controls', detailsId);
    toggle.setAttribute('aria-label', `Details of alarm ${a.id}`);
    td.append(toggle);
    if (a.capture) {
      const scope = Object.assign(document.createElement('button'), { type: 'button', className: 'link', textContent: 'Scope' });
      scope.setAttribute('aria-label', `Scope capture ${a.capture} of alarm ${a.id}`);
      scope.title = 'the flight recorder\'s capture of the seconds around it, in the Scope tab';
      scope.addEventListener('click', () => openCapture(a.capture));
      td.append(scope);
    }
    tr.append(td);
    body.appendChild(tr);
    // The drawer: the whole width of the table, text that wraps.
    const details = document.createElement('tr');
    details.className = 'details';
    details.id = detailsId;
    details.hidden = !open.has(a.id);
    const cell = document.createElement('td');
    cell.colSpan = 6;
    const dl = document.createElement('dl');
    dl.className = 'limits';
    for (const [k, v] of [['what happened', a.detail], ['what the loop did', a.reaction], ['what to do', a.remedy],
      ['cleared', a.cleared_by ? `${time(a.cleared_unix_ms)} by ${a.cleared_by}` : 'not cleared']]) {
      dl.append(Object.assign(document.createElement('dt'), { textContent: k }), Object.assign(document.createElement('dd'), { textContent: v || '—' }));
    }
    cell.append(dl);
    details.append(cell);
    body.appendChild(details);
    toggle.addEventListener('click', () => {
      const show = details.hidden;
      details.hidden = !show;
      toggle.setAttribute('aria-expanded', String(show));
      if (show) open.add(a.id); else open.delete(a.id);
    });
  }
}

// The safety limits in effect, one line each in engineering units ("following error: 3 mm for
// 20 ms"); keys this page does not know are shown as they come.
export function showLimits(l) {
  const ms = (s) => `${+(s * 1e3).toPrecision(3)} ms`;
  const known = [
    ['loop period', ['period_s'], () => ms(l.period_s)],
    ['following error', ['following_error_m', 'following_error_timeout_s'], () => `${+(l.following_error_m * 1e3).toPrecision(3)} mm for ${ms(l.following_error_timeout_s)}`],
    ['joint speed', ['max_joint_speed_rad_s'], () => `${l.max_joint_speed_rad_s} rad/s`],
    ['torque', ['torque_limit_nm', 'robot_torque_limit_nm', 'torque_saturation_timeout_s'], () => `${l.torque_limit_nm} N·m (the robot's ${l.robot_torque_limit_nm} N·m), at it for at most ${ms(l.torque_saturation_timeout_s)}`],
    ['feedback age', ['feedback_watchdog_s'], () => `at most ${ms(l.feedback_watchdog_s)}`],
    ['singularity margins', ['min_sin_passive', 'min_sigma_u'], () => `|sin θb| ≥ ${l.min_sin_passive}, σmin(U) ≥ ${l.min_sigma_u}`],
    ['margins on a path', ['path_min_sin_passive', 'path_min_sigma_u', 'margin_fraction'], () => `|sin θb| ≥ ${l.path_min_sin_passive}, σmin(U) ≥ ${l.path_min_sigma_u}`],
    ['overruns in a row', ['max_consecutive_overruns'], () => String(l.max_consecutive_overruns)],
    ['drive errors in a row', ['max_consecutive_drive_errors'], () => String(l.max_consecutive_drive_errors)],
    ['enabling', ['enable_timeout_s'], () => `within ${l.enable_timeout_s} s`],
    ['a stop', ['stop_time_limit_s', 'stop_deceleration_m_s2', 'stop_jerk_m_s3', 'standstill_speed_m_s'],
      () => `at ${l.stop_deceleration_m_s2} m/s² (jerk ${l.stop_jerk_m_s3} m/s³), standstill below ${l.standstill_speed_m_s} m/s within ${l.stop_time_limit_s} s`],
    ['jog speed', ['jog_max_speed_m_s'], () => `at most ${l.jog_max_speed_m_s} m/s`],
    ['reactions', ['reactions'], () => Object.entries(l.reactions || {}).map(([k, v]) => `${k}: ${v}`).join('; ')],
  ];
  const rows = [];
  const used = new Set();
  for (const [label, keys, text] of known) {
    if (!keys.every((k) => k in l)) continue;
    keys.forEach((k) => used.add(k));
    rows.push([label, text()]);
  }
  for (const [k, v] of Object.entries(l)) if (!used.has(k)) rows.push([k.replace(/_/g, ' '), typeof v === 'object' ? JSON.stringify(v) : String(v)]);
  $('limits').replaceChildren(...rows.flatMap(([k, v]) => [
    Object.assign(document.createElement('dt'), { textContent: k }),
    Object.assign(document.createElement('dd'), { textContent: v }),
  ]));
}
