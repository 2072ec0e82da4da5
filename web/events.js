// The event log panel: what happened to the robot and who did it (mode changes, gain changes
// from what to what, trajectories, faults, e-stops, resets, the lease, jobs), kept by the
// server across restarts (GET /api/events), newest first, filtered by kind and text, exported
// as CSV or JSON lines. Polled every 2 s while the panel is open.

import { api, apiBlob } from './api.js';
import { $, showError } from './dom.js';
import { state } from './state.js';

const shown = { rows: [], nextSeq: 0, filter: '' };
const MAX_ROWS = 500;

function query(extra = {}) {
  const p = new URLSearchParams();
  const kind = $('events-kind').value;
  const q = $('events-q').value.trim();
  if (kind) p.set('kind', kind);
  if (q) p.set('q', q);
  for (const [k, v] of Object.entries(extra)) p.set(k, v);
  return p.toString();
}

// The newest events (all again when the filter changed, else those after the last seen).
export async function loadEvents() {
  if (!state.role) return;
  const filter = query();
  if (filter !== shown.filter) { shown.rows = []; shown.nextSeq = 0; shown.filter = filter; }
  let r;
  try {
    r = await api('GET', `/api/events?${query(shown.nextSeq ? { since_seq: shown.nextSeq } : { limit: MAX_ROWS })}`);
  } catch (e) {
    showError('events-error', e);
    return;
  }
  showError('events-error', null);
  if (r.events.length) shown.rows = shown.rows.concat(r.events).slice(-MAX_ROWS);
  shown.nextSeq = r.next_seq;
  for (const e of r.events) addKind(e.kind);
  render();
}

function addKind(kind) {
  const select = $('events-kind');
  if ([...select.options].some((o) => o.value === kind)) return;
  select.append(Object.assign(document.createElement('option'), { value: kind, textContent: kind.replace(/_/g, ' ') }));
}

function render() {
  const body = $('events');
  const time = (ms) => { const d = new Date(ms); return `${d.toLocaleDateString()} ${d.toLocaleTimeString()}`; };
  body.replaceChildren(...shown.rows.slice().reverse().map((e) => {
    const tr = document.createElement('tr');
    for (const t of [e.seq, time(e.unix_ms), e.kind.replace(/_/g, ' '), e.who || '—', e.text]) {
      const td = document.createElement('td');
      td.textContent = t;
      tr.append(td);
    }
    return tr;
  }));
  $('events-summary').textContent = shown.rows.length ? `${shown.rows.length} shown` : 'none';
}

async function download(ext) {
  let blob;
  try { blob = await apiBlob(`/api/events.${ext}?${query()}`); } catch (e) { showError('events-error', e); return; }
  const url = URL.createObjectURL(blob);
  const a = Object.assign(document.createElement('a'), { href: url, download: `trident-events.${ext}` });
  a.click();
  setTimeout(() => URL.revokeObjectURL(url), 1000);
}

export function setupEvents() {
  $('events-kind').addEventListener('change', () => loadEvents());
  let typing = null;
  $('events-q').addEventListener('input', () => { clearTimeout(typing); typing = setTimeout(loadEvents, 300); });
  $('events-csv').addEventListener('click', () => download('csv'));
  $('events-jsonl').addEventListener('click', () => download('jsonl'));
  window.addEventListener('trident-tab', (e) => { if (e.detail === 'events') loadEvents(); });
  setInterval(() => { if (!$('events-panel').hidden) loadEvents(); }, 2000);
}
