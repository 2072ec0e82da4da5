// The live stream (/api/stream over a WebSocket, reconnecting by itself): each frame updates
// the status bar, the trail and the plots' series; each event reloads what it changed. After a
// second without a frame the views say how old their data is.

import { $ } from './dom.js';
import { loadAlarms } from './alarms.js';
import { loadController } from './controller.js';
import { jogEdgeCheck } from './jog.js';
import { emptySeries, pushSeries } from './plots.js';
import { loadRuns } from './runs.js';
import { state } from './state.js';
import { pollState, setConnection, setMode } from './status.js';
import { toast } from './toast.js';
import { loadRobot } from './view.js';

export function connect() {
  if (!state.token) return;
  if (state.ws && state.ws.readyState <= WebSocket.OPEN) return;
  const proto = location.protocol === 'https:' ? 'wss' : 'ws';
  const ws = new WebSocket(`${proto}://${location.host}/api/stream?token=${encodeURIComponent(state.token)}&rate_hz=${state.rateHz}`);
  state.ws = ws;
  setConnection(false, 'connecting…');
  ws.onopen = () => { state.wsRetryMs = 500; setConnection(true, 'live'); };
  ws.onmessage = (m) => onMessage(JSON.parse(m.data));
  ws.onclose = () => {
    if (!state.token) { setConnection(false, 'logged out'); return; }
    const wait = state.wsRetryMs;
    setConnection(false, `reconnecting in ${(wait / 1000).toFixed(1)} s`);
    state.wsRetryMs = Math.min(state.wsRetryMs * 2, 5000);
    setTimeout(() => { if (state.token) { loadRobot().catch(() => {}); connect(); } }, wait);
  };
}

function onMessage(msg) {
  if (msg.type === 'state') onFrame(msg);
  else if (msg.type === 'event') onEvent(msg);
}

function onEvent(e) {
  if (e.event === 'fault') {
    state.faultDetail = e.detail_text || (e.detail == null ? '' : `${e.detail_meaning} ${Number(e.detail).toPrecision(3)}`);
    loadAlarms().catch(() => {});
  }
  if (e.event === 'gains-changed') loadController();
  if (e.event === 'run-ended') { loadRuns(); pollState(); }
  if (e.event === 'alarm' || e.event === 'run-failed' || e.event === 'run-unrecorded') pollState();
  if (e.event === 'lease-changed') pollState();
  if (e.event === 'mode-changed' && e.to === 'disabled') { state.faultDetail = ''; loadAlarms().catch(() => {}); }
  if (e.event === 'mode-changed' && e.to === 'estop') loadAlarms().catch(() => {});
}

// The motion segment running now, from the stream's frames: the sum of squared errors per axis,
// frames, the peak |torque|, and the modes it went through since (how it ended).
const segment = { on: false, sum: [0, 0], n: 0, peak: 0, via: '' };

// A toast when the robot stops running: how it ended, its RMS error and peak torque (from the
// frames the page received, so at the stream's rate).
function followSegment(f) {
  if (f.mode === 'running') {
    if (!segment.on) Object.assign(segment, { on: true, sum: [0, 0], n: 0, peak: 0, via: '' });
    segment.sum[0] += f.error_m[0] ** 2;
    segment.sum[1] += f.error_m[1] ** 2;
    segment.n += 1;
    segment.peak = Math.max(segment.peak, ...f.torque_nm.map(Math.abs));
    return;
  }
  if (!segment.on) return;
  if (f.mode === 'stopping') { segment.via = 'stopping'; return; }
  segment.on = false;
  const how = f.mode === 'fault' ? `fault${f.fault ? `: ${f.fault}` : ''}` : f.mode === 'estop' ? 'e-stop'
    : f.mode === 'disabled' ? 'disabled mid-run' : segment.via === 'stopping' ? 'stopped' : 'completed';
  const rms = segment.sum.map((s) => (Math.sqrt(s / Math.max(1, segment.n)) * 1e6).toFixed(0));
  toast(`Run ended — ${how}: RMS error x/y ${rms[0]}/${rms[1]} µm, peak torque ${segment.peak.toFixed(1)} N·m ` +
    `(from the ${state.rateHz} Hz stream; the recorded run has every cycle).`, { bad: /fault|e-stop|disabled/.test(how) });
}

function onFrame(f) {
  state.lastFrameMs = Date.now();
  followSegment(f);
  // Plots run on the time since the current run started (or since the first frame seen).
  const running = f.mode === 'running';
  // The server restarted (its time starts again): the old series and their time origin go.
  if (state.latest && f.t < state.latest.t) { state.series = emptySeries(); state.runT0 = null; }
  if (state.runT0 === null || (running && !state.wasRunning)) state.runT0 = f.t;
  state.wasRunning = running;
  state.latest = f;
  jogEdgeCheck(f);
  setMode(f.mode, f.fault);
  $('gains-version').textContent = f.gains_version;
  $('gains-version-2').textContent = f.gains_version;
  $('controller-kind').textContent = f.controller.toUpperCase();
  state.dropped = f.dropped;
  $('stream-drops').textContent = `${f.dropped + f.lost}`;
  state.trail.push(f.position_m);
  if (state.trail.length > 600) state.trail.splice(0, state.trail.length - 600);
  if (!state.paused) pushSeries(f);
  state.dirty = true;
}

// Whether the stream has stopped: logged in, frames came, none for a second.
const streamStale = () => !!state.role && state.lastFrameMs > 0 && Date.now() - state.lastFrameMs > 1000;

// The stream's pulse: the stale overlays over the views, checked four times a second; the
// first frame removes them.
export function setupStream() {
  setInterval(() => {
    const stale = streamStale();
    for (const id of ['stale-view', 'stale-plots']) {
      const el = $(id);
      el.hidden = !stale;
      if (stale) el.querySelector('.stale-age').textContent = `${((Date.now() - state.lastFrameMs) / 1000).toFixed(1)} s`;
    }
  }, 250);
}
