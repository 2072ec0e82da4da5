// Trident dashboard: watch, command and tune the robot live. Plain JavaScript, no build step;
// uPlot (vendored) draws the time series, a canvas draws the mechanism to scale.
'use strict';

const $ = (id) => document.getElementById(id);
const HISTORY_S = 6;

const app = {
  token: sessionStorage.getItem('trident-token') || '',
  role: null,
  lease: sessionStorage.getItem('trident-lease') || '',
  robot: null,
  controller: null,
  latest: null,
  rateHz: 50,
  path: [],
  loadedBody: null, // the last trajectory request loaded, planned again when the robot has moved
  trail: [],
  paused: false,
  ws: null,
  wsRetryMs: 500,
  dropped: 0,
  plots: {},
  series: null,
  dirty: false,
};

// ---- API -------------------------------------------------------------------------------------

class ApiError extends Error {
  constructor(status, code, message, field) {
    super(message);
    this.status = status;
    this.code = code;
    this.field = field;
  }
}

async function api(method, path, body) {
  const headers = { Authorization: `Bearer ${app.token}` };
  if (app.lease) headers['X-Lease-Id'] = app.lease;
  if (body !== undefined) headers['Content-Type'] = 'application/json';
  let response;
  try {
    response = await fetch(path, { method, headers, body: body === undefined ? undefined : JSON.stringify(body) });
  } catch (e) {
    throw new ApiError(0, 'offline', 'the server is not reachable');
  }
  const text = await response.text();
  let data = null;
  try { data = text ? JSON.parse(text) : null; } catch { data = text; }
  if (!response.ok) {
    const e = (data && data.error) || {};
    throw new ApiError(response.status, e.code || 'error', e.message || response.statusText, e.field);
  }
  return data;
}

function showError(id, e) {
  $(id).textContent = e ? (e.message || String(e)) : '';
}

const isOperator = () => app.role === 'operator';
// The lease holder's name: asked at login, remembered on this browser.
const holderName = () => localStorage.getItem('trident-name') || 'dashboard';

// The lease: taken on demand, renewed while held. Held by this operator's name elsewhere (a
// second tab, a tab that closed without giving it back), it can be taken over after a
// confirmation.
async function ensureLease() {
  if (!isOperator()) throw new ApiError(403, 'forbidden', 'needs the operator token');
  if (app.lease) return;
  let r;
  try {
    r = await api('POST', '/api/lease', { holder: holderName() });
  } catch (e) {
    if (e.code === 'lease_held' && app.leaseHolder === holderName()) $('lease-takeover').hidden = false;
    throw e;
  }
  app.lease = r.lease_id;
  sessionStorage.setItem('trident-lease', app.lease);
  $('lease-takeover').hidden = true;
}

async function takeOver() {
  const ok = await confirmDialog('Take over control',
    `The control lease is held by "${holderName()}" in another tab or window. Take it over here? ` +
    'Commands from the other one will be refused from now on.', 'Take over');
  if (!ok) return;
  const r = await api('POST', '/api/lease', { holder: holderName(), take_over: true });
  app.lease = r.lease_id;
  sessionStorage.setItem('trident-lease', app.lease);
  $('lease-takeover').hidden = true;
  pollState();
}

setInterval(async () => {
  if (!app.lease || !isOperator()) return;
  try { await api('POST', '/api/lease', { holder: holderName() }); }
  catch (e) { if (e.status === 409) { app.lease = ''; sessionStorage.removeItem('trident-lease'); } }
}, 10000);

// Closing the tab gives the lease back (a keepalive request outlives the page). Both events:
// browsers do not all fire pagehide when a tab is closed; the first one releases.
const releaseOnClose = () => {
  if (!app.lease || !app.token) return;
  fetch('/api/lease', { method: 'DELETE', keepalive: true, headers: { Authorization: `Bearer ${app.token}`, 'X-Lease-Id': app.lease } });
  app.lease = '';
  sessionStorage.removeItem('trident-lease');
};
window.addEventListener('beforeunload', releaseOnClose);
window.addEventListener('pagehide', releaseOnClose);

// A modal confirmation (a <dialog>, reachable by keyboard): resolves true on confirm.
function confirmDialog(title, text, okLabel = 'Confirm') {
  const d = $('confirm-dialog');
  $('confirm-title').textContent = title;
  $('confirm-text').textContent = text;
  $('confirm-ok').textContent = okLabel;
  return new Promise((resolve) => {
    const done = (value) => { d.close(); $('confirm-ok').onclick = null; $('confirm-cancel').onclick = null; resolve(value); };
    $('confirm-ok').onclick = () => done(true);
    $('confirm-cancel').onclick = () => done(false);
    d.oncancel = (e) => { e.preventDefault(); done(false); };
    d.showModal();
    $('confirm-cancel').focus();
  });
}

// A motion command; a 409 for a lost lease is retried once with a fresh one.
async function command(fn, errorId) {
  showError(errorId, null);
  try {
    await ensureLease();
    try { return await fn(); }
    catch (e) {
      if (e.status === 409 && (e.code === 'no_lease' || e.code === 'lease_held') && app.lease) {
        app.lease = '';
        await ensureLease();
        return await fn();
      }
      throw e;
    }
  } catch (e) {
    showError(errorId, e);
    throw e;
  }
}

// ---- Session ---------------------------------------------------------------------------------

async function login(token) {
  app.token = token;
  try {
    const state = await api('GET', '/api/state');
    app.role = state.role;
    sessionStorage.setItem('trident-token', token);
    showError('session-error', null);
  } catch (e) {
    app.role = null;
    app.token = '';
    sessionStorage.removeItem('trident-token');
    showError('session-error', e.status === 401 ? new Error('unknown token') : e);
    applyRole();
    return;
  }
  applyRole();
  await Promise.all([loadRobot(), loadController(), loadRuns(), loadAlarms()]);
  if (isOperator()) ensureLease().catch(() => {});
  connect();
  pollState();
}

function logout() {
  if (app.lease) api('DELETE', '/api/lease').catch(() => {});
  app.token = '';
  app.role = null;
  app.lease = '';
  sessionStorage.clear();
  if (app.ws) app.ws.close();
  app.lastFrameMs = 0;
  applyRole();
}

