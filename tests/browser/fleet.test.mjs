// The fleet page in a real browser: three `trident serve` robots and one `trident fleet` on
// loopback (its Zenoh router on a free port, multicast scouting off), headless Chromium driven
// by playwright-core. Screenshots go to out/browser/. Exits non-zero on the first failed check.
//
//   node tests/browser/fleet.test.mjs        (TRIDENT_BIN overrides target/release/trident)

import { spawn } from 'node:child_process';
import { mkdirSync, mkdtempSync, existsSync, writeFileSync } from 'node:fs';
import { tmpdir } from 'node:os';
import { join, dirname } from 'node:path';
import { fileURLToPath } from 'node:url';
import assert from 'node:assert/strict';
import { chromium } from 'playwright-core';
import { axeCheck, freePort, sleep } from './common.mjs';

const here = dirname(fileURLToPath(import.meta.url));
const root = join(here, '..', '..');
const bin = process.env.TRIDENT_BIN || join(root, 'target', 'release', 'trident');
const chromiumPath = process.env.CHROMIUM || '/usr/bin/chromium';
const shots = join(root, 'out', 'browser');
const OPERATOR = 'fleet-operator-token';
const VIEWER = 'fleet-viewer-token';

for (const [what, path] of [['the trident binary', bin], ['Chromium', chromiumPath]]) {
  if (!existsSync(path)) {
    console.error(`fleet browser tests: ${what} is missing at ${path}`);
    process.exit(1);
  }
}
mkdirSync(shots, { recursive: true });


// Start `bin args…` and resolve once its standard output contains `ready`.
function start(args, ready) {
  return new Promise((resolve, reject) => {
    const child = spawn(bin, args, { stdio: ['ignore', 'pipe', 'inherit'] });
    let out = '';
    child.stdout.on('data', (d) => {
      out += d;
      if (out.includes(ready)) resolve(child);
    });
    child.on('exit', (code) => reject(new Error(`${args[0]} exited (${code}): ${out}`)));
  });
}
const stop = (child, signal = 'SIGTERM') => new Promise((resolve) => {
  if (child.exitCode !== null || child.signalCode !== null) return resolve();
  child.removeAllListeners('exit');
  child.on('exit', () => resolve());
  child.kill(signal);
});

async function robotApi(port, method, path, body, lease) {
  const headers = { Authorization: `Bearer ${OPERATOR}`, 'Content-Type': 'application/json' };
  if (lease) headers['X-Lease-Id'] = lease;
  const r = await fetch(`http://127.0.0.1:${port}${path}`, { method, headers, body: body ? JSON.stringify(body) : undefined });
  const json = await r.json();
  assert.ok(r.ok, `${method} ${path}: ${r.status} ${JSON.stringify(json)}`);
  return json;
}
// Lease (renewing this test's lease on that robot when it holds one), enable, load a five-turn
// circle and start it.
const leases = new Map();
async function startCircle(port) {
  const { lease_id: lease } = await robotApi(port, 'POST', '/api/lease', {}, leases.get(port));
  leases.set(port, lease);
  await robotApi(port, 'POST', '/api/motion/enable', null, lease);
  await sleep(100);
  await robotApi(port, 'POST', '/api/trajectory', { kind: 'circle', center: [0.29, 0.25], start: [0.29, 0.31], speed: 0.5, turns: 5 }, lease);
  await robotApi(port, 'POST', '/api/motion/start', null, lease);
}

let step = 0;
async function check(name, fn) {
  step += 1;
  const started = Date.now();
  await fn();
  console.log(`ok ${step} - fleet: ${name} (${Date.now() - started} ms)`);
}

const work = mkdtempSync(join(tmpdir(), 'trident-fleet-'));
const tokenFile = join(work, 'token');
writeFileSync(tokenFile, `${VIEWER}\n`);
const zenoh = `tcp/127.0.0.1:${await freePort()}`;
const fleetPort = await freePort();
const keyFile = join(work, 'fleet.key');
const fleet = await start(['fleet', '--listen', `127.0.0.1:${fleetPort}`, '--zenoh-listen', zenoh, '--token-file', tokenFile,
  '--key-file', keyFile], 'token:');
