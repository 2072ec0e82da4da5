// The text alternative of the mechanism view and the plots (for screen readers): mode,
// position, tracking error, torques, V and the period error, written every 2 s.

import { $ } from './dom.js';
import { state } from './state.js';

export function setupTextSummaries() {
  setInterval(() => {
    const f = state.latest;
    if (!f) return;
    const e = Math.hypot(f.error_m[0], f.error_m[1]) * 1e6;
    const stale = state.lastFrameMs && Date.now() - state.lastFrameMs > 1000 ? ' (stream stopped: old data)' : '';
    $('view-summary').textContent = `Mode ${f.mode}${f.fault ? `, fault ${f.fault}` : ''}; end-effector at x ${(f.position_m[0] * 1000).toFixed(1)} mm, ` +
      `y ${(f.position_m[1] * 1000).toFixed(1)} mm; tracking error ${e.toFixed(0)} µm${stale}.`;
    $('plots-summary').textContent = `Latest: error x ${(f.error_m[0] * 1e6).toFixed(0)} µm, y ${(f.error_m[1] * 1e6).toFixed(0)} µm; ` +
      `torques ${f.torque_nm.map((t) => t.toFixed(2)).join(', ')} N·m; V ${f.lyapunov.toPrecision(3)}; period error ${f.period_error_us.toFixed(0)} µs${stale}.`;
  }, 2000);
}
