// The alarms panel: what was raised and when, in engineering terms (the value, the limit, for
// how long, on which gains), and in a row's details drawer what the loop did, what to do and
// who cleared it; the count of active alarms on the panel's tab; the safety limits in effect
// (GET /api/alarms's `limits`) in the Drive panel.

import { api } from './api.js';
import { $ } from './dom.js';
import { state } from './state.js';

// Which alarm rows have their details open (by alarm id), kept across reloads of the list.
const open = new Set();

// GET /api/alarms: the last 50, newest first, and how many are active.
export async function loadAlarms() {
  if (!state.role) return;
  const { alarms, raised, active, limits } = await api('GET', '/api/alarms');
  const body = $('alarms');
  body.innerHTML = '';
  const time = (ms) => new Date(ms).toLocaleTimeString();
  for (const a of alarms.slice(-50).reverse()) {
    const tr = document.createElement('tr');
    tr.className = a.cleared_by ? '' : 'active';
    for (const text of [a.id, time(a.raised_unix_ms), a.kind, a.detail,
      a.cleared_by ? `${time(a.cleared_unix_ms)} by ${a.cleared_by}` : 'not cleared']) {
      const td = document.createElement('td');
      td.textContent = text;
      tr.appendChild(td);
    }
    const td = document.createElement('td');
    const toggle = Object.assign(document.createElement('button'), { type: 'button', className: 'link', textContent: 'Details' });
    const detailsId = `alarm-${a.id}-details`;
    toggle.setAttribute('aria-expanded', String(open.has(a.id)));
    toggle.setAttribute('aria-controls', detailsId);
    toggle.setAttribute('aria-label', `Details of alarm ${a.id}`);
    td.append(toggle);
    tr.append(td);
    body.appendChild(tr);
    // The drawer: the whole width of the table, text that wraps.
    const details = document.createElement('tr');
    details.className = 'details';
    details.id = detailsId;
    details.hidden = !open.has(a.id);
    const cell = document.createElement('td');
    cell.colSpan = 6;
    const dl = document.createElement('dl');
    dl.className = 'limits';
    for (const [k, v] of [['what happened', a.detail], ['what the loop did', a.reaction], ['what to do', a.remedy],
      ['cleared', a.cleared_by ? `${time(a.cleared_unix_ms)} by ${a.cleared_by}` : 'not cleared']]) {
      dl.append(Object.assign(document.createElement('dt'), { textContent: k }), Object.assign(document.createElement('dd'), { textContent: v || '—' }));
    }
    cell.append(dl);
    details.append(cell);
    body.appendChild(details);
    toggle.addEventListener('click', () => {
      const show = details.hidden;
      details.hidden = !show;
      toggle.setAttribute('aria-expanded', String(show));
      if (show) open.add(a.id); else open.delete(a.id);
    });
  }
  $('alarms-summary').textContent = raised === 0 ? 'none since start' : `${active} active of ${raised}`;
  const badge = $('alarms-badge');
  badge.hidden = !active;
  badge.textContent = active ? String(active) : '';
  badge.setAttribute('aria-label', `${active} active`);
  if (limits) showLimits(limits);
}

// The safety limits in effect, one line each ("following error: 3 mm for 20 ms").
export function showLimits(limits) {
  const dl = $('limits');
  const entries = Array.isArray(limits)
    ? limits.map((l) => [l.name, l.text || `${l.value}${l.unit ? ` ${l.unit}` : ''}`])
    : Object.entries(limits).map(([k, v]) => [k.replace(/_/g, ' '), typeof v === 'object' ? JSON.stringify(v) : String(v)]);
  dl.replaceChildren(...entries.flatMap(([k, v]) => [
    Object.assign(document.createElement('dt'), { textContent: k }),
    Object.assign(document.createElement('dd'), { textContent: v }),
  ]));
}
