// The live stream (/api/stream over a WebSocket, reconnecting by itself): each frame updates
// the status bar, the trail and the plots' series; each event reloads what it changed. After a
// second without a frame the views say how old their data is.

import { $ } from './dom.js';
import { loadAlarms } from './alarms.js';
import { loadController } from './controller.js';
import { jogEdgeCheck } from './jog.js';
import { pushSeries } from './plots.js';
import { loadRuns } from './runs.js';
import { state } from './state.js';
import { pollState, setConnection, setMode } from './status.js';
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

function onFrame(f) {
  state.lastFrameMs = Date.now();
  // Plots run on the time since the current run started (or since the first frame seen).
  const running = f.mode === 'running';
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