const robots = [];
for (const name of ['cell-1', 'cell-2', 'cell-3']) {
  const port = await freePort();
  const child = await start(['serve', '--listen', `127.0.0.1:${port}`, '--runs-dir', join(work, name),
    '--operator-token', OPERATOR, '--viewer-token', VIEWER, '--sim-watchdog-periods', '250',
    '--foxglove', 'off', '--fleet-robot', name, '--fleet-connect', zenoh, '--fleet-key-file', keyFile], 'try:');
  robots.push({ name, port, child });
}
const browser = await chromium.launch({
  executablePath: chromiumPath,
  args: ['--headless', '--no-sandbox', '--disable-gpu', '--disable-quic', '--no-first-run',
    '--disable-background-networking', '--disable-component-update', '--disable-sync'],
});
let failed = false;
try {
  const page = await (await browser.newContext({ viewport: { width: 1440, height: 900 } })).newPage();
  const pageErrors = [];
  page.on('pageerror', (e) => pageErrors.push(e.message));
  const card = (name) => page.getByRole('article', { name });

  await check('the page asks for the token, then shows three cards', async () => {
    await page.goto(`http://127.0.0.1:${fleetPort}/`);
    await axeCheck(page, 'logged out');
    await page.getByLabel('Fleet token').fill(VIEWER);
    await page.getByRole('button', { name: 'Use token', exact: true }).click();
    for (const { name } of robots) await card(name).waitFor({ timeout: 15000 });
    await page.locator('#connection', { hasText: 'live' }).waitFor();
    assert.equal(await page.getByRole('article').count(), 3);
    await page.locator('#robot-count', { hasText: '3' }).waitFor();
  });

  await check('two robots run: their cards show the run, the RMS error and a live sparkline', async () => {
    await startCircle(robots[0].port);
    await startCircle(robots[1].port);
    for (const { name } of robots.slice(0, 2)) {
      const c = card(name);
      await c.getByRole('status', { name: `${name} mode` }).filter({ hasText: 'running' }).waitFor({ timeout: 10000 });
      await c.locator('[data-field="rms"]', { hasText: 'mm' }).waitFor({ timeout: 5000 });
      await page.waitForFunction((n) => {
        const pts = document.querySelector(`#robot-${n} polyline`).getAttribute('points') || '';
        return pts.split(' ').length > 20;
      }, name, { timeout: 10000 });
      const link = await c.getByRole('link', { name: 'Open dashboard' }).getAttribute('href');
      assert.match(link, /^http:\/\/127\.0\.0\.1:\d+\/$/);
    }
    await card('cell-3').getByRole('status', { name: 'cell-3 mode' }).filter({ hasText: 'disabled' }).waitFor();
    await page.screenshot({ fullPage: true, path: join(shots, 'fleet-01-three.png') });
    await axeCheck(page, 'three robots');
  });

  await check('a robot killed loses its card', async () => {
    await stop(robots[2].child, 'SIGKILL');
    await card('cell-3').waitFor({ state: 'detached', timeout: 5000 });
    assert.equal(await page.getByRole('article').count(), 2);
  });

  await check('Stop all stops the two that run, and says who took it', async () => {
    await page.getByRole('button', { name: 'Stop all', exact: true }).click();
    await page.locator('#all-reply', { hasText: 'accepted by' }).waitFor({ timeout: 5000 });
    const text = await page.locator('#all-reply').textContent();
    assert.ok(text.includes('cell-1') && text.includes('cell-2'), text);
    for (const { name } of robots.slice(0, 2)) {
      await card(name).getByRole('status', { name: `${name} mode` }).filter({ hasText: 'enabled' }).waitFor({ timeout: 10000 });
      await card(name).locator('[data-field="reply"]', { hasText: 'stop: accepted' }).waitFor();
    }
    await page.screenshot({ fullPage: true, path: join(shots, 'fleet-02-stopped.png') });
  });

  await check('a card\'s Stop stops that robot only', async () => {
    await startCircle(robots[1].port);
    await card('cell-2').getByRole('status', { name: 'cell-2 mode' }).filter({ hasText: 'running' }).waitFor({ timeout: 10000 });
    await card('cell-2').getByRole('button', { name: 'Stop cell-2', exact: true }).click();
    await card('cell-2').getByRole('status', { name: 'cell-2 mode' }).filter({ hasText: 'enabled' }).waitFor({ timeout: 10000 });
    await card('cell-2').locator('[data-field="reply"]', { hasText: 'stop: accepted' }).waitFor();
  });

  await check('a card\'s E-stop e-stops that robot only; the card names the e-stop as the cause; the badge is no button', async () => {
    await card('cell-1').getByRole('button', { name: 'E-stop cell-1' }).click();
    await card('cell-1').getByRole('status', { name: 'cell-1 mode' }).filter({ hasText: 'estop' }).waitFor({ timeout: 5000 });
    await card('cell-1').locator('[data-field="reply"]', { hasText: 'estop: accepted' }).waitFor();
    await card('cell-1').locator('[data-field="fault"].cause', { hasText: 'e-stop' }).waitFor({ timeout: 3000 });
    await card('cell-2').getByRole('status', { name: 'cell-2 mode' }).filter({ hasText: 'enabled' }).waitFor();
    // The e-stop badge is an outline, not a red block like the card's E-STOP button.
    const looks = await page.evaluate(() => {
      const b = document.querySelector('#robot-cell-1 .badge');
      const e = document.querySelector('#robot-cell-1 button.estop');
      return { badge: getComputedStyle(b).backgroundColor, estop: getComputedStyle(e).backgroundColor };
    });
    assert.notEqual(looks.badge, looks.estop, JSON.stringify(looks));
    assert.match(looks.badge, /rgba\(0, 0, 0, 0\)|transparent/, `the badge is filled: ${looks.badge}`);
    await page.screenshot({ fullPage: true, path: join(shots, 'fleet-03-estop.png') });
    await axeCheck(page, 'after the commands');
  });

  assert.deepEqual(pageErrors, [], 'the page threw errors');
  console.log(`fleet browser tests: all ${step} passed; screenshots in ${shots}`);
} catch (e) {
  failed = true;
  console.error(`not ok ${step + 1}: ${e.stack || e}`);
} finally {
  await browser.close();
  for (const r of robots) await stop(r.child);
  await stop(fleet);
}
process.exit(failed ? 1 : 0);
