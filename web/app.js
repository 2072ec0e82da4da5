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

// The lease: taken on demand, renewed while held.
async function ensureLease() {
  if (!isOperator()) throw new ApiError(403, 'forbidden', 'needs the operator token');
  if (app.lease) return;
  const r = await api('POST', '/api/lease', { holder: 'dashboard' });
  app.lease = r.lease_id;
  sessionStorage.setItem('trident-lease', app.lease);
}

setInterval(async () => {
  if (!app.lease || !isOperator()) return;
  try { await api('POST', '/api/lease', { holder: 'dashboard' }); }
  catch (e) { if (e.status === 409) { app.lease = ''; sessionStorage.removeItem('trident-lease'); } }
}, 10000);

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

$('login-form').addEventListener('submit', (ev) => { ev.preventDefault(); login($('token').value.trim()); });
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
    $('lease-holder').textContent = s.lease ? `${s.lease.holder}${s.lease.holder === 'dashboard' && app.lease ? ' (you)' : ''}` : 'free';
    $('loop-p99').textContent = `${s.loop.period_error_us.p99.toFixed(0)} µs`;
    $('loop-overruns').textContent = s.loop.overruns;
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

function onFrame(f) {
  app.latest = f;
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
  s.t.push(f.t);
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

function makePlot(el, title, yLabel, series, extra = {}) {
  const width = el.clientWidth || 400;
  return new uPlot({
    title, width, height: PLOT_HEIGHT,
    scales: { x: { time: false } },
    axes: [{ label: 'control time [s]', size: 34 }, { label: yLabel, size: 64, values: tidy }],
    series: [{ label: 't [s]' }, ...series],
    legend: { live: false },
    cursor: { drag: { x: false, y: false } },
    ...extra,
  }, null, el);
}

function initPlots() {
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
  new ResizeObserver(() => {
    for (const [k, p] of Object.entries(app.plots)) {
      const el = { error: 'plot-error', torque: 'plot-torque', v: 'plot-v', period: 'plot-period' }[k];
      p.setSize({ width: $(el).clientWidth, height: PLOT_HEIGHT });
    }
  }).observe(document.querySelector('.plots'));
}

function redrawPlots() {
  const s = app.series;
  app.plots.error.setData([s.t, s.ex, s.exmin, s.exmax, s.ey, s.eymin, s.eymax]);
  app.plots.torque.setData([s.t, s.t1, s.t2, s.t3]);
  app.plots.v.setData([s.t, s.v]);
  app.plots.period.setData([s.t, s.pe]);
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
  if (!app.robot) {
    ctx.fillStyle = '#65707c';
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
    ctx.strokeStyle = g % 5 === 0 ? '#e3e7ec' : '#f3f5f7';
    ctx.beginPath(); ctx.moveTo(T.x(g / 100), 0); ctx.lineTo(T.x(g / 100), H); ctx.stroke();
  }
  for (let g = Math.ceil(wy0 * 100); g <= wy1 * 100; g++) {
    ctx.strokeStyle = g % 5 === 0 ? '#e3e7ec' : '#f3f5f7';
    ctx.beginPath(); ctx.moveTo(0, T.y(g / 100)); ctx.lineTo(W, T.y(g / 100)); ctx.stroke();
  }
  // Workspace (where the singularity margins hold).
  ctx.beginPath();
  app.robot.workspace_outline_m.forEach((p, i) => { const [x, y] = P(p); if (i) ctx.lineTo(x, y); else ctx.moveTo(x, y); });
  ctx.closePath();
  ctx.fillStyle = 'rgba(31, 95, 191, 0.06)';
  ctx.fill();
  ctx.strokeStyle = 'rgba(31, 95, 191, 0.45)';
  ctx.setLineDash([]);
  ctx.lineWidth = 1;
  ctx.stroke();
  // Desired path.
  if (app.path.length > 1) {
    ctx.beginPath();
    app.path.forEach((p, i) => { const [x, y] = P(p); if (i) ctx.lineTo(x, y); else ctx.moveTo(x, y); });
    ctx.strokeStyle = '#5d6b7a';
    ctx.setLineDash([6, 4]);
    ctx.lineWidth = 1.5;
    ctx.stroke();
    ctx.setLineDash([]);
  }
  // Actual trail.
  if (app.trail.length > 1) {
    ctx.beginPath();
    app.trail.forEach((p, i) => { const [x, y] = P(p); if (i) ctx.lineTo(x, y); else ctx.moveTo(x, y); });
    ctx.strokeStyle = '#e07b00';
    ctx.lineWidth = 2;
    ctx.stroke();
  }
  const f = app.latest;
  // Chains: base A (square), active link A→B, passive link B→O.
  app.robot.chains.forEach((c, i) => {
    const [ax, ay] = P(c.base_m);
    ctx.fillStyle = '#1d232b';
    ctx.fillRect(ax - 9, ay - 9, 18, 18);
    ctx.fillStyle = '#fff';
    ctx.font = 'bold 11px system-ui';
    ctx.fillText(String(i + 1), ax - 3, ay + 4);
    if (!f) return;
    const q = f.joint_angles_rad[i];
    const B = [c.base_m[0] + c.active_link_m * Math.cos(q), c.base_m[1] + c.active_link_m * Math.sin(q)];
    const [bx, by] = P(B);
    const [ox, oy] = P(f.position_m);
    ctx.lineCap = 'round';
    ctx.strokeStyle = '#2b3a4e';
    ctx.lineWidth = 9;
    ctx.beginPath(); ctx.moveTo(ax, ay); ctx.lineTo(bx, by); ctx.stroke();
    ctx.strokeStyle = '#7d93ad';
    ctx.lineWidth = 6;
    ctx.beginPath(); ctx.moveTo(bx, by); ctx.lineTo(ox, oy); ctx.stroke();
    ctx.fillStyle = '#fff';
    ctx.strokeStyle = '#2b3a4e';
    ctx.lineWidth = 2;
    ctx.beginPath(); ctx.arc(bx, by, 5, 0, 2 * Math.PI); ctx.fill(); ctx.stroke();
  });
  if (f) {
    const [ox, oy] = P(f.position_m);
    ctx.fillStyle = '#1d232b';
    ctx.beginPath(); ctx.arc(ox, oy, 6, 0, 2 * Math.PI); ctx.fill();
    const [rx, ry] = P(f.reference_m);
    ctx.strokeStyle = '#c62828';
    ctx.lineWidth = 2;
    ctx.beginPath(); ctx.moveTo(rx - 10, ry); ctx.lineTo(rx + 10, ry); ctx.moveTo(rx, ry - 10); ctx.lineTo(rx, ry + 10); ctx.stroke();
    drawErrorInset(ctx, W, f);
    const e = Math.hypot(f.error_m[0], f.error_m[1]) * 1e6;
    $('view-readout').textContent =
      `x ${(f.position_m[0] * 1000).toFixed(2)} mm  y ${(f.position_m[1] * 1000).toFixed(2)} mm  |e| ${e.toFixed(1)} µm`;
  }
  // Scale bar: 5 cm.
  const bar = 0.05 * T.scale;
  ctx.strokeStyle = '#1d232b';
  ctx.lineWidth = 3;
  ctx.beginPath(); ctx.moveTo(20, H - 20); ctx.lineTo(20 + bar, H - 20); ctx.stroke();
  ctx.fillStyle = '#1d232b';
  ctx.font = '12px system-ui';
  ctx.fillText('5 cm', 20, H - 28);
  ctx.fillStyle = '#65707c';
  ctx.fillText('x →, y ↑ (m, base frame)', 20 + bar + 12, H - 16);
}

// Errors are sub-millimetre: an inset magnifies them around the reference (ring = 0.5 mm).
function drawErrorInset(ctx, W, f) {
  const r = 58;
  const cx = W - r - 16;
  const cy = r + 16;
  ctx.fillStyle = 'rgba(255,255,255,0.94)';
  ctx.strokeStyle = '#c5ccd4';
  ctx.lineWidth = 1;
  ctx.beginPath(); ctx.arc(cx, cy, r, 0, 2 * Math.PI); ctx.fill(); ctx.stroke();
  ctx.strokeStyle = '#e3e7ec';
  ctx.beginPath(); ctx.arc(cx, cy, r / 2, 0, 2 * Math.PI); ctx.stroke();
  ctx.strokeStyle = '#c62828';
  ctx.beginPath(); ctx.moveTo(cx - 8, cy); ctx.lineTo(cx + 8, cy); ctx.moveTo(cx, cy - 8); ctx.lineTo(cx, cy + 8); ctx.stroke();
  const k = r / 0.0005;
  const dx = Math.max(-r, Math.min(r, -f.error_m[0] * k));
  const dy = Math.max(-r, Math.min(r, -f.error_m[1] * k));
  ctx.fillStyle = '#1d232b';
  ctx.beginPath(); ctx.arc(cx + dx, cy - dy, 4, 0, 2 * Math.PI); ctx.fill();
  ctx.fillStyle = '#65707c';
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
// Start enables a disabled robot first (the operator asked for motion), then starts. The server
// runs only the motion it validated at load time; if the robot has moved since (a jog, a stop),
// Start is refused with start_away, and the loaded trajectory is planned again from here (its
// new approach validated and previewed) and started.
$('start').addEventListener('click', () => command(async () => {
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

// Jog: heartbeats every 100 ms while held; release, leaving the button or losing focus stops.
let jogTimer = null;
let jogButton = null;
function jogStart(dir, button) {
  if (!isOperator() || jogTimer) return;
  const speed = Math.min(0.25, Math.max(0, Number($('jog-speed').value) || 0.02));
  const velocity = [dir[0] * speed, dir[1] * speed];
  const beat = () => command(() => api('POST', '/api/jog', { velocity }), 'motion-error').catch(() => jogStop());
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
  api('POST', '/api/jog', { velocity: [0, 0] }).catch(() => {});
}
for (const b of document.querySelectorAll('[data-jog]')) {
  const dir = b.dataset.jog.split(',').map(Number);
  b.addEventListener('pointerdown', (e) => { e.preventDefault(); jogStart(dir, b); });
  b.addEventListener('pointerup', jogStop);
  b.addEventListener('pointerleave', jogStop);
}
const keyDirs = { ArrowUp: [0, 1], ArrowDown: [0, -1], ArrowLeft: [-1, 0], ArrowRight: [1, 0] };
window.addEventListener('keydown', (e) => {
  if (e.key === 'Escape') { e.preventDefault(); estop(); return; }
  const inField = ['INPUT', 'SELECT', 'TEXTAREA'].includes(document.activeElement.tagName);
  if (keyDirs[e.key] && !inField && !e.repeat) { e.preventDefault(); jogStart(keyDirs[e.key], null); }
});
window.addEventListener('keyup', (e) => { if (keyDirs[e.key]) jogStop(); });
window.addEventListener('blur', jogStop);
document.addEventListener('visibilitychange', () => { if (document.hidden) jogStop(); });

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
      `<input id="${id}" type="number" step="any" value="${value}" data-name="${field}" data-index="${index ?? ''}"><p class="error"></p></div>`);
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
      '<textarea id="traj-points" rows="4">0.26, 0.22\n0.32, 0.22\n0.32, 0.28\n0.26, 0.28</textarea><p class="error"></p></div>');
  }
  if (kind.startsWith('paper')) {
    box.insertAdjacentHTML('beforeend', `<p class="hint" style="grid-column: 1 / -1">${kind === 'paper-circle'
      ? 'The paper\'s circle: centre (0.29, 0.25) m, radius 60 mm, 0.5 m/s, counter-clockwise.'
      : 'The paper\'s line: (0.22, 0.19) → (0.35, 0.29) m, S-curve 0.5 m/s, 10 m/s², 400 m/s³.'}</p>`);
  }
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
  clearFieldErrors(box);
  showError('trajectory-error', null);
  try {
    const body = trajectoryBody();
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
      `<input id="${id}" type="number" step="any" value="${v}" data-gain="${name}" ${b ? `min="${b.min}" max="${b.max}"` : ''}>` +
      `<span class="range">${b ? `${b.min} – ${b.max}` : ''}${perAxis}</span><p class="error"></p></div>`);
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
  for (const input of box.querySelectorAll('input[data-gain]')) gains[input.dataset.gain] = Number(input.value);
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
    for (const text of [a.id, time(a.raised_unix_ms), a.kind, a.detail, a.reaction,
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
  for (const r of runs.slice(0, 30)) {
    const s = r.summary || { rms_error_m: [0, 0], max_error_m: [0, 0], peak_torque_nm: [0, 0, 0] };
    const tr = document.createElement('tr');
    tr.innerHTML = `<td><input type="checkbox" data-run="${r.id}" aria-label="compare ${r.id}"></td>` +
      `<td title="${r.id}">${r.id.slice(-9)}${r.status === 'complete' ? '' : ' ⚠'}</td>` +
      `<td>${[...new Set(r.controllers)].join('→')}</td><td>${r.trajectories.join(', ')}</td>` +
      `<td>${um(s.rms_error_m[0])}/${um(s.rms_error_m[1])}</td><td>${um(Math.max(...s.max_error_m))}</td>` +
      `<td>${Math.max(...s.peak_torque_nm).toFixed(1)}</td><td><a data-csv="${r.id}">CSV</a> <a data-rrd="${r.id}" title="rerun recording: open with rerun FILE.rrd">rrd</a></td>`;
    body.appendChild(tr);
  }
  for (const a of body.querySelectorAll('[data-csv]')) a.addEventListener('click', () => downloadCsv(a.dataset.csv));
  for (const a of body.querySelectorAll('[data-rrd]')) a.addEventListener('click', () => downloadRrd(a.dataset.rrd));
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

async function downloadRrd(id) {
  const r = await fetch(`/api/runs/${id}/recording.rrd`, { headers: { Authorization: `Bearer ${app.token}` } });
  if (!r.ok) return;
  const url = URL.createObjectURL(await r.blob());
  const a = Object.assign(document.createElement('a'), { href: url, download: `${id}.rrd` });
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
  $('compare-table').innerHTML = '<tr><th></th><th>run</th><th>RMS x µm</th><th>RMS y µm</th><th>max x µm</th><th>max y µm</th><th>peak τ N·m</th></tr>' +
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
