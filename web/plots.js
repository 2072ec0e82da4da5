// The live plots (uPlot, vendored as a classic script: the global `uPlot`): tracking error with
// its min–max band, torques, V and the loop's period error over the last HISTORY_S seconds;
// drag zooms, Shift+drag and the wheel pan and zoom, a double-click follows the live data again.

import { $, css } from './dom.js';
import { HISTORY_S, state } from './state.js';

// The series, empty (at start, and when the server's clock starts again: a restart).
export function emptySeries() {
  return { t: [], ex: [], exmin: [], exmax: [], ey: [], eymin: [], eymax: [], t1: [], t2: [], t3: [], v: [], pe: [] };
}
// A frame's values appended to the series (the oldest beyond HISTORY_S dropped).
export function pushSeries(f) {
  const s = state.series;
  const um = (m) => m * 1e6;
  // A new run restarts the time axis: the history before it would read as negative time.
  if (s.t.length && f.t - state.runT0 < s.t[s.t.length - 1]) for (const k in s) s[k].length = 0;
  s.t.push(f.t - state.runT0);
  s.ex.push(um(f.error_m[0])); s.exmin.push(um(f.error_min_m[0])); s.exmax.push(um(f.error_max_m[0]));
  s.ey.push(um(f.error_m[1])); s.eymin.push(um(f.error_min_m[1])); s.eymax.push(um(f.error_max_m[1]));
  s.t1.push(f.torque_nm[0]); s.t2.push(f.torque_nm[1]); s.t3.push(f.torque_nm[2]);
  s.v.push(f.lyapunov);
  s.pe.push(f.period_error_us);
  const keep = HISTORY_S * state.rateHz;
  if (s.t.length > keep) for (const k in s) s[k].splice(0, s[k].length - keep);
}

const PLOT_HEIGHT = 170;

// The height to give a plot in its box: on the station layout the box has a height of its own
// (a quarter of the plots panel) and the plot fills it less its title and legend; on a phone
// the box follows the plot, at PLOT_HEIGHT.
function plotHeight(el, u) {
  if (getComputedStyle(el.parentElement).gridTemplateRows === 'none') return PLOT_HEIGHT;
  const extra = u ? Math.max(0, u.root.getBoundingClientRect().height - u.height) : 44;
  return Math.max(70, Math.min(400, Math.floor(el.clientHeight - extra)));
}
// Axis numbers that stay readable from 1e-6 to 1e4.
const tidy = (u, values) => values.map((v) => (v === 0 ? '0' : Math.abs(v) < 0.01 || Math.abs(v) >= 1e5 ? v.toExponential(0) : String(+v.toPrecision(3))));
// A flat signal still gets a range (±10 %, at least ±1 unit around it) and so sensible ticks.
const yRange = (u, min, max) => {
  if (min == null || max == null) return [0, 1];
  if (max - min < 1e-12) { const pad = Math.max(Math.abs(min) * 0.1, 1); return [min - pad, max + pad]; }
  return uPlot.rangeNum(min, max, 0.1, true);
};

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
          state.plotsFrozen = true;
          u.setScale('x', { min: x - (x - a) * k, max: x + (b - x) * k });
        }, { passive: false });
        over.addEventListener('mousedown', (e) => {
          if (!e.shiftKey) return;
          e.preventDefault();
          e.stopPropagation();
          const x0 = e.clientX;
          const [a, b] = [u.scales.x.min, u.scales.x.max];
          const perPx = (b - a) / over.clientWidth;
          state.plotsFrozen = true;
          const move = (m) => { const d = (m.clientX - x0) * perPx; u.setScale('x', { min: a - d, max: b - d }); };
          const up = () => { window.removeEventListener('mousemove', move); window.removeEventListener('mouseup', up); };
          window.addEventListener('mousemove', move);
          window.addEventListener('mouseup', up);
        }, true);
        over.addEventListener('dblclick', () => { state.plotsFrozen = false; state.dirty = true; });
      },
      setSelect: (u) => { if (u.select.width > 0) state.plotsFrozen = true; },
    },
  };
}

