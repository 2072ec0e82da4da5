// The control lease: taken on demand, renewed while held, given back when the tab closes; and
// `command`, the wrapper every motion command goes through (a lost lease is taken again once).

import { api, ApiError } from './api.js';
import { $, confirmDialog, showError } from './dom.js';
import { holderName, isOperator, state } from './state.js';
import { pollState } from './status.js';

function keepLease(id) {
  state.lease = id;
  sessionStorage.setItem('trident-lease', id);
  $('lease-takeover').hidden = true;
  $('lease-take').hidden = true;
  $('lease-release').hidden = false;
}

function forgetLease() {
  state.lease = '';
  sessionStorage.removeItem('trident-lease');
  $('lease-take').hidden = false;
  $('lease-release').hidden = true;
}

// Take the lease if this tab has none. Held by this operator's name elsewhere (a second tab, a
// tab that closed without giving it back), it can be taken over after a confirmation.
export async function ensureLease() {
  if (!isOperator()) throw new ApiError(403, 'forbidden', 'needs the operator token');
  if (state.lease) return;
  let r;
  try {
    r = await api('POST', '/api/lease', { holder: holderName() });
  } catch (e) {
    if (e.code === 'lease_held' && state.leaseHolder === holderName()) $('lease-takeover').hidden = false;
    throw e;
  }
  keepLease(r.lease_id);
}

async function takeOver() {
  const ok = await confirmDialog('Take over control',
    `The control lease is held by "${holderName()}" in another tab or window. Take it over here? ` +
    'Commands from the other one will be refused from now on.', 'Take over');
  if (!ok) return;
  const r = await api('POST', '/api/lease', { holder: holderName(), take_over: true });
  keepLease(r.lease_id);
  pollState();
}

// Give the lease back (Release control, logging out).
function releaseLease() {
  return api('DELETE', '/api/lease').then(forgetLease);
}

// A motion command; a 409 for a lost lease is retried once with a fresh one. The error shows in
// the error line `errorId` and is thrown on.
export async function command(fn, errorId) {
  showError(errorId, null);
  try {
    await ensureLease();
    try { return await fn(); }
    catch (e) {
      if (e.status === 409 && (e.code === 'no_lease' || e.code === 'lease_held') && state.lease) {
        state.lease = '';
        await ensureLease();
        return await fn();
      }
      throw e;
    }
  } catch (e) {
    showError(errorId, e);
    throw e;
  }
}

// The session panel's lease buttons, the renewal every 10 s, and the release when the tab
// closes.
export function setupLease() {
  $('lease-takeover').addEventListener('click', () => takeOver().catch((e) => showError('session-error', e)));
  // Take control asks the server with whatever id this tab has: held, that is a renewal (the
  // same id back: the tab's lease id is never thrown away, or every later command, Disable too,
  // would be refused as held by this very name — issue 33); an id that went stale (the lease
  // was taken over, or ran out) gets a fresh lease when it is free.
  $('lease-take').addEventListener('click', async () => {
    showError('session-error', null);
    if (!isOperator()) return;
    try {
      const r = await api('POST', '/api/lease', { holder: holderName() });
      keepLease(r.lease_id);
      pollState();
    } catch (e) {
      if (e.code === 'lease_held' && state.leaseHolder === holderName()) $('lease-takeover').hidden = false;
      showError('session-error', e);
    }
  });
  $('lease-release').addEventListener('click', async () => {
    try { await releaseLease(); pollState(); }
    catch (e) { showError('session-error', e); }
  });
  // The renewal keeps whatever id the server answers with: a renewal that arrives when the
  // lease has lapsed takes it afresh, and a tab that ignored that new id would hold a lease it
  // could not use (every command refused as held by its own name).
  setInterval(async () => {
    if (!state.lease || !isOperator()) return;
    try {
      const r = await api('POST', '/api/lease', { holder: holderName() });
      if (r && r.lease_id) keepLease(r.lease_id);
    } catch (e) { if (e.status === 409) forgetLease(); }
  }, 10000);
  // Closing the tab gives the lease back (a keepalive request outlives the page). Both events:
  // browsers do not all fire pagehide when a tab is closed; the first one releases.
  const releaseOnClose = () => {
    if (!state.lease || !state.token) return;
    api('DELETE', '/api/lease', undefined, { keepalive: true }).catch(() => {});
    forgetLease();
  };
  window.addEventListener('beforeunload', releaseOnClose);
  window.addEventListener('pagehide', releaseOnClose);
}
