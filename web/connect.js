// The Connect panel: where other tools find this robot — the live Foxglove view (its WebSocket
// address and the layout file to import), the API's document, the metrics, the rerun viewer
// and the recordings (GET /api/connect).

import { api } from './api.js';
import { $ } from './dom.js';
import { state } from './state.js';

export async function loadConnect() {
  if (!state.role) return;
  let c;
  try { c = await api('GET', '/api/connect'); } catch { return; }
  const wsHost = (url) => url.replace('0.0.0.0', location.hostname).replace('[::]', location.hostname);
  const rows = [];
  if (c.foxglove) {
    rows.push(['Foxglove', `Open connection → Foxglove WebSocket → ${wsHost(c.foxglove.url)}`]);
    rows.push(['Foxglove layout', { href: c.foxglove.layout_path, text: `${location.origin}${c.foxglove.layout_path} (Layouts → Import from file)`, download: 'trident-layout.json' }]);
  } else {
    rows.push(['Foxglove', 'off on this server (--foxglove ADDRESS turns it on)']);
  }
  if (c.rerun) rows.push(['rerun', c.rerun]);
  rows.push(['API document', { href: '/api/openapi.json', text: `${location.origin}/api/openapi.json` }]);
  rows.push(['Metrics', { href: '/metrics', text: `${location.origin}/metrics (Prometheus)` }]);
  rows.push(['Recordings', 'each run as CSV, MCAP (Foxglove, the mcap tools) and rerun .rrd: the Runs panel']);
  $('connect').replaceChildren(...rows.flatMap(([k, v]) => {
    const dd = document.createElement('dd');
    if (typeof v === 'string') dd.textContent = v;
    else dd.append(Object.assign(document.createElement('a'), { href: v.href, textContent: v.text, ...(v.download ? { download: v.download } : {}) }));
    return [Object.assign(document.createElement('dt'), { textContent: k }), dd];
  }));
}