function applyRole() {
  const viewer = app.role === 'viewer';
  const loggedIn = !!app.role;
  $('login-form').hidden = loggedIn;
  $('who').hidden = !loggedIn;
  $('role').textContent = app.role || '';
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

$('operator-name').value = localStorage.getItem('trident-name') || '';
$('login-form').addEventListener('submit', (ev) => {
  ev.preventDefault();
  const name = $('operator-name').value.trim();
  if (name) localStorage.setItem('trident-name', name.slice(0, 64));
  login($('token').value.trim());
});
$('lease-takeover').addEventListener('click', () => takeOver().catch((e) => showError('session-error', e)));
$('logout').addEventListener('click', logout);
$('lease-take').addEventListener('click', async () => {
  showError('session-error', null);
  try { app.lease = ''; await ensureLease(); pollState(); } catch (e) { showError('session-error', e); }
});
$('lease-release').addEventListener('click', async () => {
  try { await api('DELETE', '/api/lease'); app.lease = ''; sessionStorage.removeItem('trident-lease'); pollState(); }
  catch (e) { showError('session-error', e); }
});

// ---- Status ----------------------------------------------------------------------------------

function setMode(mode, fault) {
  const el = $('mode');
  el.textContent = mode || 'offline';
  el.className = `mode ${mode || ''}`;
  const f = $('fault');
  f.hidden = !fault;
  if (fault) f.textContent = `fault: ${fault}${app.faultDetail ? ` (${app.faultDetail})` : ''}`;
}

async function pollState() {
  if (!app.role) return;
  try {
    const s = await api('GET', '/api/state');
    app.leaseHolder = s.lease ? s.lease.holder : null;
    const mine = s.lease && app.lease && s.lease.holder === holderName();
    $('lease-holder').textContent = s.lease ? `${s.lease.holder}${mine ? ' (you)' : ''}` : 'free';
    // Held by this name but not by this tab: offer to take it over.
    $('lease-takeover').hidden = !(isOperator() && s.lease && !app.lease && s.lease.holder === holderName());
    showLoopHealth(s.loop);
    const alarm = $('alarm');
    alarm.hidden = !s.alarms || s.alarms.length === 0;
    alarm.textContent = alarm.hidden ? '' : `alarm: ${s.alarms.map((a) => a.message).join('; ')}`;
    showDrive(s.drive);
    if (!app.ws || app.ws.readyState !== WebSocket.OPEN) {
      setMode(s.mode, s.fault);
      $('gains-version').textContent = s.gains_version ?? '—';
    }
  } catch (e) {
    if (e.status === 0) setConnection(false, 'server unreachable');
  }
}
setInterval(pollState, 1000);

// Period error p99 against the period (amber above 10 %, red above 50 %); overruns in the last
// 10 s (amber when any, red above 10).
function showLoopHealth(loop) {
  const p99 = loop.period_error_us.p99;
  const periodUs = app.robot ? app.robot.period_s * 1e6 : 2000;
  $('loop-p99').textContent = `${p99.toFixed(0)} µs`;
  $('loop-p99-box').className = `health ${p99 > 0.5 * periodUs ? 'bad' : p99 > 0.1 * periodUs ? 'warn' : ''}`;
  const now = Date.now();
  app.overrunHistory = (app.overrunHistory || []).filter(([t]) => now - t <= 10000);
  app.overrunHistory.push([now, loop.overruns]);
  const recent = loop.overruns - app.overrunHistory[0][1];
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

function setConnection(on, text) {
  const el = $('connection');
  el.className = `conn ${on ? 'on' : 'off'}`;
  el.textContent = text;
}

// ---- Stream ----------------------------------------------------------------------------------

function connect() {
  if (!app.token) return;
  if (app.ws && app.ws.readyState <= WebSocket.OPEN) return;
  const proto = location.protocol === 'https:' ? 'wss' : 'ws';
  const ws = new WebSocket(`${proto}://${location.host}/api/stream?token=${encodeURIComponent(app.token)}&rate_hz=${app.rateHz}`);
  app.ws = ws;
  setConnection(false, 'connecting…');
  ws.onopen = () => { app.wsRetryMs = 500; setConnection(true, 'live'); };
  ws.onmessage = (m) => onMessage(JSON.parse(m.data));
  ws.onclose = () => {
    if (!app.token) { setConnection(false, 'logged out'); return; }
    const wait = app.wsRetryMs;
    setConnection(false, `reconnecting in ${(wait / 1000).toFixed(1)} s`);
    app.wsRetryMs = Math.min(app.wsRetryMs * 2, 5000);
    setTimeout(() => { if (app.token) { loadRobot().catch(() => {}); connect(); } }, wait);
  };
}

function onMessage(msg) {
  if (msg.type === 'state') onFrame(msg);
  else if (msg.type === 'event') onEvent(msg);
}

function onEvent(e) {
  if (e.event === 'fault') {
    app.faultDetail = e.detail_text || (e.detail == null ? '' : `${e.detail_meaning} ${Number(e.detail).toPrecision(3)}`);
    loadAlarms().catch(() => {});
  }
  if (e.event === 'gains-changed') loadController();
  if (e.event === 'run-ended') { loadRuns(); pollState(); }
  if (e.event === 'alarm' || e.event === 'run-failed' || e.event === 'run-unrecorded') pollState();
  if (e.event === 'lease-changed') pollState();
  if (e.event === 'mode-changed' && e.to === 'disabled') { app.faultDetail = ''; loadAlarms().catch(() => {}); }
  if (e.event === 'mode-changed' && e.to === 'estop') loadAlarms().catch(() => {});
}

// The stream's pulse: after a second without a frame (while logged in) the views say how old
// their data is; the first frame removes the overlay.
setInterval(() => {
  const stale = !!app.role && app.lastFrameMs > 0 && Date.now() - app.lastFrameMs > 1000;
  for (const id of ['stale-view', 'stale-plots']) {
    const el = $(id);
    el.hidden = !stale;
    if (stale) el.querySelector('.stale-age').textContent = `${((Date.now() - app.lastFrameMs) / 1000).toFixed(1)} s`;
  }
}, 250);

// The text alternative of the views: mode, position, error (and torques), every 2 s.
setInterval(() => {
  const f = app.latest;
  if (!f) return;
  const e = Math.hypot(f.error_m[0], f.error_m[1]) * 1e6;
  const stale = app.lastFrameMs && Date.now() - app.lastFrameMs > 1000 ? ' (stream stopped: old data)' : '';
  $('view-summary').textContent = `Mode ${f.mode}${f.fault ? `, fault ${f.fault}` : ''}; end-effector at x ${(f.position_m[0] * 1000).toFixed(1)} mm, ` +
    `y ${(f.position_m[1] * 1000).toFixed(1)} mm; tracking error ${e.toFixed(0)} µm${stale}.`;
  $('plots-summary').textContent = `Latest: error x ${(f.error_m[0] * 1e6).toFixed(0)} µm, y ${(f.error_m[1] * 1e6).toFixed(0)} µm; ` +
    `torques ${f.torque_nm.map((t) => t.toFixed(2)).join(', ')} N·m; V ${f.lyapunov.toPrecision(3)}; period error ${f.period_error_us.toFixed(0)} µs${stale}.`;
}, 2000);

function onFrame(f) {
  app.lastFrameMs = Date.now();
  // Plots run on the time since the current run started (or since the first frame seen).
  const running = f.mode === 'running';
  if (app.runT0 === undefined || (running && !app.wasRunning)) app.runT0 = f.t;
  app.wasRunning = running;
  app.latest = f;
  jogEdgeCheck(f);
  setMode(f.mode, f.fault);
  $('gains-version').textContent = f.gains_version;
  $('gains-version-2').textContent = f.gains_version;
  $('controller-kind').textContent = f.controller.toUpperCase();
  app.dropped = f.dropped;
  $('stream-drops').textContent = `${f.dropped + f.lost}`;
  app.trail.push(f.position_m);
  if (app.trail.length > 600) app.trail.splice(0, app.trail.length - 600);
  if (!app.paused) pushSeries(f);
  app.dirty = true;
}

// ---- Plots -----------------------------------------------------------------------------------

function emptySeries() {
  return { t: [], ex: [], exmin: [], exmax: [], ey: [], eymin: [], eymax: [], t1: [], t2: [], t3: [], v: [], pe: [] };
}
app.series = emptySeries();

function pushSeries(f) {
  const s = app.series;
  const um = (m) => m * 1e6;
  // A new run restarts the time axis: the history before it would read as negative time.
  if (s.t.length && f.t - app.runT0 < s.t[s.t.length - 1]) for (const k in s) s[k].length = 0;
  s.t.push(f.t - app.runT0);
  s.ex.push(um(f.error_m[0])); s.exmin.push(um(f.error_min_m[0])); s.exmax.push(um(f.error_max_m[0]));
  s.ey.push(um(f.error_m[1])); s.eymin.push(um(f.error_min_m[1])); s.eymax.push(um(f.error_max_m[1]));
  s.t1.push(f.torque_nm[0]); s.t2.push(f.torque_nm[1]); s.t3.push(f.torque_nm[2]);
  s.v.push(f.lyapunov);
  s.pe.push(f.period_error_us);
  const keep = HISTORY_S * app.rateHz;
  if (s.t.length > keep) for (const k in s) s[k].splice(0, s[k].length - keep);
}

const PLOT_HEIGHT = 170;
// Axis numbers that stay readable from 1e-6 to 1e4.
const tidy = (u, values) => values.map((v) => (v === 0 ? '0' : Math.abs(v) < 0.01 || Math.abs(v) >= 1e5 ? v.toExponential(0) : String(+v.toPrecision(3))));
// A flat signal still gets a range (±10 %, at least ±1 unit around it) and so sensible ticks.
const yRange = (u, min, max) => {
  if (min == null || max == null) return [0, 1];
  if (max - min < 1e-12) { const pad = Math.max(Math.abs(min) * 0.1, 1); return [min - pad, max + pad]; }
  return uPlot.rangeNum(min, max, 0.1, true);
};
const css = (name) => getComputedStyle(document.documentElement).getPropertyValue(name).trim();

// Drag zooms (uPlot), Shift+drag pans, the wheel zooms around the pointer, a double-click resets
// to following the live data. Zoomed or panned, the plot stops following until then.
function panZoomPlugin() {
  return {
    hooks: {
      ready: (u) => {
        const over = u.over;
        over.addEventListener('wheel', (e) => {
          e.preventDefault();
          const { left } = u.cursor;
          const x = u.posToVal(left, 'x');
          const [a, b] = [u.scales.x.min, u.scales.x.max];
          const k = e.deltaY < 0 ? 0.8 : 1.25;
          app.plotsFrozen = true;
          u.setScale('x', { min: x - (x - a) * k, max: x + (b - x) * k });
        }, { passive: false });
        over.addEventListener('mousedown', (e) => {
          if (!e.shiftKey) return;
          e.preventDefault();
          e.stopPropagation();
          const x0 = e.clientX;
          const [a, b] = [u.scales.x.min, u.scales.x.max];
          const perPx = (b - a) / over.clientWidth;
          app.plotsFrozen = true;
          const move = (m) => { const d = (m.clientX - x0) * perPx; u.setScale('x', { min: a - d, max: b - d }); };
          const up = () => { window.removeEventListener('mousemove', move); window.removeEventListener('mouseup', up); };
          window.addEventListener('mousemove', move);
          window.addEventListener('mouseup', up);
        }, true);
        over.addEventListener('dblclick', () => { app.plotsFrozen = false; app.dirty = true; });
      },
      setSelect: (u) => { if (u.select.width > 0) app.plotsFrozen = true; },
    },
  };
}

function makePlot(el, title, yLabel, series, extra = {}) {
  const width = el.clientWidth || 400;
  const ink = css('--ink');
  const grid = css('--line');
  const axis = { stroke: ink, grid: { stroke: grid }, ticks: { stroke: grid } };
  return new uPlot({
    title, width, height: PLOT_HEIGHT,
    scales: { x: { time: false }, y: { range: yRange } },
    axes: [{ ...axis, label: 'time since the run started [s]', size: 34 }, { ...axis, label: yLabel, size: 64, values: tidy }],
    series: [{ label: 't [s]', value: (u, v) => (v == null ? '—' : v.toFixed(3)) }, ...series],
    legend: { live: true },
    cursor: { drag: { x: true, y: false, setScale: true } },
    plugins: [panZoomPlugin()],
    ...extra,
  }, null, el);
}

function initPlots() {
  for (const p of Object.values(app.plots)) p.destroy();
  app.plots = {};
  for (const id of ['plot-error', 'plot-torque', 'plot-v', 'plot-period']) $(id).replaceChildren();
  const band = 'rgba(31, 95, 191, 0.12)';
  const bandY = 'rgba(224, 123, 0, 0.14)';
  app.plots.error = makePlot($('plot-error'), 'Tracking error (line: latest, band: min–max per frame)', 'error [µm]', [
    { label: 'ex', stroke: '#1f5fbf', width: 1.5 },
    { label: 'ex min', stroke: 'rgba(31,95,191,0.35)', width: 0.5 },
    { label: 'ex max', stroke: 'rgba(31,95,191,0.35)', width: 0.5 },
    { label: 'ey', stroke: '#e07b00', width: 1.5 },
    { label: 'ey min', stroke: 'rgba(224,123,0,0.35)', width: 0.5 },
    { label: 'ey max', stroke: 'rgba(224,123,0,0.35)', width: 0.5 },
  ], { bands: [{ series: [3, 2], fill: band }, { series: [6, 5], fill: bandY }] });
  app.plots.torque = makePlot($('plot-torque'), 'Actuator torques', 'τ [N·m]', [
    { label: 'τ1', stroke: '#1f5fbf', width: 1.2 },
    { label: 'τ2', stroke: '#1c8a4a', width: 1.2 },
    { label: 'τ3', stroke: '#c62828', width: 1.2 },
  ]);
  app.plots.v = makePlot($('plot-v'), 'Lyapunov function V (NCT)', 'V', [{ label: 'V', stroke: '#6a3fb5', width: 1.2 }]);
  app.plots.period = makePlot($('plot-period'), 'Loop period error', 'period error [µs]', [{ label: 'period error', stroke: '#5d6b7a', width: 1 }]);
  app.dirty = true;
}

// Plots follow their boxes (window resizes, layout changes): each box is observed, and the
// grid's minmax(0, 1fr) columns let a box shrink below the plot it holds.
const plotBoxes = { error: 'plot-error', torque: 'plot-torque', v: 'plot-v', period: 'plot-period' };
const plotResizer = new ResizeObserver(() => {
  for (const [k, p] of Object.entries(app.plots)) {
    const w = $(plotBoxes[k]).clientWidth;
    if (w > 0 && Math.abs(w - p.width) > 1) p.setSize({ width: w, height: PLOT_HEIGHT });
  }
});
for (const id of Object.values(plotBoxes)) plotResizer.observe($(id));
// Dark mode follows the system while the page is open.
window.matchMedia('(prefers-color-scheme: dark)').addEventListener('change', () => { initPlots(); app.dirty = true; });

function redrawPlots() {
  const s = app.series;
  // Zoomed or panned: keep the operator's window (the data still updates beneath it).
  const reset = !app.plotsFrozen;
  app.plots.error.setData([s.t, s.ex, s.exmin, s.exmax, s.ey, s.eymin, s.eymax], reset);
  app.plots.torque.setData([s.t, s.t1, s.t2, s.t3], reset);
  app.plots.v.setData([s.t, s.v], reset);
  app.plots.period.setData([s.t, s.pe], reset);
}

$('pause').addEventListener('click', () => {
  app.paused = !app.paused;
  $('pause').textContent = app.paused ? 'Resume' : 'Pause';
  $('pause').setAttribute('aria-pressed', String(app.paused));
});
$('history-s').textContent = HISTORY_S;

// ---- Mechanism view --------------------------------------------------------------------------

async function loadRobot() {
  app.robot = await api('GET', '/api/robot');
  app.dirty = true;
}

function viewTransform(W, H) {
  const pts = [...app.robot.workspace_outline_m, ...app.robot.chains.map((c) => c.base_m)];
  let [x0, y0, x1, y1] = [Infinity, Infinity, -Infinity, -Infinity];
  for (const [x, y] of pts) { x0 = Math.min(x0, x); y0 = Math.min(y0, y); x1 = Math.max(x1, x); y1 = Math.max(y1, y); }
  const pad = 0.04;
  x0 -= pad; y0 -= pad; x1 += pad; y1 += pad;
  const scale = Math.min(W / (x1 - x0), H / (y1 - y0));
  const ox = (W - scale * (x1 - x0)) / 2;
  const oy = (H - scale * (y1 - y0)) / 2;
  return { scale, x: (x) => ox + (x - x0) * scale, y: (y) => H - oy - (y - y0) * scale, x0, y0, x1, y1 };
}

// The canvas keeps its aspect ratio; its backing store follows its size on screen (and the
// pixel ratio), and drawing happens in CSS pixels.
function fitCanvas(canvas) {
  const rect = canvas.getBoundingClientRect();
  const dpr = window.devicePixelRatio || 1;
  const w = Math.round(rect.width * dpr);
  const h = Math.round(rect.height * dpr);
  if (w > 0 && h > 0 && (canvas.width !== w || canvas.height !== h)) {
    canvas.width = w;
    canvas.height = h;
  }
  const ctx = canvas.getContext('2d');
  ctx.setTransform(canvas.width / (rect.width || canvas.width), 0, 0, canvas.height / (rect.height || canvas.height), 0, 0);
  return { ctx, W: rect.width || canvas.width, H: rect.height || canvas.height };
}

function drawMechanism() {
  const canvas = $('mechanism');
  const { ctx, W, H } = fitCanvas(canvas);
  ctx.clearRect(0, 0, W, H);
  const c = {
    ink: css('--ink'), muted: css('--muted'), minor: css('--grid-minor'), major: css('--grid-major'),
    wsFill: css('--ws-fill'), wsLine: css('--ws-line'), path: css('--path'), trail: css('--trail'),
    active: css('--link-active'), passive: css('--link-passive'), bad: css('--bad'), bg: css('--canvas-bg'),
    insetBg: css('--inset-bg'), line: css('--line'),
  };
  if (!app.robot) {
    ctx.fillStyle = c.muted;
    ctx.font = '16px system-ui';
    ctx.fillText('Log in to see the robot.', 24, 40);
    return;
  }
  const T = viewTransform(W, H);
  const P = ([x, y]) => [T.x(x), T.y(y)];
  // Grid over the whole canvas: 1 cm, darker every 5 cm.
  const wx0 = T.x0 - T.x(T.x0) / T.scale;
  const wx1 = wx0 + W / T.scale;
  const wy0 = T.y0 - (H - T.y(T.y0)) / T.scale;
  const wy1 = wy0 + H / T.scale;
  ctx.lineWidth = 1;
  for (let g = Math.ceil(wx0 * 100); g <= wx1 * 100; g++) {
    ctx.strokeStyle = g % 5 === 0 ? c.major : c.minor;
    ctx.beginPath(); ctx.moveTo(T.x(g / 100), 0); ctx.lineTo(T.x(g / 100), H); ctx.stroke();
  }
  for (let g = Math.ceil(wy0 * 100); g <= wy1 * 100; g++) {
    ctx.strokeStyle = g % 5 === 0 ? c.major : c.minor;
    ctx.beginPath(); ctx.moveTo(0, T.y(g / 100)); ctx.lineTo(W, T.y(g / 100)); ctx.stroke();
  }
  // Workspace (where the singularity margins hold).
  ctx.beginPath();
  app.robot.workspace_outline_m.forEach((p, i) => { const [x, y] = P(p); if (i) ctx.lineTo(x, y); else ctx.moveTo(x, y); });
  ctx.closePath();
  ctx.fillStyle = c.wsFill;
  ctx.fill();
  ctx.strokeStyle = c.wsLine;
  ctx.setLineDash([]);
  ctx.lineWidth = 1;
  ctx.stroke();
  // Desired path.
  if (app.path.length > 1) {
    ctx.beginPath();
    app.path.forEach((p, i) => { const [x, y] = P(p); if (i) ctx.lineTo(x, y); else ctx.moveTo(x, y); });
    ctx.strokeStyle = c.path;
    ctx.setLineDash([6, 4]);
    ctx.lineWidth = 1.5;
    ctx.stroke();
    ctx.setLineDash([]);
  }
  // Actual trail.
  if (app.trail.length > 1) {
    ctx.beginPath();
    app.trail.forEach((p, i) => { const [x, y] = P(p); if (i) ctx.lineTo(x, y); else ctx.moveTo(x, y); });
    ctx.strokeStyle = c.trail;
    ctx.lineWidth = 2;
    ctx.stroke();
  }
  const f = app.latest;
  // Everything the error inset must not cover, in canvas pixels: bases, and each chain's
  // active and passive link as segments.
  const keepClear = [];
  // Chains: base A (square), active link A→B, passive link B→O.
  app.robot.chains.forEach((chain, i) => {
    const [ax, ay] = P(chain.base_m);
    keepClear.push([ax, ay, ax, ay]);
    ctx.fillStyle = c.active;
    ctx.fillRect(ax - 9, ay - 9, 18, 18);
    ctx.fillStyle = c.bg;
    ctx.font = 'bold 11px system-ui';
    ctx.fillText(String(i + 1), ax - 3, ay + 4);
    if (!f) return;
    const q = f.joint_angles_rad[i];
    const B = [chain.base_m[0] + chain.active_link_m * Math.cos(q), chain.base_m[1] + chain.active_link_m * Math.sin(q)];
    const [bx, by] = P(B);
    const [ox, oy] = P(f.position_m);
    keepClear.push([ax, ay, bx, by], [bx, by, ox, oy]);
    ctx.lineCap = 'round';
    ctx.strokeStyle = c.active;
    ctx.lineWidth = 9;
    ctx.beginPath(); ctx.moveTo(ax, ay); ctx.lineTo(bx, by); ctx.stroke();
    ctx.strokeStyle = c.passive;
    ctx.lineWidth = 6;
    ctx.beginPath(); ctx.moveTo(bx, by); ctx.lineTo(ox, oy); ctx.stroke();
    ctx.fillStyle = c.bg;
    ctx.strokeStyle = c.active;
    ctx.lineWidth = 2;
    ctx.beginPath(); ctx.arc(bx, by, 5, 0, 2 * Math.PI); ctx.fill(); ctx.stroke();
  });
  if (f) {
    const [ox, oy] = P(f.position_m);
    ctx.fillStyle = c.ink;
    ctx.beginPath(); ctx.arc(ox, oy, 6, 0, 2 * Math.PI); ctx.fill();
    const [rx, ry] = P(f.reference_m);
    ctx.strokeStyle = c.bad;
    ctx.lineWidth = 2;
    ctx.beginPath(); ctx.moveTo(rx - 10, ry); ctx.lineTo(rx + 10, ry); ctx.moveTo(rx, ry - 10); ctx.lineTo(rx, ry + 10); ctx.stroke();
    drawErrorInset(ctx, W, H, f, keepClear, c);
    const e = Math.hypot(f.error_m[0], f.error_m[1]) * 1e6;
    $('view-readout').textContent =
      `x ${(f.position_m[0] * 1000).toFixed(2)} mm  y ${(f.position_m[1] * 1000).toFixed(2)} mm  |e| ${e.toFixed(1)} µm`;
  }
  // Scale bar: 5 cm.
  const bar = 0.05 * T.scale;
  ctx.strokeStyle = c.ink;
  ctx.lineWidth = 3;
  ctx.beginPath(); ctx.moveTo(20, H - 20); ctx.lineTo(20 + bar, H - 20); ctx.stroke();
  ctx.fillStyle = c.ink;
  ctx.font = '12px system-ui';
  ctx.fillText('5 cm', 20, H - 28);
  ctx.fillStyle = c.muted;
  ctx.fillText('x →, y ↑ (m, base frame)', 20 + bar + 12, H - 16);
}

// Distance from point (px, py) to segment [x1, y1, x2, y2].
function segmentDistance(px, py, [x1, y1, x2, y2]) {
  const dx = x2 - x1; const dy = y2 - y1;
  const len2 = dx * dx + dy * dy;
  const t = len2 > 0 ? Math.max(0, Math.min(1, ((px - x1) * dx + (py - y1) * dy) / len2)) : 0;
  return Math.hypot(px - (x1 + t * dx), py - (y1 + t * dy));
}

// Where the inset goes: the corner farthest from every chain (its links and bases), shrunk
// until it clears them, so it never covers the mechanism.
function placeInset(W, H, keepClear) {
  const margin = 16;
  let best = null;
  for (const r of [58, 48, 38, 30]) {
    for (const [cx, cy] of [[W - r - margin, r + margin], [r + margin, r + margin], [W - r - margin, H - r - 40]]) {
      // The circle, and its label under it (sampled along its width), clear of every segment.
      const labelY = cy + r + 10;
      const circle = keepClear.length ? Math.min(...keepClear.map((s) => segmentDistance(cx, cy, s))) - r - 8 : Infinity;
      const label = keepClear.length ? Math.min(...[-60, -30, 0, 30, 60].flatMap((dx) => keepClear.map((s) => segmentDistance(cx + dx, labelY, s)))) - 10 : Infinity;
      const clearance = Math.min(circle, label);
      if (!best || clearance > best.clearance) best = { cx, cy, r, clearance };
      if (clearance > 0) return { cx, cy, r, clearance };
    }
  }
  return best;
}

// Errors are sub-millimetre: an inset magnifies them around the reference (ring = 0.5 mm).
function drawErrorInset(ctx, W, H, f, keepClear, c) {
  const { cx, cy, r, clearance } = placeInset(W, H, keepClear);
  // For the browser tests: where the inset went and how clear of the chains it is [px].
  window.tridentView = { inset: { cx, cy, r, clearance }, segments: keepClear };
  ctx.fillStyle = c.insetBg;
  ctx.strokeStyle = c.line;
  ctx.lineWidth = 1;
  ctx.beginPath(); ctx.arc(cx, cy, r, 0, 2 * Math.PI); ctx.fill(); ctx.stroke();
  ctx.strokeStyle = c.major;
  ctx.beginPath(); ctx.arc(cx, cy, r / 2, 0, 2 * Math.PI); ctx.stroke();
  ctx.strokeStyle = c.bad;
  ctx.beginPath(); ctx.moveTo(cx - 8, cy); ctx.lineTo(cx + 8, cy); ctx.moveTo(cx, cy - 8); ctx.lineTo(cx, cy + 8); ctx.stroke();
  const k = r / 0.0005;
  const dx = Math.max(-r, Math.min(r, -f.error_m[0] * k));
  const dy = Math.max(-r, Math.min(r, -f.error_m[1] * k));
  ctx.fillStyle = c.ink;
  ctx.beginPath(); ctx.arc(cx + dx, cy - dy, 4, 0, 2 * Math.PI); ctx.fill();
  ctx.fillStyle = c.muted;
  ctx.font = '11px system-ui';
  ctx.textAlign = 'center';
  ctx.fillText('error (ring 0.5 mm)', cx, cy + r + 14);
  ctx.textAlign = 'start';
}

function frame() {
  if (app.dirty) {
    app.dirty = false;
    drawMechanism();
    if (!app.paused && app.plots.error) redrawPlots();
  }
  requestAnimationFrame(frame);
}

// ---- Motion ----------------------------------------------------------------------------------

const motion = (action) => api('POST', `/api/motion/${action}`);

async function waitForMode(mode, ms) {
  const until = Date.now() + ms;
  while (Date.now() < until) {
    const s = await api('GET', '/api/state');
    if (s.mode === mode) return;
    await new Promise((r) => setTimeout(r, 30));
  }
}

$('enable').addEventListener('click', () => command(() => motion('enable'), 'motion-error').catch(() => {}));
$('disable').addEventListener('click', () => command(() => motion('disable'), 'motion-error').catch(() => {}));
$('reset').addEventListener('click', () => command(() => motion('reset'), 'motion-error').then(() => loadAlarms()).catch(() => {}));
// Start does what it says in one press: the trajectory selected is loaded first when it is not
// the one loaded (validated before anything else happens: a path the server refuses never
// enables the robot), then a disabled robot is enabled, then it starts. The server runs only the
// motion it validated at load time; if the robot has moved since (a jog, a stop), Start is
// refused with start_away, and the loaded trajectory is planned again from here (its new
// approach validated and previewed) and started.
$('start').addEventListener('click', () => command(async () => {
  const selected = formTrajectory();
  if (!selected) throw new Error('fix the trajectory fields marked first');
  if (!app.loadedBody || JSON.stringify(selected) !== JSON.stringify(app.loadedBody)) {
    showError('trajectory-error', null);
    try {
      const p = await api('POST', '/api/trajectory', selected);
      app.loadedBody = selected;
      showPreview(p, ' — loaded by Start');
    } catch (e) {
      showFieldError($('trajectory-fields'), 'trajectory-error', e);
      throw new ApiError(e.status, e.code, `not started: the trajectory was refused (${e.message})`, e.field);
    }
  }
  const mode = app.latest ? app.latest.mode : (await api('GET', '/api/state')).mode;
  if (mode === 'disabled') { await motion('enable'); await waitForMode('enabled', 1500); }
  app.trail = [];
  try {
    return await motion('start');
  } catch (e) {
    if (e.code !== 'start_away' || !app.loadedBody) throw e;
    const p = await api('POST', '/api/trajectory', app.loadedBody);
    showPreview(p, ' — planned again from here');
    return motion('start');
  }
}, 'motion-error').catch(() => {}));
$('stop').addEventListener('click', () => motion('stop').catch((e) => showError('motion-error', e)));
const estop = () => {
  if (!app.token) {
    $('estop-note').classList.add('urgent');
    $('token').focus();
    return Promise.resolve();
  }
  return motion('estop').catch((e) => showError('motion-error', e));
};
$('estop').addEventListener('click', estop);

// The jog speed from its field: empty or not a number is refused next to the field; above the
// server's limit it is clamped, and the field says so. Null when refused.
function jogSpeed() {
  const input = $('jog-speed');
  const limit = app.robot ? app.robot.jog_max_speed_m_s : 0.25;
  const raw = input.value.trim();
  const value = Number(raw);
  if (raw === '' || !Number.isFinite(value) || value <= 0) {
    setFieldError(input, 'enter a speed above 0 m/s');
    return null;
  }
  if (value > limit) {
    setFieldError(input, null);
    $('jog-speed-error').textContent = `clamped to ${limit} m/s (the server's jog limit)`;
    return limit;
  }
  setFieldError(input, null);
  return value;
}

// Jog: heartbeats every 100 ms while held; release, leaving the button or losing focus stops.
// The same heartbeats serve the buttons, the arrow keys and the gamepad's stick.
let jogTimer = null;
let jogButton = null;
let jogVelocity = [0, 0];
function jogStart(dir, button, scale = 1) {
  if (!isOperator() || jogTimer) return;
  const speed = jogSpeed();
  if (speed === null) return;
  jogVelocity = [dir[0] * speed * scale, dir[1] * speed * scale];
  app.jogStartedMs = Date.now();
  const beat = () => command(() => api('POST', '/api/jog', { velocity: jogVelocity }), 'motion-error').catch(() => jogStop());
  beat();
  jogTimer = setInterval(beat, 100);
  jogButton = button;
  if (button) button.classList.add('held');
}
function jogStop() {
  if (!jogTimer) return;
  clearInterval(jogTimer);
  jogTimer = null;
  if (jogButton) jogButton.classList.remove('held');
  jogButton = null;
  jogVelocity = [0, 0];
  api('POST', '/api/jog', { velocity: [0, 0] }).catch(() => {});
}
for (const b of document.querySelectorAll('[data-jog]')) {
  const dir = b.dataset.jog.split(',').map(Number);
  b.addEventListener('pointerdown', (e) => { e.preventDefault(); jogStart(dir, b); });
  b.addEventListener('pointerup', jogStop);
  b.addEventListener('pointerleave', jogStop);
  // Space or Enter held on a jog button jogs until released (not a click each).
  b.addEventListener('keydown', (e) => {
    if (e.key !== ' ' && e.key !== 'Enter') return;
    e.preventDefault();
    if (!e.repeat) jogStart(dir, b);
  });
  b.addEventListener('keyup', (e) => { if (e.key === ' ' || e.key === 'Enter') { e.preventDefault(); jogStop(); } });
  b.addEventListener('blur', jogStop);
}
// Arrow keys jog only while the mechanism view or the jog pad has focus, so scrolling the page
// with them never moves the robot. Escape e-stops from anywhere.
const keyDirs = { ArrowUp: [0, 1], ArrowDown: [0, -1], ArrowLeft: [-1, 0], ArrowRight: [1, 0] };
const jogFocus = () => document.activeElement === $('mechanism') || !!document.activeElement.closest('.jog-pad');
window.addEventListener('keydown', (e) => {
  if (e.key === 'Escape') { e.preventDefault(); estop(); return; }
  if (keyDirs[e.key] && jogFocus()) { e.preventDefault(); if (!e.repeat) jogStart(keyDirs[e.key], null); }
});
window.addEventListener('keyup', (e) => { if (keyDirs[e.key]) jogStop(); });
window.addEventListener('blur', jogStop);
document.addEventListener('visibilitychange', () => { if (document.hidden) jogStop(); });
$('mechanism').addEventListener('blur', jogStop);

// Jogging into the workspace edge: the loop stops the jog inside the region where the
// singularity margins hold; the page says why the arm no longer moves.
function distanceToOutline(p) {
  const o = app.robot ? app.robot.workspace_outline_m : [];
  let d = Infinity;
  for (let i = 0; i < o.length; i++) {
    const a = o[i]; const b = o[(i + 1) % o.length];
    d = Math.min(d, segmentDistance(p[0], p[1], [a[0], a[1], b[0], b[1]]));
  }
  return d;
}
function jogEdgeCheck(f) {
  const note = $('jog-note');
  // Pushing for a while, standing still for a quarter second, within a few centimetres of the
  // outline (the jog brakes to a stop inside it; the outline is sampled).
  const pushing = jogTimer && Math.hypot(...jogVelocity) > 0 && Date.now() - app.jogStartedMs > 300;
  const moving = Math.hypot(...f.velocity_m_s) >= 0.002;
  if (moving || !pushing) app.jogStillSince = Date.now();
  const still = Date.now() - (app.jogStillSince || Date.now()) > 250;
  const near = distanceToOutline(f.position_m) < 0.03;
  if (pushing && still && near && f.mode === 'jogging') {
    note.hidden = false;
    note.textContent = 'At the workspace edge: the jog stops here (beyond it the singularity margins do not hold). Jog back inside.';
  } else if (!jogTimer) {
    note.hidden = true;
  }
}

// Gamepad teleop (the browser Gamepad API, standard mapping): the left stick jogs only while
// the dead-man button (LB, button 4) is held — the same heartbeats and limits as the arrow
// keys. Releasing LB, centring the stick or losing the pad stops.
const DEAD_MAN_BUTTON = 4;
const STICK_DEADZONE = 0.15;
let gamepadJog = false;
function pollGamepad() {
  const pads = navigator.getGamepads ? [...navigator.getGamepads()].filter(Boolean) : [];
  const pad = pads[0];
  const status = $('gamepad-status');
  if (!pad) {
    if (status.textContent !== 'No gamepad.') status.textContent = 'No gamepad.';
    if (gamepadJog) { gamepadJog = false; jogStop(); }
    return;
  }
  const held = !!(pad.buttons[DEAD_MAN_BUTTON] && pad.buttons[DEAD_MAN_BUTTON].pressed);
  const [ax, ay] = [pad.axes[0] || 0, pad.axes[1] || 0];
  const mag = Math.hypot(ax, ay);
  const text = `Gamepad: ${pad.id.slice(0, 40)} — ${held ? 'dead-man held' : 'hold LB to jog'}`;
  if (status.textContent !== text) status.textContent = text;
  if (held && mag > STICK_DEADZONE && isOperator()) {
    // Stick up is −y on the pad and +y for the robot; its deflection scales the jog speed.
    const dir = [ax / mag, -ay / mag];
    const scale = Math.min(1, (mag - STICK_DEADZONE) / (1 - STICK_DEADZONE));
    if (!gamepadJog) { gamepadJog = true; jogStart(dir, null, scale); }
    else if (jogTimer) { const speed = jogSpeed() || 0; jogVelocity = [dir[0] * speed * scale, dir[1] * speed * scale]; }
  } else if (gamepadJog) {
    gamepadJog = false;
    jogStop();
  }
}
window.addEventListener('gamepaddisconnected', () => { if (gamepadJog) { gamepadJog = false; jogStop(); } });
setInterval(pollGamepad, 50);

// ---- Trajectory ------------------------------------------------------------------------------

const TRAJECTORY_FIELDS = {
  'paper-circle': [],
  'paper-line': [],
  line: [
    ['from', 'from x [m]', 0.25, 0], ['from', 'from y [m]', 0.22, 1], ['to', 'to x [m]', 0.33, 0], ['to', 'to y [m]', 0.28, 1],
    ['vmax', 'vmax [m/s]', 0.3], ['amax', 'amax [m/s²]', 5], ['jmax', 'jmax [m/s³]', 200],
  ],
  circle: [
    ['center', 'centre x [m]', 0.29, 0], ['center', 'centre y [m]', 0.25, 1], ['start', 'start x [m]', 0.29, 0],
    ['start', 'start y [m]', 0.30, 1], ['speed', 'speed [m/s]', 0.3], ['turns', 'turns', 1],
  ],
  waypoints: [['vmax', 'vmax [m/s]', 0.3], ['amax', 'amax [m/s²]', 5], ['jmax', 'jmax [m/s³]', 200]],
};

function renderTrajectoryFields() {
  const kind = $('trajectory').value;
  const box = $('trajectory-fields');
  box.innerHTML = '';
  TRAJECTORY_FIELDS[kind].forEach(([field, label, value, index], i) => {
    const id = `traj-${field}-${index ?? 'v'}`;
    box.insertAdjacentHTML('beforeend',
      `<div class="field" data-field="${field}"><label for="${id}">${label}</label>` +
      `<input id="${id}" type="number" step="any" value="${value}" data-name="${field}" data-index="${index ?? ''}" aria-describedby="${id}-error"><p class="error" id="${id}-error"></p></div>`);
    void i;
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

// A number from a field, or null with the field marked: an empty or non-numeric field is never
// sent (it was read as 0 before).
function fieldNumber(input) {
  const raw = input.value.trim();
  const value = Number(raw);
  if (raw === '' || !Number.isFinite(value)) {
    setFieldError(input, raw === '' ? 'enter a number' : `"${raw}" is not a number`);
    return null;
  }
  return value;
}

// Mark `input` invalid with `message` next to it (linked by aria-describedby), or clear it.
function setFieldError(input, message) {
  const field = input.closest('.field');
  const p = field && field.querySelector('.error');
  if (field) field.classList.toggle('invalid', !!message);
  if (p) p.textContent = message || '';
  if (message) input.setAttribute('aria-invalid', 'true');
  else input.removeAttribute('aria-invalid');
}

// The trajectory the form describes, or null (each bad field marked).
function formTrajectory() {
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

function clearFieldErrors(box) {
  for (const f of box.querySelectorAll('.field')) {
    f.classList.remove('invalid');
    const p = f.querySelector('.error');
    if (p) p.textContent = '';
    for (const i of f.querySelectorAll('[aria-invalid]')) i.removeAttribute('aria-invalid');
  }
}

// Show the server's error next to its field (`points[2]` → points, `gains.a1` → a1).
function showFieldError(box, generalId, e) {
  clearFieldErrors(box);
  const name = (e.field || '').replace(/^gains\./, '').replace(/\[.*$/, '');
  const field = name && box.querySelector(`.field[data-field="${name}"]`);
  if (field) {
    field.classList.add('invalid');
    field.querySelector('.error').textContent = e.message;
    const input = field.querySelector('input, textarea, select');
    if (input) input.setAttribute('aria-invalid', 'true');
    showError(generalId, null);
  } else {
    showError(generalId, e);
  }
}

function describePreview(p) {
  const torque = p.peak_torque_nm.map((t) => t.toFixed(1)).join(' / ');
  return `duration ${p.duration_s.toFixed(2)} s${p.approach_s > 0 ? ` (approach ${p.approach_s.toFixed(2)} s)` : ''}, ` +
    `peak speed ${p.peak_speed_m_s.toFixed(2)} m/s, peak torque ${torque} N·m (limit ${p.torque_limit_nm})` +
    (p.version ? ` — loaded as v${p.version}` : ' — preview');
}

function showPreview(p, note) {
  app.path = p.points_m;
  $('trajectory-info').textContent = describePreview(p) + note;
  app.dirty = true;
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
    if (!dryRun) app.loadedBody = body;
    showPreview(p, '');
  } catch (e) {
    showFieldError(box, 'trajectory-error', e);
  }
}

$('trajectory').addEventListener('change', () => { renderTrajectoryFields(); clearFieldErrors($('trajectory-fields')); showError('trajectory-error', null); });
$('preview').addEventListener('click', () => sendTrajectory(true));
$('load').addEventListener('click', () => sendTrajectory(false));

// ---- Controller ------------------------------------------------------------------------------

const GAIN_LABELS = { klp: 'Klp', kld: 'Kld' };
const GAIN_ORDER = ['kp', 'kd', 'klp', 'kld', 'd1', 'd2', 'a1', 'a2'];

async function loadController() {
  if (!app.role) return;
  app.controller = await api('GET', '/api/controller');
  $('gains-version-2').textContent = app.controller.version;
  if (!$('controller').dataset.touched) $('controller').value = app.controller.kind;
  renderGainFields();
}

function renderGainFields(useDefaults = false) {
  const c = app.controller;
  if (!c) return;
  const kind = $('controller').value;
  const info = c.kinds.find((k) => k.kind === kind);
  const source = (!useDefaults && c.kind === kind) ? c.gains : info.default.gains;
  const box = $('gain-fields');
  box.innerHTML = '';
  const entries = Object.entries(source).sort(([a], [b]) => GAIN_ORDER.indexOf(a) - GAIN_ORDER.indexOf(b));
  for (const [name, value] of entries) {
    const v = Array.isArray(value) ? value[0] : value;
    const b = info.bounds[name];
    const id = `gain-${name}`;
    const perAxis = Array.isArray(value) && value.some((x) => x !== value[0]) ? ' (axes differ: sets all)' : '';
    box.insertAdjacentHTML('beforeend',
      `<div class="field" data-field="${name}"><label for="${id}">${GAIN_LABELS[name] || name}</label>` +
      `<input id="${id}" type="number" step="any" value="${v}" data-gain="${name}" ${b ? `min="${b.min}" max="${b.max}"` : ''} aria-describedby="${id}-range ${id}-error">` +
      `<span class="range" id="${id}-range">${b ? `${b.min} – ${b.max}` : ''}${perAxis}</span><p class="error" id="${id}-error"></p></div>`);
  }
  applyRole();
}

$('controller').addEventListener('change', () => {
  $('controller').dataset.touched = '1';
  renderGainFields();
  clearFieldErrors($('gain-fields'));
  showError('controller-error', null);
});
$('defaults').addEventListener('click', () => renderGainFields(true));
$('apply').addEventListener('click', async () => {
  const box = $('gain-fields');
  clearFieldErrors(box);
  showError('controller-error', null);
  const gains = {};
  let ok = true;
  for (const input of box.querySelectorAll('input[data-gain]')) {
    const value = fieldNumber(input);
    if (value === null) ok = false;
    gains[input.dataset.gain] = value;
  }
  if (!ok) return;
  // A change of more than 2× against the gains in effect (same law) asks first.
  const c = app.controller;
  const kind = $('controller').value;
  if (c && c.kind === kind) {
    const big = [];
    for (const [name, v] of Object.entries(gains)) {
      const old = Array.isArray(c.gains[name]) ? c.gains[name][0] : c.gains[name];
      if (old > 0 && v > 0 && (v / old > 2 || old / v > 2)) big.push(`${GAIN_LABELS[name] || name} ${old} → ${v}`);
    }
    if (big.length && !(await confirmDialog('Large gain change',
      `${big.join(', ')}: more than twice (or under half) the gains in effect. Apply them to the running loop?`, 'Apply these gains'))) {
      showError('controller-error', new Error('not applied: the change was not confirmed'));
      return;
    }
  }
  try {
    const r = await command(() => api('PUT', '/api/controller', { kind: $('controller').value, gains }), 'controller-error');
    $('gains-version-2').textContent = r.version;
    delete $('controller').dataset.touched;
    await loadController();
  } catch (e) {
    showFieldError(box, 'controller-error', e);
  }
});

// ---- Alarms ----------------------------------------------------------------------------------

async function loadAlarms() {
  if (!app.role) return;
  const { alarms, raised, active } = await api('GET', '/api/alarms');
  const body = $('alarms');
  body.innerHTML = '';
  const time = (ms) => new Date(ms).toLocaleTimeString();
  for (const a of alarms.slice(-50).reverse()) {
    const tr = document.createElement('tr');
    tr.className = a.cleared_by ? '' : 'active';
    for (const text of [a.id, time(a.raised_unix_ms), a.kind, a.detail, a.reaction, a.remedy,
      a.cleared_by ? `${time(a.cleared_unix_ms)} by ${a.cleared_by}` : 'not cleared']) {
      const td = document.createElement('td');
      td.textContent = text;
      tr.appendChild(td);
    }
    body.appendChild(tr);
  }
  $('alarms-summary').textContent = raised === 0 ? 'none since start' : `${active} active of ${raised}`;
}

// ---- Runs ------------------------------------------------------------------------------------

async function loadRuns() {
  if (!app.role) return;
  const { runs } = await api('GET', '/api/runs');
  const body = $('runs');
  body.innerHTML = '';
  const um = (m) => (m * 1e6).toFixed(0);
  const cell = (text, className) => { const td = document.createElement('td'); td.textContent = text; if (className) td.className = className; return td; };
  for (const r of runs.slice(0, 30)) {
    const s = r.summary;
    const tr = document.createElement('tr');
    const check = document.createElement('td');
    check.innerHTML = `<input type="checkbox" data-run="${r.id}" aria-label="compare ${r.id}">`;
    const started = new Date(r.started_unix_ms);
    const duration = r.ended_unix_ms ? `${((r.ended_unix_ms - r.started_unix_ms) / 1000).toFixed(1)} s` : 'recording';
    // The end: complete, stopped, e-stop or a fault with its kind; anything but a clean end
    // (and a recording that is not whole) flagged.
    const reason = r.end_reason || (r.status === 'recording' ? 'running' : r.status);
    const bad = /fault|estop|e-stop/.test(reason) || (r.status !== 'complete' && r.status !== 'recording');
    const ended = `${bad ? '⚠ ' : ''}${reason}${r.status !== 'complete' && r.status !== 'recording' ? ` (${r.status}${r.failure ? `: ${r.failure}` : ''})` : ''}`;
    const downloads = document.createElement('td');
    downloads.innerHTML = `<button type="button" class="link" data-csv="${r.id}" aria-label="CSV of ${r.id}">CSV</button>` +
      `<button type="button" class="link" data-rrd="${r.id}" aria-label="rerun recording of ${r.id}" title="rerun recording: open with rerun FILE.rrd">rrd</button>` +
      `<button type="button" class="link" data-mcap="${r.id}" aria-label="MCAP recording of ${r.id}" title="MCAP recording: open in Foxglove">mcap</button>`;
    tr.append(check, cell(r.id), cell(`${started.toLocaleDateString()} ${started.toLocaleTimeString()}`), cell(duration),
      cell(ended, bad ? 'flag' : ''), cell([...new Set(r.controllers)].join('→')), cell(r.trajectories.join(', ')),
      cell(s ? `${um(s.rms_error_m[0])}/${um(s.rms_error_m[1])}` : '—'), cell(s ? um(Math.max(...s.max_error_m)) : '—'),
      cell(s ? Math.max(...s.peak_torque_nm).toFixed(1) : '—'), downloads);
    body.appendChild(tr);
  }
  for (const a of body.querySelectorAll('[data-csv]')) a.addEventListener('click', () => downloadCsv(a.dataset.csv));
  for (const a of body.querySelectorAll('[data-rrd]')) a.addEventListener('click', () => downloadRecording(a.dataset.rrd, 'rrd'));
  for (const a of body.querySelectorAll('[data-mcap]')) a.addEventListener('click', () => downloadRecording(a.dataset.mcap, 'mcap'));
  for (const c of body.querySelectorAll('[data-run]')) c.addEventListener('change', updateCompare);
  updateCompare();
}

function checkedRuns() {
  return [...document.querySelectorAll('[data-run]:checked')].map((c) => c.dataset.run);
}
function updateCompare() { $('compare').disabled = checkedRuns().length !== 2; }

async function fetchCsv(id) {
  const r = await fetch(`/api/runs/${id}/samples.csv`, { headers: { Authorization: `Bearer ${app.token}` } });
  if (!r.ok) throw new Error(`run ${id}: ${r.status}`);
  return r.text();
}

async function downloadCsv(id) {
  const text = await fetchCsv(id);
  const url = URL.createObjectURL(new Blob([text], { type: 'text/csv' }));
  const a = Object.assign(document.createElement('a'), { href: url, download: `${id}.csv` });
  a.click();
  setTimeout(() => URL.revokeObjectURL(url), 1000);
}

// A run's recording: `rrd` (rerun) or `mcap` (Foxglove, the mcap libraries).
async function downloadRecording(id, ext) {
  const r = await fetch(`/api/runs/${id}/recording.${ext}`, { headers: { Authorization: `Bearer ${app.token}` } });
  if (!r.ok) return;
  const url = URL.createObjectURL(await r.blob());
  const a = Object.assign(document.createElement('a'), { href: url, download: `${id}.${ext}` });
  a.click();
  setTimeout(() => URL.revokeObjectURL(url), 1000);
}

function parseRun(text) {
  const lines = text.trim().split('\n');
  const header = lines[0].split(',');
  const col = (n) => header.indexOf(n);
  const [it, im, iex, iey] = [col('t'), col('mode'), col('ex'), col('ey')];
  const rows = lines.slice(1).map((l) => l.split(',')).filter((r) => r[im] === 'running');
  const t0 = rows.length ? Number(rows[0][it]) : 0;
  return {
    t: rows.map((r) => Number(r[it]) - t0),
    ex: rows.map((r) => Number(r[iex]) * 1e6),
    ey: rows.map((r) => Number(r[iey]) * 1e6),
  };
}

$('compare').addEventListener('click', async () => {
  const ids = checkedRuns();
  const [a, b] = await Promise.all(ids.map(fetchCsv)).then((t) => t.map(parseRun));
  const { runs } = await api('GET', '/api/runs');
  const meta = ids.map((id) => runs.find((r) => r.id === id));
  // Each run on its own time from its start; uPlot.join aligns them (gaps where one has ended).
  const round = (t) => t.map((x) => Math.round(x * 1e6) / 1e6);
  const data = uPlot.join([[round(a.t), a.ex, a.ey], [round(b.t), b.ex, b.ey]]);
  const label = (m) => `${m.id.slice(-9)} ${[...new Set(m.controllers)].join('→')}`;
  $('compare-plot').innerHTML = '';
  $('compare-dialog').showModal();
  new uPlot({
    title: 'Tracking error while running, from each run\'s start', width: $('compare-plot').clientWidth || 900, height: 300,
    scales: { x: { time: false } },
    axes: [{ label: 'time since start [s]' }, { label: 'error [µm]', size: 60 }],
    series: [{ label: 't' },
      { label: `ex ${label(meta[0])}`, stroke: '#1f5fbf' }, { label: `ey ${label(meta[0])}`, stroke: '#7aa7e6' },
      { label: `ex ${label(meta[1])}`, stroke: '#c62828' }, { label: `ey ${label(meta[1])}`, stroke: '#f08c8c' }],
  }, data, $('compare-plot'));
  const um = (m) => (m * 1e6).toFixed(1);
  $('compare-table').innerHTML = '<tr><th><span class="visually-hidden">row</span></th><th>run</th><th>RMS x µm</th><th>RMS y µm</th><th>max x µm</th><th>max y µm</th><th>peak τ N·m</th></tr>' +
    meta.map((m) => `<tr><td></td><td>${label(m)}</td><td>${um(m.summary.rms_error_m[0])}</td><td>${um(m.summary.rms_error_m[1])}</td>` +
      `<td>${um(m.summary.max_error_m[0])}</td><td>${um(m.summary.max_error_m[1])}</td><td>${Math.max(...m.summary.peak_torque_nm).toFixed(2)}</td></tr>`).join('');
});
$('compare-close').addEventListener('click', () => $('compare-dialog').close());
$('runs-refresh').addEventListener('click', () => loadRuns().catch(() => {}));

// ---- Snapshot --------------------------------------------------------------------------------

$('snapshot').addEventListener('click', async () => {
  const canvas = $('mechanism');
  const side = Math.min(4096, Math.max(400, Math.round(canvas.clientWidth * (window.devicePixelRatio || 1))));
  try {
    const r = await fetch(`/api/snapshot.png?width=${side}&height=${side}`, { headers: { Authorization: `Bearer ${app.token}` } });
    if (!r.ok) {
      const e = await r.json().catch(() => ({}));
      throw new Error((e.error && e.error.message) || `snapshot: ${r.status}`);
    }
    const url = URL.createObjectURL(await r.blob());
    const stamp = new Date().toISOString().replace(/[:.]/g, '-');
    Object.assign(document.createElement('a'), { href: url, download: `trident-${stamp}.png` }).click();
    setTimeout(() => URL.revokeObjectURL(url), 1000);
  } catch (e) {
    showError('session-error', e);
  }
});

// ---- Start -----------------------------------------------------------------------------------

renderTrajectoryFields();
initPlots();
applyRole();
requestAnimationFrame(frame);
app.dirty = true;
if (app.token) login(app.token);
