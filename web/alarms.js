// The alarms panel: what was raised, why, what the loop did, what to do, and who cleared it.

import { api } from './api.js';
import { $ } from './dom.js';
import { state } from './state.js';

// GET /api/alarms: the last 50, newest first, and how many are active.
export async function loadAlarms() {
  if (!state.role) return;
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
