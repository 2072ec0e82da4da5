// The mechanism view: the robot drawn to scale on a canvas (grid, workspace, desired path, the
// panels' overlays, actual trail, the chains, the reference, an inset magnifying the error) once
// per animation frame with something new, and the Snapshot button (the server's PNG of the
// robot now).

import { api, apiBlob } from './api.js';
import { $, css, showError } from './dom.js';
import { redrawPlots } from './plots.js';
import { state } from './state.js';

// GET /api/robot: the geometry drawn.
export async function loadRobot() {
  state.robot = await api('GET', '/api/robot');
  state.dirty = true;
}

// Drawings that panels put over the desired path (the Program panel's torque-coloured preview):
// name → draw(ctx, P), where P maps a point [m] to the canvas [px].
const overlays = new Map();

// Add (or replace) the overlay `name`; `draw` null removes it. The view redraws.
export function setOverlay(name, draw) {
  if (draw) overlays.set(name, draw);
  else overlays.delete(name);
  state.dirty = true;
}

function viewTransform(W, H) {
  const pts = [...state.robot.workspace_outline_m, ...state.robot.chains.map((c) => c.base_m)];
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
  if (!state.robot) {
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
  state.robot.workspace_outline_m.forEach((p, i) => { const [x, y] = P(p); if (i) ctx.lineTo(x, y); else ctx.moveTo(x, y); });
  ctx.closePath();
  ctx.fillStyle = c.wsFill;
  ctx.fill();
  ctx.strokeStyle = c.wsLine;
  ctx.setLineDash([]);
  ctx.lineWidth = 1;
  ctx.stroke();
  // Desired path.
  if (state.path.length > 1) {
    ctx.beginPath();
    state.path.forEach((p, i) => { const [x, y] = P(p); if (i) ctx.lineTo(x, y); else ctx.moveTo(x, y); });
    ctx.strokeStyle = c.path;
    ctx.setLineDash([6, 4]);
    ctx.lineWidth = 1.5;
    ctx.stroke();
    ctx.setLineDash([]);
  }
  for (const draw of overlays.values()) draw(ctx, P);
  // Actual trail.
  if (state.trail.length > 1) {
    ctx.beginPath();
    state.trail.forEach((p, i) => { const [x, y] = P(p); if (i) ctx.lineTo(x, y); else ctx.moveTo(x, y); });
    ctx.strokeStyle = c.trail;
    ctx.lineWidth = 2;
    ctx.stroke();
  }
  const f = state.latest;
  // Everything the error inset must not cover, in canvas pixels: bases, and each chain's
  // active and passive link as segments.
  const keepClear = [];
  // Chains: base A (square), active link A→B, passive link B→O.
  state.robot.chains.forEach((chain, i) => {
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
export function segmentDistance(px, py, [x1, y1, x2, y2]) {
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
  if (state.dirty) {
    state.dirty = false;
    drawMechanism();
    if (!state.paused && state.plots.error) redrawPlots();
  }
  requestAnimationFrame(frame);
}

// The drawing loop (one draw per animation frame with something new) and the Snapshot button.
export function setupView() {
  requestAnimationFrame(frame);
  state.dirty = true;
  $('snapshot').addEventListener('click', snapshot);
}

// The server's PNG of the robot now (with this run's trail), at the canvas's size on screen.
async function snapshot() {
  const canvas = $('mechanism');
  const side = Math.min(4096, Math.max(400, Math.round(canvas.clientWidth * (window.devicePixelRatio || 1))));
  try {
    const url = URL.createObjectURL(await apiBlob(`/api/snapshot.png?width=${side}&height=${side}`));
    const stamp = new Date().toISOString().replace(/[:.]/g, '-');
    Object.assign(document.createElement('a'), { href: url, download: `trident-${stamp}.png` }).click();
    setTimeout(() => URL.revokeObjectURL(url), 1000);
  } catch (e) {
    showError('session-error', e);
  }
}
