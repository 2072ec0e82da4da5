// The dashboard in a real browser: headless Chromium (Debian's package) driven by
// playwright-core, against a real `trident serve` on a free port. Screenshots of the main states
// go to out/browser/. Exits non-zero on the first failed check.
//
//   node tests/browser/dashboard.test.mjs        (TRIDENT_BIN overrides target/release/trident)

import { spawn } from 'node:child_process';
import { createHash, X509Certificate } from 'node:crypto';
import { mkdirSync, mkdtempSync, existsSync, readFileSync } from 'node:fs';
import { createServer } from 'node:net';
import { tmpdir } from 'node:os';
import { join, dirname } from 'node:path';
import { fileURLToPath } from 'node:url';
import assert from 'node:assert/strict';
import { chromium } from 'playwright-core';

const root = join(dirname(fileURLToPath(import.meta.url)), '..', '..');
const bin = process.env.TRIDENT_BIN || join(root, 'target', 'release', 'trident');
const chromiumPath = process.env.CHROMIUM || '/usr/bin/chromium';
const shots = join(root, 'out', 'browser');
const OPERATOR = 'browser-operator-token';
const VIEWER = 'browser-viewer-token';

for (const [what, path] of [['the trident binary', bin], ['Chromium', chromiumPath]]) {
  if (!existsSync(path)) {
    console.error(`browser tests: ${what} is missing at ${path}`);
    process.exit(1);
  }
}
mkdirSync(shots, { recursive: true });

const freePort = () => new Promise((resolve) => {
  const s = createServer();
  s.listen(0, '127.0.0.1', () => { const { port } = s.address(); s.close(() => resolve(port)); });
});

function startServer(port, runsDir, extra = []) {
  return new Promise((resolve, reject) => {
    const child = spawn(bin, ['serve', '--listen', `127.0.0.1:${port}`, '--runs-dir', runsDir,
      '--operator-token', OPERATOR, '--viewer-token', VIEWER,
      // The simulated drive's watchdog (3 periods) would fault on this machine's stalls.
      '--sim-watchdog-periods', '250', ...extra], { stdio: ['ignore', 'pipe', 'inherit'] });
    let out = '';
    child.stdout.on('data', (d) => {
      out += d;
      if (out.includes('try:')) resolve(child);
    });
    child.on('exit', (code) => reject(new Error(`trident serve exited (${code}): ${out}`)));
  });
}

const stopServer = (child) => new Promise((resolve) => {
  if (child.exitCode !== null) return resolve();
  child.removeAllListeners('exit');
  child.on('exit', () => resolve());
  child.kill('SIGTERM');
});

const sleep = (ms) => new Promise((r) => setTimeout(r, ms));
// A whole-page screenshot from the top (the header is sticky).
async function shot(page, name) {
  await page.evaluate(() => window.scrollTo(0, 0));
  await page.screenshot({ fullPage: true, path: join(shots, name) });
}
let step = 0;
async function check(name, fn) {
  step += 1;
  const started = Date.now();
  await fn();
  console.log(`ok ${step} - ${name} (${Date.now() - started} ms)`);
}

const port = await freePort();
const runsDir = mkdtempSync(join(tmpdir(), 'trident-runs-'));
let server = await startServer(port, runsDir);
const browser = await chromium.launch({
  executablePath: chromiumPath,
  args: ['--headless', '--no-sandbox', '--disable-gpu', '--disable-quic', '--no-first-run',
    '--disable-background-networking', '--disable-component-update', '--disable-sync'],
});
const url = `http://127.0.0.1:${port}/`;
let failed = false;

