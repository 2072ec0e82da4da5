// The controller panel: the law and its gains (each checked against its bounds, a change of
// more than 2× confirmed first), applied to the running loop with PUT /api/controller.

import { api } from './api.js';
import { $, confirmDialog, showError } from './dom.js';
import { clearFieldErrors, fieldNumber, showFieldError } from './fields.js';
import { command } from './lease.js';
import { applyRole } from './session.js';
import { state } from './state.js';

const GAIN_LABELS = { klp: 'Klp', kld: 'Kld' };
const GAIN_ORDER = ['kp', 'kd', 'klp', 'kld', 'd1', 'd2', 'a1', 'a2'];

// GET /api/controller: the law in effect, its gains and every law's defaults and bounds.
export async function loadController() {
  if (!state.role) return;
  state.controller = await api('GET', '/api/controller');
  $('gains-version-2').textContent = state.controller.version;
  if (!$('controller').dataset.touched) $('controller').value = state.controller.kind;
  renderGainFields();
}

// A field per gain of the selected law: the gains in effect when it is the law running, else
// (or with `useDefaults`) its defaults.
function renderGainFields(useDefaults = false) {
  const c = state.controller;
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

// The law selector, Defaults and Apply.
export function setupController() {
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
    const c = state.controller;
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
}