function makePlot(el, title, yLabel, series, extra = {}) {
  const width = el.clientWidth || 400;
  const ink = css('--ink');
  const grid = css('--line');
  const axis = { stroke: ink, grid: { stroke: grid }, ticks: { stroke: grid } };
  return new uPlot({
    title, width, height: plotHeight(el, null),
    scales: { x: { time: false }, y: { range: yRange } },
    axes: [{ ...axis, size: 28 }, { ...axis, label: yLabel, size: 60, values: tidy }],
    series: [{ label: 't [s]', value: (u, v) => (v == null ? '—' : v.toFixed(3)) }, ...series],
    legend: { live: true },
    cursor: { drag: { x: true, y: false, setScale: true } },
    plugins: [panZoomPlugin()],
    ...extra,
  }, null, el);
}

function initPlots() {
  for (const p of Object.values(state.plots)) p.destroy();
  state.plots = {};
  for (const id of ['plot-error', 'plot-torque', 'plot-v', 'plot-period']) $(id).replaceChildren();
  const band = 'rgba(31, 95, 191, 0.12)';
  const bandY = 'rgba(224, 123, 0, 0.14)';
  state.plots.error = makePlot($('plot-error'), 'Tracking error (line: latest, band: min–max per frame)', 'error [µm]', [
    { label: 'ex', stroke: '#1f5fbf', width: 1.5 },
    { label: 'ex min', stroke: 'rgba(31,95,191,0.35)', width: 0.5 },
    { label: 'ex max', stroke: 'rgba(31,95,191,0.35)', width: 0.5 },
    { label: 'ey', stroke: '#e07b00', width: 1.5 },
    { label: 'ey min', stroke: 'rgba(224,123,0,0.35)', width: 0.5 },
    { label: 'ey max', stroke: 'rgba(224,123,0,0.35)', width: 0.5 },
  ], { bands: [{ series: [3, 2], fill: band }, { series: [6, 5], fill: bandY }] });
  state.plots.torque = makePlot($('plot-torque'), 'Actuator torques', 'τ [N·m]', [
    { label: 'τ1', stroke: '#1f5fbf', width: 1.2 },
    { label: 'τ2', stroke: '#1c8a4a', width: 1.2 },
    { label: 'τ3', stroke: '#c62828', width: 1.2 },
  ]);
  state.plots.v = makePlot($('plot-v'), 'Lyapunov function V (NCT)', 'V', [{ label: 'V', stroke: '#6a3fb5', width: 1.2 }]);
  state.plots.period = makePlot($('plot-period'), 'Loop period error', 'period error [µs]', [{ label: 'period error', stroke: '#5d6b7a', width: 1 }]);
  state.dirty = true;
}

// The series drawn again (each animation frame with something new, see view.js).
export function redrawPlots() {
  const s = state.series;
  // Zoomed or panned: keep the operator's window (the data still updates beneath it).
  const reset = !state.plotsFrozen;
  state.plots.error.setData([s.t, s.ex, s.exmin, s.exmax, s.ey, s.eymin, s.eymax], reset);
  state.plots.torque.setData([s.t, s.t1, s.t2, s.t3], reset);
  state.plots.v.setData([s.t, s.v], reset);
  state.plots.period.setData([s.t, s.pe], reset);
}

const plotBoxes = { error: 'plot-error', torque: 'plot-torque', v: 'plot-v', period: 'plot-period' };

// The plots made, resized with their boxes and remade when the colour scheme changes; Pause.
export function setupPlots() {
  state.series = emptySeries();
  initPlots();
  // Plots follow their boxes (window resizes, layout changes): each box is observed, and the
  // grid's minmax(0, 1fr) columns let a box shrink below the plot it holds.
  const fitPlots = () => {
    for (const [k, p] of Object.entries(state.plots)) {
      const box = $(plotBoxes[k]);
      const w = box.clientWidth;
      const h = plotHeight(box, p);
      if (w > 0 && (Math.abs(w - p.width) > 1 || Math.abs(h - p.height) > 1)) p.setSize({ width: w, height: h });
    }
  };
  const plotResizer = new ResizeObserver(fitPlots);
  for (const id of Object.values(plotBoxes)) plotResizer.observe($(id));
  // Once drawn, each plot's title and legend are known: fit again to what is left.
  requestAnimationFrame(() => requestAnimationFrame(fitPlots));
  // Dark mode follows the system while the page is open.
  window.matchMedia('(prefers-color-scheme: dark)').addEventListener('change', () => { initPlots(); state.dirty = true; });
  $('pause').addEventListener('click', () => {
    state.paused = !state.paused;
    $('pause').textContent = state.paused ? 'Resume' : 'Pause';
    $('pause').setAttribute('aria-pressed', String(state.paused));
  });
  $('history-s').textContent = HISTORY_S;
}
