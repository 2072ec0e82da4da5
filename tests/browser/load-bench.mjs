// One round of scripts/browser-load-bench: `trident serve` (real-time defaults, or
// --no-realtime) with the dashboard open in headless Chromium while the paper circle runs over
// and over; prints the loop's period error from /api/state.
//
//   node tests/browser/load-bench.mjs SECONDS realtime|no-realtime

import { spawn } from 'node:child_process';
import { mkdtempSync } from 'node:fs';
import { tmpdir } from 'node:os';
import { join, dirname } from 'node:path';
import { fileURLToPath } from 'node:url';
import { chromium } from 'playwright-core';
import { freePort, sleep } from './common.mjs';

const root = join(dirname(fileURLToPath(import.meta.url)), '..', '..');
const bin = process.env.TRIDENT_BIN || join(root, 'target', 'release', 'trident');
const [seconds, mode] = [Number(process.argv[2] || 20), process.argv[3] || 'realtime'];
const OPERATOR = 'bench-operator-token';
const port = await freePort();
const server = await new Promise((resolve, reject) => {
  const child = spawn(bin, ['serve', '--listen', `127.0.0.1:${port}`, '--runs-dir', mkdtempSync(join(tmpdir(), 'trident-bench-')),
    '--operator-token', OPERATOR, '--viewer-token', 'bench-viewer-token', '--foxglove', 'off',
    ...(mode === 'no-realtime' ? ['--no-realtime'] : [])], { stdio: ['ignore', 'pipe', 'ignore'] });
  let out = '';
  child.stdout.on('data', (d) => { out += d; if (out.includes('try:')) resolve(child); });
  child.on('exit', (code) => reject(new Error(`trident serve exited (${code})`)));
});
const api = async (method, path, body, lease) => {
  const headers = { Authorization: `Bearer ${OPERATOR}`, 'Content-Type': 'application/json' };
  if (lease) headers['X-Lease-Id'] = lease;
  const r = await fetch(`http://127.0.0.1:${port}${path}`, { method, headers, body: body ? JSON.stringify(body) : undefined });
  return r.json();
};
const browser = await chromium.launch({
  executablePath: process.env.CHROMIUM || '/usr/bin/chromium',
  args: ['--headless', '--no-sandbox', '--disable-gpu', '--disable-quic', '--no-first-run',
    '--disable-background-networking', '--disable-component-update', '--disable-sync'],
});
try {
  const page = await (await browser.newContext({ viewport: { width: 1440, height: 900 } })).newPage();
  await page.goto(`http://127.0.0.1:${port}/`);
  await page.getByLabel('Token').fill('bench-viewer-token');
  await page.getByRole('button', { name: 'Log in', exact: true }).click();
  const { lease_id: lease } = await api('POST', '/api/lease', { holder: 'bench' });
  await api('POST', '/api/motion/enable', null, lease);
  await sleep(200);
  const started = Date.now();
  while (Date.now() - started < seconds * 1000) {
    const state = await api('GET', '/api/state');
    if (state.mode === 'enabled') {
      await api('POST', '/api/trajectory', { kind: 'paper-circle' }, lease);
      await api('POST', '/api/motion/start', null, lease);
    }
    await sleep(200);
  }
  const { loop } = await api('GET', '/api/state');
  const q = loop.period_error_us;
  console.log(`${mode.padEnd(11)} period error p50 ${q.p50.toFixed(1)} / p99 ${q.p99.toFixed(1)} / p99.9 ${q.p999.toFixed(1)} µs, max ${q.max.toFixed(0)} µs; overruns ${loop.overruns} in ${loop.cycles} cycles`);
} finally {
  await browser.close();
  server.kill('SIGTERM');
}
