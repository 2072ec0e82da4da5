// Every HTTP call of the dashboard and of the fleet page: the only file that calls `fetch`. It
// adds the bearer token (and the control lease, `X-Lease-Id`, where there is one) and turns the
// server's error shape, {"error": {"code", "message", "field"?}}, into an ApiError.

// A refused or failed request: HTTP `status` (0 when the server could not be reached), the
// server's error `code` and `message`, and the request `field` it names, if any.
export class ApiError extends Error {
  constructor(status, code, message, field) {
    super(message);
    this.status = status;
    this.code = code;
    this.field = field;
  }
}

// Where the token and the lease come from: each page says once (the dashboard from its state,
// the fleet page from its token field).
let credentials = () => ({ token: '', lease: '' });

// Set the function that gives the `{ token, lease }` to send with each request.
export function useCredentials(fn) {
  credentials = fn;
}

function headersFor(body) {
  const { token, lease } = credentials();
  const headers = { Authorization: `Bearer ${token || ''}` };
  if (lease) headers['X-Lease-Id'] = lease;
  if (body !== undefined) headers['Content-Type'] = 'application/json';
  return headers;
}

// The request, its headers built at once (so a call made while the page unloads carries the
// credentials it had then); a refusal in the server's shape becomes an ApiError.
async function send(method, path, body, keepalive) {
  let response;
  try {
    response = await fetch(path, {
      method,
      headers: headersFor(body),
      body: body === undefined ? undefined : JSON.stringify(body),
      keepalive,
    });
  } catch {
    throw new ApiError(0, 'offline', 'the server is not reachable');
  }
  if (!response.ok) {
    const text = await response.text().catch(() => '');
    let e = {};
    try { e = (JSON.parse(text) || {}).error || {}; } catch { /* not JSON: the status says it */ }
    throw new ApiError(response.status, e.code || 'error', e.message || response.statusText || `HTTP ${response.status}`, e.field);
  }
  return response;
}

// A JSON request: `body` (if given) sent as JSON; the answer parsed (text when it is not JSON,
// null when empty). `keepalive` lets the request outlive the page (closing the tab).
export async function api(method, path, body, { keepalive = false } = {}) {
  const text = await (await send(method, path, body, keepalive)).text();
  try { return text ? JSON.parse(text) : null; } catch { return text; }
}

// A GET whose answer is text (a CSV).
export async function apiText(path) {
  return (await send('GET', path)).text();
}

// A GET whose answer is a file (a recording, a PNG).
export async function apiBlob(path) {
  return (await send('GET', path)).blob();
}