try {
  const context = await browser.newContext({ viewport: { width: 1600, height: 1000 }, acceptDownloads: true });
  const page = await context.newPage();
  const pageErrors = [];
  page.on('pageerror', (e) => pageErrors.push(e.message));
  const status = page.getByRole('status');
  const button = (name) => page.getByRole('button', { name, exact: true });
  const canvasData = (selector) => page.$eval(selector, (c) => c.toDataURL());

  await check('the page loads without a token and asks for one', async () => {
    await page.goto(url);
    await page.getByLabel('Token').waitFor();
    // Logged out, the E-stop says plainly that it needs a token, and pressing it says so louder.
    const note = page.getByRole('note').filter({ hasText: 'E-stop needs a token' });
    await note.waitFor({ timeout: 3000 });
    await button('E-stop').click();
    await page.locator('#estop-note.urgent').waitFor({ timeout: 3000 });
    await shot(page, '01-login.png');
  });

  await check('the E-stop is in view and red at every size, on hover and on focus; the mode is no second one', async () => {
    for (const [width, height] of [[1440, 900], [1024, 768], [390, 844]]) {
      const p = await browser.newPage({ viewport: { width, height } });
      await p.goto(url);
      const estop = p.getByRole('button', { name: 'E-stop', exact: true });
      for (const scroll of [0, 2000]) {
        await p.evaluate((y) => window.scrollTo(0, y), scroll);
        const box = await estop.boundingBox();
        assert.ok(box && box.x >= 0 && box.y >= 0 && box.x + box.width <= width && box.y + box.height <= height,
          `${width}×${height}, scrolled ${scroll}: the E-stop at ${JSON.stringify(box)}`);
      }
      const red = (c) => { const [r, g, b] = c.match(/\d+/g).map(Number); return r > 150 && g < 90 && b < 90; };
      const background = () => estop.evaluate((e) => getComputedStyle(e).backgroundColor);
      assert.ok(red(await background()), `at rest: ${await background()}`);
      await estop.hover();
      assert.ok(red(await background()), `on hover: ${await background()}`);
      await estop.focus();
      await p.keyboard.press('Shift'); // keyboard focus, so :focus-visible applies
      assert.notEqual(await estop.evaluate((e) => getComputedStyle(e).outlineStyle), 'none', 'no focus ring');
      assert.ok(red(await background()), `on focus: ${await background()}`);
      // The mode badge is a status, not a button, and not a red block even in e-stop.
      const mode = p.getByRole('status');
      await mode.evaluate((e) => { e.className = 'mode estop'; e.textContent = 'estop'; });
      assert.equal(await mode.evaluate((e) => e.tagName), 'DIV');
      assert.ok(!red(await mode.evaluate((e) => getComputedStyle(e).backgroundColor)), 'the mode badge is a red block');
      if (width === 390) await shot(p, '00-phone.png');
      await p.close();
    }
  });

  await check('log in as operator', async () => {
    await page.getByLabel('Token').fill(OPERATOR);
    await button('Log in').click();
    await page.locator('#role', { hasText: 'operator' }).waitFor();
    await status.filter({ hasText: 'disabled' }).waitFor({ timeout: 5000 });
    await page.locator('#connection', { hasText: 'live' }).waitFor({ timeout: 5000 });
    await page.locator('#lease-holder', { hasText: 'dashboard' }).waitFor({ timeout: 5000 });
    assert.equal(await page.locator('#estop-note').isVisible(), false, 'the token note stays after login');
  });

  await check('CT first, so that the switch to NCT is visible', async () => {
    await page.getByLabel('Controller').selectOption('ct');
    await page.getByLabel('Klp').fill('20000');
    await page.getByLabel('Kld').fill('150');
    await button('Apply').click();
    await page.locator('#gains-version', { hasText: '2' }).waitFor({ timeout: 5000 });
  });

  await check('load the paper circle, preview drawn', async () => {
    await page.getByLabel('Trajectory').selectOption('paper-circle');
    await button('Load').click();
    await page.locator('#trajectory-info', { hasText: 'loaded as v1' }).waitFor({ timeout: 5000 });
  });

  await check('start it: running, and the 2D view and the plots change over time', async () => {
    await button('Start').click();
    await status.filter({ hasText: 'running' }).waitFor({ timeout: 5000 });
    const view1 = await canvasData('#mechanism');
    const plot1 = await canvasData('#plot-error canvas');
    await sleep(400);
    const view2 = await canvasData('#mechanism');
    const plot2 = await canvasData('#plot-error canvas');
    assert.notEqual(view1, view2, 'the mechanism view did not change');
    assert.notEqual(plot1, plot2, 'the error plot did not change');
    await shot(page, '02-running-ct.png');
  });

  await check('the drive panel shows each axis in CiA 402 terms while the robot runs', async () => {
    const axes = page.getByRole('table', { name: 'Drive axes' });
    await axes.locator('tbody tr').nth(2).waitFor({ timeout: 3000 });
    await axes.locator('tbody tr', { hasText: 'operation-enabled' }).nth(2).waitFor({ timeout: 3000 });
    const rows = await axes.locator('tbody tr').allInnerTexts();
    assert.equal(rows.length, 3);
    for (const [i, row] of rows.entries()) {
      const cells = row.split('\t');
      assert.equal(cells[0], String(i), row);
      assert.equal(cells[2], 'operation-enabled', row);
      assert.equal(cells[3], '0x0237', row);
      assert.match(cells[4], /^-?\d+\.\d\d$/, row);
      assert.equal(cells[5], '—', row);
    }
    assert.match(await page.locator('#drive-name').innerText(), /simulated/i);
    await page.locator('#drive-panel').screenshot({ path: join(shots, '02b-drive-panel.png') });
  });

  await check('switch to NCT with the paper\'s parameters 1 mid-way; the gains version changes', async () => {
    await page.getByLabel('Controller').selectOption('nct');
    assert.equal(await page.getByLabel('kp', { exact: true }).inputValue(), '2400');
    assert.equal(await page.getByLabel('a1', { exact: true }).inputValue(), '0.7');
    assert.equal(await page.getByLabel('d1', { exact: true }).inputValue(), '0.0003');
    await button('Apply').click();
    await page.locator('#gains-version', { hasText: '3' }).waitFor({ timeout: 5000 });
    await page.locator('#controller-kind', { hasText: 'NCT' }).waitFor({ timeout: 5000 });
    await sleep(300);
    await shot(page, '03-running-nct.png');
  });

  await check('a PNG snapshot downloads', async () => {
    const [download] = await Promise.all([page.waitForEvent('download'), button('Snapshot').click()]);
    const path = join(shots, 'snapshot-from-dashboard.png');
    await download.saveAs(path);
    const bytes = readFileSync(path);
    assert.equal(bytes.subarray(1, 4).toString(), 'PNG');
    assert.ok(bytes.length > 10000, `${bytes.length} bytes`);
  });

  await check('e-stop stops the motion and the status says so', async () => {
    await button('E-stop').click();
    await status.filter({ hasText: 'estop' }).waitFor({ timeout: 3000 });
    const torque = await page.evaluate(async (token) => {
      const r = await fetch('/api/state', { headers: { Authorization: `Bearer ${token}` } });
      return (await r.json()).torque_nm;
    }, OPERATOR);
    assert.deepEqual(torque, [0, 0, 0]);
    // It is in the alarm list, not cleared.
    const alarms = page.getByRole('table', { name: 'alarms' });
    await alarms.locator('tr.active', { hasText: 'e-stop' }).waitFor({ timeout: 3000 });
    await shot(page, '04-estop.png');
  });

  await check('a bad gain (a1 = 2) shows the server\'s error next to the field and changes nothing', async () => {
    const before = await page.locator('#gains-version').textContent();
    await page.getByLabel('a1', { exact: true }).fill('2');
    await button('Apply').click();
    const fieldError = page.locator('.field[data-field="a1"] .error');
    await fieldError.filter({ hasText: 'a1' }).waitFor({ timeout: 3000 });
    assert.match(await fieldError.textContent(), /a1/);
    await sleep(300);
    assert.equal(await page.locator('#gains-version').textContent(), before);
    await shot(page, '05-bad-gain.png');
  });

  await check('reset, jog with the on-screen arrow while held, stop on release', async () => {
    await button('Reset').click();
    await status.filter({ hasText: 'disabled' }).waitFor({ timeout: 3000 });
    // The reset cleared the e-stop's alarm, and the list says by whom.
    await page.getByRole('table', { name: 'alarms' }).locator('tr', { hasText: 'by operator' })
      .filter({ hasText: 'e-stop' }).waitFor({ timeout: 3000 });
    await button('Enable').click();
    await status.filter({ hasText: 'enabled' }).waitFor({ timeout: 3000 });
    const jog = page.getByRole('button', { name: 'Jog +x' });
    const box = await jog.boundingBox();
    await page.mouse.move(box.x + box.width / 2, box.y + box.height / 2);
    await page.mouse.down();
    await status.filter({ hasText: 'jogging' }).waitFor({ timeout: 3000 });
    await sleep(400);
    await page.mouse.up();
    await status.filter({ hasText: 'enabled' }).waitFor({ timeout: 3000 });
  });

  await check('Start after a jog plans the loaded path again from where the robot is; Escape is an e-stop', async () => {
    await button('Start').click();
    await status.filter({ hasText: 'running' }).waitFor({ timeout: 5000 });
    assert.match(await page.locator('#trajectory-info').textContent(), /planned again from here/);
    await page.locator('body').click({ position: { x: 5, y: 990 } });
    await page.keyboard.press('Escape');
    await status.filter({ hasText: 'estop' }).waitFor({ timeout: 3000 });
  });

  await check('recorded runs are listed and two compare side by side', async () => {
    await button('Refresh').click();
    const rows = page.locator('#runs tr');
    await rows.nth(1).waitFor({ timeout: 5000 });
    await page.locator('[data-run]').nth(0).check();
    await page.locator('[data-run]').nth(1).check();
    await button('Compare').click();
    await page.locator('#compare-dialog[open] canvas').first().waitFor({ timeout: 5000 });
    const table = await page.locator('#compare-table').textContent();
    assert.match(table, /RMS x/);
    await shot(page, '06-compare.png');
    await button('Close').click();
  });

  await check('a recorded run downloads as a rerun recording', async () => {
    const [download] = await Promise.all([page.waitForEvent('download'), page.locator('[data-rrd]').first().click()]);
    const path = join(shots, 'run-from-dashboard.rrd');
    await download.saveAs(path);
    const bytes = readFileSync(path);
    assert.equal(bytes.subarray(0, 4).toString(), 'RRF2');
  });

  await check('the page reconnects by itself after the server restarts', async () => {
    await stopServer(server);
    await page.locator('#connection', { hasText: 'reconnecting' }).waitFor({ timeout: 5000 });
    server = await startServer(port, runsDir);
    await page.locator('#connection', { hasText: 'live' }).waitFor({ timeout: 15000 });
    await status.filter({ hasText: 'disabled' }).waitFor({ timeout: 5000 });
  });

  await check('a viewer sees everything but cannot start motion', async () => {
    const viewer = await (await browser.newContext({ viewport: { width: 1600, height: 1000 } })).newPage();
    await viewer.goto(url);
    await viewer.getByLabel('Token').fill(VIEWER);
    await viewer.getByRole('button', { name: 'Log in', exact: true }).click();
    await viewer.locator('#role', { hasText: 'viewer' }).waitFor();
    await viewer.locator('#connection', { hasText: 'live' }).waitFor({ timeout: 5000 });
    const start = viewer.getByRole('button', { name: 'Start', exact: true });
    assert.equal(await start.isDisabled(), true, 'Start is enabled for a viewer');
    assert.match(await start.getAttribute('title'), /operator/);
    assert.equal(await viewer.getByRole('button', { name: 'E-stop', exact: true }).isDisabled(), false);
    await viewer.locator('#viewer-note').waitFor();
    // The server refuses it too, whatever the page does.
    const code = await viewer.evaluate(async (token) => {
      const r = await fetch('/api/motion/start', { method: 'POST', headers: { Authorization: `Bearer ${token}` } });
      return r.status;
    }, VIEWER);
    assert.equal(code, 403);
    await shot(viewer, '07-viewer.png');
  });

  await check('over HTTPS (a self-signed certificate, trusted by its key) the page and its WSS stream work', async () => {
    const tlsPort = await freePort();
    const certFile = join(runsDir, '..', `trident-cert-${tlsPort}.pem`);
    const tlsServer = await startServer(tlsPort, mkdtempSync(join(tmpdir(), 'trident-runs-')),
      ['--tls-self-signed', certFile]);
    try {
      const spki = createHash('sha256')
        .update(new X509Certificate(readFileSync(certFile)).publicKey.export({ type: 'spki', format: 'der' }))
        .digest('base64');
      const secure = await chromium.launch({
        executablePath: chromiumPath,
        args: ['--headless', '--no-sandbox', '--disable-gpu', '--disable-quic', '--no-first-run',
          `--ignore-certificate-errors-spki-list=${spki}`],
      });
      try {
        const p = await (await secure.newContext({ viewport: { width: 1600, height: 1000 } })).newPage();
        const errors = [];
        p.on('pageerror', (e) => errors.push(e.message));
        await p.goto(`https://localhost:${tlsPort}/`);
        assert.equal(new URL(p.url()).protocol, 'https:');
        await p.getByLabel('Token').fill(VIEWER);
        await p.getByRole('button', { name: 'Log in', exact: true }).click();
        await p.locator('#role', { hasText: 'viewer' }).waitFor();
        await p.locator('#connection', { hasText: 'live' }).waitFor({ timeout: 5000 });
        await p.getByRole('status').filter({ hasText: 'disabled' }).waitFor({ timeout: 5000 });
        assert.deepEqual(errors, [], 'the page threw errors over HTTPS');
        await shot(p, '08-https.png');
      } finally {
        await secure.close();
      }
    } finally {
      await stopServer(tlsServer);
    }
  });

  assert.deepEqual(pageErrors, [], 'the page threw errors');
  console.log(`browser tests: all ${step} passed; screenshots in ${shots}`);
} catch (e) {
  failed = true;
  console.error(`not ok ${step + 1}: ${e.stack || e}`);
} finally {
  await browser.close();
  await stopServer(server);
}
process.exit(failed ? 1 : 0);
