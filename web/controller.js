// The controller panel: the law and its gains as parameters — each with its unit, its allowed
// range and the default, marked where it differs from the gains in effect, refused at the
// field when out of its range, a change of more than 2× confirmed first —, applied with PUT
// /api/controller; the versions that ran (from the runs' manifests) to revert to; gain sets
// saved and loaded as files (the tuner's gains.json loads too).

import { api } from './api.js';
import { $, confirmDialog, showError } from './dom.js';
import { clearFieldErrors, fieldNumber, setFieldError, showFieldError } from './fields.js';
import { command } from './lease.js';
import { applyRole } from './session.js';
import { state } from './state.js';

const GAIN_LABELS = { klp: 'Klp', kld: 'Kld' };
const GAIN_ORDER = ['kp', 'kd', 'klp', 'kld', 'd1', 'd2', 'a1', 'a2'];
const KIND_LABELS = { nct: 'NCT', ct: 'CT', apd: 'APD', pd: 'PD', npd: 'NPD' };

// Each law's gain units, and what the gain means (the field's title). NCT and NPD are the
// paper's nonlinear PD: kp·|e|^(a1−1) above the threshold d1, so kp carries the unit of the
// linear gain at |e| = 1 (m or rad).
const UNITS = {
  nct: {
    kp: ['s⁻²', 'stiffness: kp·|e|^(a1−1) for |e| > d1, kp·d1^(a1−1) below (an acceleration per metre, times Me)'],
    kd: ['s⁻¹', 'damping: kd·|ė|^(a2−1) for |ė| > d2, kd·d2^(a2−1) below'],
    d1: ['m', 'error below which the stiffness stays linear'],
    d2: ['m/s', 'error rate below which the damping stays linear'],
    a1: ['–', 'stiffness exponent (0.5–1: a larger gain for a small error)'],
    a2: ['–', 'damping exponent (1–1.5: a larger gain for a large error rate)'],
  },
  npd: {
    kp: ['N·m/rad', 'joint stiffness kp·|e|^(a1−1) above d1'],
    kd: ['N·m·s/rad', 'joint damping kd·|ė|^(a2−1) above d2'],
    d1: ['rad', 'joint error below which the stiffness stays linear'],
    d2: ['rad/s', 'joint rate below which the damping stays linear'],
    a1: ['–', 'stiffness exponent'],
    a2: ['–', 'damping exponent'],
  },
  ct: { klp: ['s⁻²', 'task-space stiffness (an acceleration law, times Me)'], kld: ['s⁻¹', 'task-space damping'] },
  apd: { kp: ['N/m', 'task-space stiffness (a force law)'], kd: ['N·s/m', 'task-space damping'] },
  pd: { kp: ['N·m/rad', 'joint stiffness per actuator'], kd: ['N·m·s/rad', 'joint damping per actuator'] },
};

const first = (v) => (Array.isArray(v) ? v[0] : v);
const labelOf = (name) => GAIN_LABELS[name] || name;

// GET /api/controller: the law in effect, its gains and every law's defaults and bounds.
export async function loadController() {
  if (!state.role) return;
  state.controller = await api('GET', '/api/controller');
  $('gains-version-2').textContent = state.controller.version;
  if (!$('controller').dataset.touched) $('controller').value = state.controller.kind;
  renderGainFields();
  loadHistory().catch(() => {});
}

// The law selected in the panel, with its defaults and bounds.
const selectedInfo = () => state.controller && state.controller.kinds.find((k) => k.kind === $('controller').value);

