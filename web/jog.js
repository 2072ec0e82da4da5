// Jogging: heartbeats every 100 ms while a jog button, an arrow key (with the mechanism view or
// the jog pad focused) or the gamepad's stick (with its dead-man button held) asks for motion;
// the jog speed field; the note when the jog stops at the workspace edge.

import { api } from './api.js';
import { $ } from './dom.js';
import { setFieldError } from './fields.js';
import { command } from './lease.js';
import { estop } from './motion.js';
import { isOperator, state } from './state.js';
import { segmentDistance } from './view.js';

// The jog speed from its field: empty or not a number is refused next to the field; above the
// server's limit it is clamped, and the field says so. Null when refused.
function jogSpeed() {
  const input = $('jog-speed');
  const limit = state.robot ? state.robot.jog_max_speed_m_s : 0.25;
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

// This module's own: the heartbeat timer (null: not jogging), the button held, the velocity
// sent [m/s], and whether the gamepad started the jog.
const jog = { timer: null, button: null, velocity: [0, 0], fromGamepad: false };

// Jog: heartbeats every 100 ms while held; release, leaving the button or losing focus stops.
// The same heartbeats serve the buttons, the arrow keys and the gamepad's stick.
function jogStart(dir, button, scale = 1) {
  if (!isOperator() || jog.timer) return;
  const speed = jogSpeed();
  if (speed === null) return;
  jog.velocity = [dir[0] * speed * scale, dir[1] * speed * scale];
  state.jogStartedMs = Date.now();
  const beat = () => command(() => api('POST', '/api/jog', { velocity: jog.velocity }), 'motion-error').catch(() => jogStop());
  beat();
  jog.timer = setInterval(beat, 100);
  jog.button = button;
  if (button) button.classList.add('held');
}
function jogStop() {
  if (!jog.timer) return;
  clearInterval(jog.timer);
  jog.timer = null;
  if (jog.button) jog.button.classList.remove('held');
  jog.button = null;
  jog.velocity = [0, 0];
  api('POST', '/api/jog', { velocity: [0, 0] }).catch(() => {});
}

// Jogging into the workspace edge: the loop stops the jog inside the region where the
// singularity margins hold; the page says why the arm no longer moves.
function distanceToOutline(p) {
  const o = state.robot ? state.robot.workspace_outline_m : [];
  let d = Infinity;
  for (let i = 0; i < o.length; i++) {
    const a = o[i]; const b = o[(i + 1) % o.length];
    d = Math.min(d, segmentDistance(p[0], p[1], [a[0], a[1], b[0], b[1]]));
  }
  return d;
}
// Called with each frame of the stream.
export function jogEdgeCheck(f) {
  const note = $('jog-note');
  // Pushing for a while, standing still for a quarter second, within a few centimetres of the
  // outline (the jog brakes to a stop inside it; the outline is sampled).
  const pushing = jog.timer && Math.hypot(...jog.velocity) > 0 && Date.now() - state.jogStartedMs > 300;
  const moving = Math.hypot(...f.velocity_m_s) >= 0.002;
  if (moving || !pushing) state.jogStillSince = Date.now();
  const still = Date.now() - (state.jogStillSince || Date.now()) > 250;
  const near = distanceToOutline(f.position_m) < 0.03;
  if (pushing && still && near && f.mode === 'jogging') {
    note.hidden = false;
    note.textContent = 'At the workspace edge: the jog stops here (beyond it the singularity margins do not hold). Jog back inside.';
  } else if (!jog.timer) {
    note.hidden = true;
  }
}

// Gamepad teleop (the browser Gamepad API, standard mapping): the left stick jogs only while
// the dead-man button (LB, button 4) is held — the same heartbeats and limits as the arrow
// keys. Releasing LB, centring the stick or losing the pad stops.
const DEAD_MAN_BUTTON = 4;
const STICK_DEADZONE = 0.15;
function pollGamepad() {
  const pads = navigator.getGamepads ? [...navigator.getGamepads()].filter(Boolean) : [];
  const pad = pads[0];
  const status = $('gamepad-status');
  if (!pad) {
    if (status.textContent !== 'No gamepad.') status.textContent = 'No gamepad.';
    if (jog.fromGamepad) { jog.fromGamepad = false; jogStop(); }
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
    if (!jog.fromGamepad) { jog.fromGamepad = true; jogStart(dir, null, scale); }
    else if (jog.timer) { const speed = jogSpeed() || 0; jog.velocity = [dir[0] * speed * scale, dir[1] * speed * scale]; }
  } else if (jog.fromGamepad) {
    jog.fromGamepad = false;
    jogStop();
  }
}

// Whether Escape is the dialog's Cancel or the focused field's own key, not an e-stop.
export function escapeBelongsElsewhere(e) {
  if (document.querySelector('dialog[open]')) return true;
  const t = e.target instanceof Element ? e.target : document.activeElement;
  return !!(t && t.closest('input, select, textarea, [contenteditable="true"]'));
}

const keyDirs = { ArrowUp: [0, 1], ArrowDown: [0, -1], ArrowLeft: [-1, 0], ArrowRight: [1, 0] };
const jogFocus = () => document.activeElement === $('mechanism') || !!document.activeElement.closest('.jog-pad');

// The jog buttons, the keys, focus and visibility (losing either stops), the gamepad poll.
export function setupJog() {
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
  // with them never moves the robot. Escape e-stops from anywhere but an open dialog (where it
  // is Cancel, handled by the dialog) and a text field, select or textarea (where it belongs to
  // the field: an operator clearing a typo must not e-stop a running robot).
  window.addEventListener('keydown', (e) => {
    if (e.key === 'Escape') {
      if (escapeBelongsElsewhere(e)) return;
      e.preventDefault();
      estop();
      return;
    }
    if (keyDirs[e.key] && jogFocus()) { e.preventDefault(); if (!e.repeat) jogStart(keyDirs[e.key], null); }
  });
  window.addEventListener('keyup', (e) => { if (keyDirs[e.key]) jogStop(); });
  window.addEventListener('blur', jogStop);
  document.addEventListener('visibilitychange', () => { if (document.hidden) jogStop(); });
  $('mechanism').addEventListener('blur', jogStop);
  window.addEventListener('gamepaddisconnected', () => { if (jog.fromGamepad) { jog.fromGamepad = false; jogStop(); } });
  setInterval(pollGamepad, 50);
}
