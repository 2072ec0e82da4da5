// The status bar and the drive panel: mode and fault, lease holder, loop health, the drive's
// axes and bus, the connection; from GET /api/state every second (and from the stream's frames,
// see stream.js).

import { api } from './api.js';
import { $ } from './dom.js';
import { holderName, isOperator, state } from './state.js';

export function setMode(mode, fault) {
  const el = $('mode');
  el.textContent = mode || 'offline';
  el.className = `mode ${mode || ''}`;
  const f = $('fault');
  f.hidden = !fault;
  if (fault) f.textContent = `fault: ${fault}${state.faultDetail ? ` (${state.faultDetail})` : ''}`;
}

export function setConnection(on, text) {
  const el = $('connection');
  el.className = `conn ${on ? 'on' : 'off'}`;
  el.textContent = text;
}

export async function pollState() {
  if (!state.role) return;
  try {
    const s = await api('GET', '/api/state');
    state.leaseHolder = s.lease ? s.lease.holder : null;
    const mine = s.lease && state.lease && s.lease.holder === holderName();
    $('lease-holder').textContent = s.lease ? `${s.lease.holder}${mine ? ' (you)' : ''}` : 'free';
    // Holding it: Release, not Take control. Held by this name but not by this tab: offer to
    // take it over.
    $('lease-take').hidden = !!mine;
    $('lease-release').hidden = !mine;
    $('lease-takeover').hidden = !(isOperator() && s.lease && !state.lease && s.lease.holder === holderName());
    showLoopHealth(s.loop);
    const alarm = $('alarm');
    alarm.hidden = !s.alarms || s.alarms.length === 0;
    alarm.textContent = alarm.hidden ? '' : `alarm: ${s.alarms.map((a) => a.message).join('; ')}`;
    showDrive(s.drive);
    if (!state.ws || state.ws.readyState !== WebSocket.OPEN) {
      setMode(s.mode, s.fault);
      $('gains-version').textContent = s.gains_version ?? '—';
    }
  } catch (e) {
    if (e.status === 0) setConnection(false, 'server unreachable');
  }
}

// Period error p99 against the period (amber above 10 %, red above 50 %); overruns in the last
// 10 s (amber when any, red above 10).
export function showLoopHealth(loop) {
  const p99 = loop.period_error_us.p99;
  const periodUs = state.robot ? state.robot.period_s * 1e6 : 2000;
  $('loop-p99').textContent = `${p99.toFixed(0)} µs`;
  $('loop-p99-box').className = `health ${p99 > 0.5 * periodUs ? 'bad' : p99 > 0.1 * periodUs ? 'warn' : ''}`;
  const now = Date.now();
  state.overrunHistory = state.overrunHistory.filter(([t]) => now - t <= 10000);
  state.overrunHistory.push([now, loop.overruns]);
  const recent = loop.overruns - state.overrunHistory[0][1];
  $('loop-overruns').textContent = `${loop.overruns}${recent > 0 ? ` (+${recent} in 10 s)` : ''}`;
  $('loop-overruns-box').className = `health ${recent > 10 ? 'bad' : recent > 0 ? 'warn' : ''}`;
}

const hex4 = (v) => `0x${v.toString(16).padStart(4, '0')}`;

// The drive's axes (CiA 402 state, statusword, torque, error code with its meaning) and bus.
function showDrive(d) {
  if (!d) return;
  $('drive-name').textContent = d.name;
  const body = $('drive-axes');
  body.replaceChildren(...d.axes.map((a) => {
    const tr = document.createElement('tr');
    tr.className = a.state === 'fault' || a.state === 'fault-reaction-active' ? 'fault' : a.state === 'operation-enabled' ? 'enabled' : '';
    const error = a.error_code ? `${hex4(a.error_code)} ${a.error_text}` : '—';
    for (const text of [a.axis, a.joint, a.state, hex4(a.statusword), a.torque_actual_nm.toFixed(2), error]) {
      const td = document.createElement('td');
      td.textContent = text;
      tr.append(td);
    }
    return tr;
  }));
  const b = d.bus;
  $('drive-bus').textContent = b
    ? `bus: ${b.frames} frames, ${b.working_counter_errors} working-counter errors, ${b.lost_frames} lost, ` +
      `exchange mean ${b.frames ? (1e6 * b.exchange_s_sum / b.frames).toFixed(0) : '—'} µs, max ${(1e6 * b.exchange_s_max).toFixed(0)} µs`
    : '';
  $('drive-fault').textContent = d.fault_detail ?? '';
}

// The state polled every second while logged in.
export function setupStatus() {
  setInterval(pollState, 1000);
}