// A field per gain of the selected law: `values` if given (a reverted version, a loaded file),
// else the gains in effect when it is the law running, else (or with `useDefaults`) its
// defaults.
function renderGainFields(useDefaults = false, values = null) {
  const c = state.controller;
  if (!c) return;
  const kind = $('controller').value;
  const info = selectedInfo();
  const source = values || ((!useDefaults && c.kind === kind) ? c.gains : info.default.gains);
  const box = $('gain-fields');
  box.innerHTML = '';
  const entries = Object.entries(source).sort(([a], [b]) => GAIN_ORDER.indexOf(a) - GAIN_ORDER.indexOf(b));
  for (const [name, value] of entries) {
    const v = first(value);
    const b = info.bounds[name];
    const id = `gain-${name}`;
    const [unit, meaning] = (UNITS[kind] || {})[name] || ['', ''];
    const perAxis = Array.isArray(value) && value.some((x) => x !== value[0]) ? ' (axes differ: sets all)' : '';
    const def = first(info.default.gains[name]);
    box.insertAdjacentHTML('beforeend',
      `<div class="field" data-field="${name}"><label for="${id}" title="${meaning}">${labelOf(name)}${unit ? ` <span class="unit">[${unit}]</span>` : ''}</label>` +
      `<input id="${id}" type="number" step="any" value="${v}" data-gain="${name}" ${b ? `min="${b.min}" max="${b.max}"` : ''} aria-describedby="${id}-range ${id}-changed ${id}-error">` +
      `<span class="range" id="${id}-range">${b ? `range ${b.min} – ${b.max}` : ''}${def !== undefined ? ` · default ${def}` : ''}${perAxis}</span>` +
      `<span class="changed-note" id="${id}-changed"></span><p class="error" id="${id}-error"></p></div>`);
  }
  for (const input of box.querySelectorAll('input[data-gain]')) {
    input.addEventListener('input', () => { setFieldError(input, boundError(input)); markChanged(); });
  }
  markChanged();
  applyRole();
}

// "a1 must lie in 0.5–1" when the field holds a number outside its law's bounds, else null.
function boundError(input) {
  const info = selectedInfo();
  const b = info && info.bounds[input.dataset.gain];
  const v = Number(input.value.trim());
  if (!b || input.value.trim() === '' || !Number.isFinite(v)) return null;
  return v < b.min || v > b.max ? `${labelOf(input.dataset.gain)} must lie in ${b.min}–${b.max}` : null;
}

// Mark the fields whose value differs from the gains in effect (another law: every field).
function markChanged() {
  const c = state.controller;
  if (!c) return;
  const sameLaw = c.kind === $('controller').value;
  let n = 0;
  for (const input of $('gain-fields').querySelectorAll('input[data-gain]')) {
    const active = sameLaw ? first(c.gains[input.dataset.gain]) : undefined;
    const changed = !sameLaw || Number(input.value) !== active;
    if (changed) n += 1;
    input.closest('.field').classList.toggle('changed', changed);
    $(`${input.id}-changed`).textContent = changed && sameLaw ? `● changed (in effect: ${active})` : '';
  }
  $('gains-changed').textContent = !sameLaw
    ? `${KIND_LABELS[$('controller').value]} is not the law in effect (${KIND_LABELS[c.kind]} v${c.version}): Apply switches to it.`
    : n ? `${n} field${n > 1 ? 's' : ''} differ${n > 1 ? '' : 's'} from the gains in effect (v${c.version}).` : `The fields hold the gains in effect (v${c.version}).`;
}

// The gains the fields hold, or null (each bad field marked at the field: not a number, or
// outside its bounds).
function fieldGains() {
  const box = $('gain-fields');
  clearFieldErrors(box);
  const gains = {};
  let ok = true;
  for (const input of box.querySelectorAll('input[data-gain]')) {
    const value = fieldNumber(input);
    if (value === null) { ok = false; continue; }
    const bad = boundError(input);
    if (bad) { setFieldError(input, bad); ok = false; }
    gains[input.dataset.gain] = value;
  }
  return ok ? gains : null;
}

// Gains versions that ran, from the newest runs' manifests (each holds the versions that ran
// in it): newest first, with the run, and Revert.
async function loadHistory() {
  const { runs } = await api('GET', '/api/runs?limit=10');
  const seen = new Map();
  for (const r of runs) {
    let m;
    try { m = await api('GET', `/api/runs/${encodeURIComponent(r.id)}`); } catch { continue; }
    for (const [version, g] of Object.entries(m.gains || {})) {
      if (!seen.has(version)) seen.set(version, { version: Number(version), kind: g.kind, gains: bodyGains(g.gains), run: r.id });
    }
  }
  const c = state.controller;
  if (c && !seen.has(String(c.version))) seen.set(String(c.version), { version: c.version, kind: c.kind, gains: c.gains, run: '(in effect)' });
  const rows = [...seen.values()].sort((a, b) => b.version - a.version);
  const body = $('gains-history');
  body.replaceChildren(...rows.map((h) => {
    const { kind, gains } = h;
    const tr = document.createElement('tr');
    const text = Object.entries(gains).sort(([a], [b]) => GAIN_ORDER.indexOf(a) - GAIN_ORDER.indexOf(b))
      .map(([n, v]) => `${labelOf(n)} ${first(v)}`).join(', ');
    for (const t of [`v${h.version}${c && h.version === c.version ? ' (in effect)' : ''}`, KIND_LABELS[kind] || kind, text, h.run]) {
      const td = document.createElement('td');
      td.textContent = t;
      tr.append(td);
    }
    const td = document.createElement('td');
    const b = Object.assign(document.createElement('button'), { type: 'button', className: 'link', textContent: 'Revert' });
    b.setAttribute('aria-label', `Revert the fields to v${h.version}`);
    b.addEventListener('click', () => putInFields(kind, gains, `v${h.version} in the fields: Apply sends it.`));
    td.append(b);
    tr.append(td);
    return tr;
  }));
}

// A manifest's gains (the library's form: NCT and NPD as one object per axis) in the body's
// form, one list per gain.
function bodyGains(g) {
  if (!Array.isArray(g)) return g;
  const out = {};
  for (const axis of g) for (const [n, v] of Object.entries(axis)) (out[n] = out[n] || []).push(v);
  return out;
}

// A law and its gains into the panel's fields (nothing is sent).
function putInFields(kind, gains, note) {
  if (!state.controller.kinds.some((k) => k.kind === kind)) {
    showError('controller-error', new Error(`unknown law "${kind}"`));
    return;
  }
  $('controller').value = kind;
  $('controller').dataset.touched = '1';
  showError('controller-error', null);
  renderGainFields(false, gains);
  $('gains-changed').textContent = `${note} ${$('gains-changed').textContent}`;
}

// A gains file: the body PUT /api/controller takes ({"kind", "gains"}), as Save writes it and
// `trident tune` writes gains.json (the library's per-axis form is taken too).
export function parseGainsFile(text) {
  const j = JSON.parse(text);
  if (j && typeof j.kind === 'string' && j.gains && typeof j.gains === 'object') return { kind: j.kind, gains: bodyGains(j.gains) };
  throw new Error('not a gains file: expected {"kind": "nct", "gains": {...}}');
}

// The law selector, Defaults, Apply, Save and Load.
export function setupController() {
  $('controller').addEventListener('change', () => {
    $('controller').dataset.touched = '1';
    renderGainFields();
    clearFieldErrors($('gain-fields'));
    showError('controller-error', null);
  });
  $('defaults').addEventListener('click', () => renderGainFields(true));
  $('apply').addEventListener('click', async () => {
    showError('controller-error', null);
    const gains = fieldGains();
    if (!gains) return;
    // A change of more than 2× against the gains in effect (same law) asks first; only valid
    // values get this far.
    const c = state.controller;
    const kind = $('controller').value;
    if (c && c.kind === kind) {
      const big = [];
      for (const [name, v] of Object.entries(gains)) {
        const old = first(c.gains[name]);
        if (old > 0 && v > 0 && (v / old > 2 || old / v > 2)) big.push(`${labelOf(name)} ${old} → ${v}`);
      }
      const running = state.latest && state.latest.mode === 'running';
      if (big.length && !(await confirmDialog('Large gain change',
        `${big.join(', ')}: more than twice (or under half) the gains in effect. ${running ? 'Apply them to the running loop?' : 'Apply them?'}`, 'Apply these gains'))) {
        showError('controller-error', new Error('not applied: the change was not confirmed'));
        return;
      }
    }
    try {
      const r = await command(() => api('PUT', '/api/controller', { kind, gains }), 'controller-error');
      $('gains-version-2').textContent = r.version;
      delete $('controller').dataset.touched;
      await loadController();
    } catch (e) {
      showFieldError($('gain-fields'), 'controller-error', e);
    }
  });
  $('gains-save').addEventListener('click', () => {
    const gains = fieldGains();
    if (!gains) return;
    const kind = $('controller').value;
    const url = URL.createObjectURL(new Blob([`${JSON.stringify({ kind, gains }, null, 2)}\n`], { type: 'application/json' }));
    const a = Object.assign(document.createElement('a'), { href: url, download: `gains-${kind}.json` });
    a.click();
    setTimeout(() => URL.revokeObjectURL(url), 1000);
  });
  $('gains-file').addEventListener('change', async () => {
    const file = $('gains-file').files[0];
    if (!file) return;
    try {
      const { kind, gains } = parseGainsFile(await file.text());
      putInFields(kind, gains, `${file.name} in the fields: Apply sends it.`);
    } catch (e) {
      showError('controller-error', new Error(`${file.name}: ${e.message}`));
    }
    $('gains-file').value = '';
  });
}
