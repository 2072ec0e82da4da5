// The dashboard in a real browser: headless Chromium (Debian's package) driven by
// playwright-core, against a real `trident serve` on a free port. Screenshots of the main states
// go to out/browser/. Exits non-zero on the first failed check.
//
//   node tests/browser/dashboard.test.mjs        (TRIDENT_BIN overrides target/release/trident)

import { spawn } from 'node:child_process';
import { createHash, X509Certificate } from 'node:crypto';
import { mkdirSync, mkdtempSync, existsSync, readFileSync } from 'node:fs';
import { tmpdir } from 'node:os';
import { join, dirname } from 'node:path';
import { fileURLToPath } from 'node:url';
import assert from 'node:assert/strict';
import { chromium } from 'playwright-core';
import { axeCheck, freePort, sleep } from './common.mjs';

const root = join(dirname(fileURLToPath(import.meta.url)), '..', '..');
const bin = process.env.TRIDENT_BIN || join(root, 'target', 'release', 'trident');
const chromiumPath = process.env.CHROMIUM || '/usr/bin/chromium';
const shots = join(root, 'out', 'browser');
const OPERATOR = 'browser-operator-token';
const VIEWER = 'browser-viewer-token';
// One average of each frequency response the Bode check measures [s] (two are measured): more
// than the 4 s (four periods of its 1 Hz) of one Welch segment, which a cycle short would fail.
const FRF_DURATION_S = 5;

for (const [what, path] of [['the trident binary', bin], ['Chromium', chromiumPath]]) {
  if (!existsSync(path)) {
    console.error(`browser tests: ${what} is missing at ${path}`);
    process.exit(1);
  }
}
mkdirSync(shots, { recursive: true });


function startServer(port, runsDir, extra = []) {
  return new Promise((resolve, reject) => {
    const child = spawn(bin, ['serve', '--listen', `127.0.0.1:${port}`, '--runs-dir', runsDir,
      '--operator-token', OPERATOR, '--viewer-token', VIEWER,
      // The simulated drive's watchdog (3 periods) would fault on this machine's stalls.
      '--sim-watchdog-periods', '250',
      // Servers started one after another (and one on this machine already): a port each.
      '--foxglove', '127.0.0.1:0', ...extra], { stdio: ['ignore', 'pipe', 'inherit'] });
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

// A whole-page screenshot from the top (the header is sticky).
async function shot(page, name) {
  await page.evaluate(() => window.scrollTo(0, 0));
  await page.screenshot({ fullPage: true, path: join(shots, name) });
}
// The jobs panel against the server's job API (GET /api/jobs, DELETE /api/jobs/{id}): an
// identification started with POST /api/identify (202, the job, its Location) shows a progress
// bar named by its kind, message and percentage; a viewer sees it with Cancel disabled; the
// operator's Cancel ends it as cancelled, listed with the finished jobs. `page` is the
// operator's, holding the lease, the robot enabled and standing still; it is left enabled.
async function jobsPanelCheck(page) {
  const lease = await page.evaluate(() => app.lease);
  const started = await page.evaluate(async ({ token, lease }) => {
    const r = await fetch('/api/jobs/identify', {
      method: 'POST',
      headers: { Authorization: `Bearer ${token}`, 'X-Lease-Id': lease, 'Content-Type': 'application/json' },
      body: JSON.stringify({ speeds_m_s: [0.1, 0.3], radius_m: 0.06, max_acceleration_m_s2: 5 }),
    });
    return { status: r.status, location: r.headers.get('Location'), job: await r.json() };
  }, { token: OPERATOR, lease });
  assert.equal(started.status, 202, JSON.stringify(started.job));
  const { id } = started.job;
  assert.equal(started.location, `/api/jobs/${id}`);
  assert.equal(started.job.kind, 'identify');
  const bar = page.getByRole('progressbar', { name: /^identify: .+, \d+ %$/ });
  await bar.waitFor({ timeout: 3000 });
  assert.equal(await bar.getAttribute('max'), '1');
  const cancel = page.getByRole('button', { name: `Cancel identify ${id}`, exact: true });
  assert.equal(await cancel.isDisabled(), false, 'Cancel is disabled for the operator');
  await axeCheck(page, 'a job running');
  await page.locator('#jobs-panel').screenshot({ path: join(shots, '05c-job-running.png') });
  const viewer = await (await browser.newContext({ viewport: { width: 390, height: 844 } })).newPage();
  await viewer.goto(url);
  await viewer.getByLabel('Token').fill(VIEWER);
  await viewer.getByRole('button', { name: 'Log in', exact: true }).click();
  await viewer.getByRole('tab', { name: /^Jobs/ }).click();
  const viewerCancel = viewer.getByRole('button', { name: `Cancel identify ${id}`, exact: true });
  await viewerCancel.waitFor({ timeout: 5000 });
  assert.equal(await viewerCancel.isDisabled(), true, 'Cancel is enabled for a viewer');
  await axeCheck(viewer, 'a job running, viewer on a phone');
  await viewer.close();
  await cancel.click();
  await page.locator('#jobs-finished li', { hasText: id }).filter({ hasText: 'cancelled' }).waitFor({ timeout: 5000 });
  await bar.waitFor({ state: 'detached', timeout: 3000 });
  const job = await page.evaluate(async ({ token, id }) =>
    (await fetch(`/api/jobs/${id}`, { headers: { Authorization: `Bearer ${token}` } })).json(), { token: OPERATOR, id });
  assert.equal(job.state, 'cancelled', JSON.stringify(job));
  assert.equal(typeof job.finished_unix_ms, 'number', JSON.stringify(job));
  await axeCheck(page, 'a job cancelled');
  // The cancelled identification leaves the robot standing: enabled again for the next checks.
  const mode = page.locator('#mode');
  await page.waitForFunction(() => /^(enabled|disabled)$/.test(document.getElementById('mode').textContent), null, { timeout: 5000 });
  if ((await mode.textContent()) === 'disabled') await page.getByRole('button', { name: 'Enable', exact: true }).click();
  await page.getByRole('status').filter({ hasText: 'enabled' }).waitFor({ timeout: 3000 });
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
  // The station's panels are tabs beside the robot: open one before using its controls.
  const panel = (name, p = page) => p.getByRole('tab', { name: new RegExp(`^${name}`) }).click();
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
    await axeCheck(page, 'logged out');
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
      if (width === 390) {
        // The phone's bar: the mode and the E-stop on top, under 8 % of the height.
        const bar = await p.locator('header.bar').boundingBox();
        assert.ok(bar.height <= 0.08 * height, `the bar takes ${bar.height} px of ${height}`);
        const modeBox = await mode.boundingBox();
        assert.ok(modeBox.y + modeBox.height <= bar.y + bar.height, 'the mode is not in the bar');
        await shot(p, '00-phone.png');
      }
      // Every mode pill's text and its "mode" prefix at 4.5:1 or more against the pill (or the
      // bar behind a transparent one), computed as WCAG does.
      const contrasts = await p.evaluate(() => {
        const rgb = (c) => c.match(/[\d.]+/g).map(Number);
        const lum = ([r, g, b]) => [r, g, b].map((v) => { v /= 255; return v <= 0.03928 ? v / 12.92 : ((v + 0.055) / 1.055) ** 2.4; })
          .reduce((a, v, i) => a + v * [0.2126, 0.7152, 0.0722][i], 0);
        const ratio = (a, b) => { const [x, y] = [lum(a), lum(b)].sort((m, n) => n - m); return (x + 0.05) / (y + 0.05); };
        const el = document.getElementById('mode');
        const bar = rgb(getComputedStyle(document.querySelector('.bar')).backgroundColor);
        const out = {};
        for (const m of ['offline', 'disabled', 'enabling', 'enabled', 'running', 'jogging', 'stopping', 'fault', 'estop']) {
          el.className = `mode ${m}`;
          const bgc = rgb(getComputedStyle(el).backgroundColor);
          const bg = bgc.length === 4 && bgc[3] === 0 ? bar : bgc.slice(0, 3);
          out[m] = [ratio(rgb(getComputedStyle(el).color), bg), ratio(rgb(getComputedStyle(el, '::before').color), bg)];
        }
        return out;
      });
      for (const [m, [text, prefix]] of Object.entries(contrasts)) {
        assert.ok(text >= 4.5 && prefix >= 4.5, `mode ${m}: text ${text.toFixed(2)}:1, prefix ${prefix.toFixed(2)}:1`);
      }
      await p.close();
    }
  });

  await check('log in as operator with a name: the lease shows it', async () => {
    await page.getByLabel('Token').fill(OPERATOR);
    await page.getByLabel('Your name').fill('Ada');
    await button('Log in').click();
    await page.locator('#role', { hasText: 'operator' }).waitFor();
    await status.filter({ hasText: 'disabled' }).waitFor({ timeout: 5000 });
    await page.locator('#connection', { hasText: 'live' }).waitFor({ timeout: 5000 });
    await page.locator('#lease-holder', { hasText: 'Ada (you)' }).waitFor({ timeout: 5000 });
    assert.equal(await page.locator('#estop-note').isVisible(), false, 'the token note stays after login');
    await axeCheck(page, 'operator');
  });

  await check('the jobs panel polls quietly: no job, no error (a server without the job route answers 404)', async () => {
    await panel('Jobs');
    const polls = [];
    const onRequest = (r) => { if (new URL(r.url()).pathname === '/api/jobs') polls.push(Date.now()); };
    page.on('request', onRequest);
    await sleep(2500);
    page.off('request', onRequest);
    assert.ok(polls.length >= 2, `GET /api/jobs ${polls.length} times in 2.5 s`);
    await page.locator('#jobs-none').waitFor({ timeout: 1000 });
    assert.equal(await page.locator('#jobs-error').textContent(), '', 'the jobs panel shows an error');
    assert.equal(await page.locator('#jobs-panel').getByRole('progressbar').count(), 0);
  });

  await check('layouts: 1024×768 shows the motion controls unscrolled; 390×844 is a phone layout; dark mode', async () => {
    const login = async (p) => {
      await p.goto(url);
      await p.getByLabel('Token').fill(VIEWER);
      await p.getByRole('button', { name: 'Log in', exact: true }).click();
      await p.locator('#connection', { hasText: 'live' }).waitFor({ timeout: 5000 });
    };
    const inView = async (p, locator, width, height) => {
      const b = await locator.boundingBox();
      return b && b.x >= 0 && b.y >= 0 && b.x + b.width <= width && b.y + b.height <= height;
    };
    const small = await browser.newPage({ viewport: { width: 1024, height: 768 } });
    await login(small);
    for (const name of ['Enable', 'Start', 'Stop', 'Reset', 'Jog +x']) {
      assert.ok(await inView(small, small.getByRole('button', { name, exact: true }), 1024, 768), `${name} not in view at 1024×768`);
    }
    await small.locator('#plot-error .uplot').waitFor();
    // Plots follow a window resize (they kept their first width and covered the side panel).
    await small.setViewportSize({ width: 900, height: 768 });
    await sleep(300);
    const fits = await small.evaluate(() => [...document.querySelectorAll('.plots .plot')].every((p) => {
      const u = p.querySelector('.uplot');
      return u && u.getBoundingClientRect().right <= p.getBoundingClientRect().right + 1;
    }));
    assert.ok(fits, 'a plot is wider than its box after the resize');
    await small.close();

    const phone = await browser.newPage({ viewport: { width: 390, height: 844 } });
    await phone.goto(url);
    const token = await phone.getByLabel('Token').boundingBox();
    assert.ok(token.y < 260, `the token field at y = ${token.y}`);
    await login(phone);
    assert.ok(await phone.evaluate(() => document.documentElement.scrollWidth <= 390), 'the phone page scrolls sideways');
    const top = (sel) => phone.locator(sel).evaluate((e) => e.getBoundingClientRect().top);
    assert.ok(await top('#motion') < await top('.plots-panel'), 'the plots come before the motion controls');
    assert.ok(await top('#motion') < await top('.canvas-panel'), 'the mechanism comes before the motion controls');
    await phone.locator('#view-readout', { hasText: 'mm' }).waitFor({ timeout: 5000 });
    const inset = await phone.evaluate(() => window.tridentView && window.tridentView.inset);
    assert.ok(inset && inset.clearance > 0, `the error inset covers a chain on a phone: ${JSON.stringify(inset)}`);
    await axeCheck(phone, 'viewer on a phone');
    await shot(phone, '00b-phone-viewer.png');
    await phone.close();

    const dark = await (await browser.newContext({ viewport: { width: 1440, height: 900 }, colorScheme: 'dark' })).newPage();
    await login(dark);
    const bg = await dark.evaluate(() => getComputedStyle(document.body).backgroundColor);
    const [r, g, b] = bg.match(/\d+/g).map(Number);
    assert.ok(r + g + b < 150, `dark mode background ${bg}`);
    const canvasBg = await dark.evaluate(() => getComputedStyle(document.getElementById('mechanism')).backgroundColor);
    assert.ok(canvasBg.match(/\d+/g).slice(0, 3).map(Number).reduce((a, x) => a + x) < 150, `canvas ${canvasBg}`);
    await axeCheck(dark, 'dark mode');
    await shot(dark, '00c-dark.png');
    await dark.close();
  });

  await check('the station at 1280×800: the mechanism and every plot stay in view with a gain field focused, after Preview, and with the newest alarm in view', async () => {
    // Issue 33: the controls pushed the view entirely off screen.
    const p = await (await browser.newContext({ viewport: { width: 1280, height: 800 } })).newPage();
    await p.goto(url);
    await p.getByLabel('Token').fill(OPERATOR);
    await p.getByLabel('Your name').fill('Layout check');
    await p.getByRole('button', { name: 'Log in', exact: true }).click();
    await p.locator('#connection', { hasText: 'live' }).waitFor({ timeout: 5000 });
    await p.locator('#plot-error .uplot').waitFor();
    const header = (await p.locator('header.bar').boundingBox()).height;
    // The share of a box inside the viewport and below the header.
    const visible = async (sel) => p.locator(sel).evaluate((e, top) => {
      const r = e.getBoundingClientRect();
      const w = Math.max(0, Math.min(r.right, innerWidth) - Math.max(r.left, 0));
      const h = Math.max(0, Math.min(r.bottom, innerHeight) - Math.max(r.top, top));
      return (w * h) / (r.width * r.height);
    }, header);
    const boxes = ['#mechanism', '#plot-error', '#plot-torque', '#plot-v', '#plot-period'];
    const assertInView = async (when) => {
      await sleep(300);
      for (const sel of boxes) {
        const share = await visible(sel);
        assert.ok(share >= 0.5, `${when}: ${(share * 100).toFixed(0)} % of ${sel} in view`);
      }
    };
    await panel('Gains', p);
    await p.getByLabel(/^kp/).focus();
    await assertInView('a gain field focused');
    await shot(p, '09a-station-gain.png');
    await panel('Trajectory', p);
    await p.getByRole('button', { name: 'Preview', exact: true }).click();
    await p.locator('#trajectory-info', { hasText: /\S/ }).waitFor({ timeout: 5000 });
    await assertInView('after Preview');
    await shot(p, '09b-station-preview.png');
    await panel('Alarms', p);
    const newest = p.locator('#alarms tr').first();
    if (await newest.count()) await newest.scrollIntoViewIfNeeded();
    await assertInView('the newest alarm in view');
    await panel('Runs', p);
    await p.getByRole('button', { name: 'Wide', exact: true }).first().click();
    await assertInView('a table made wide');
    await shot(p, '09c-station-wide.png');
    await p.getByRole('button', { name: 'Narrow', exact: true }).first().click();
    await axeCheck(p, 'the station at 1280×800');
    // The tabs follow the ARIA pattern: arrow keys move between them.
    await p.getByRole('tab', { name: /^Runs/ }).focus();
    await p.keyboard.press('ArrowRight');
    assert.equal(await p.getByRole('tab', { name: /^Alarms/ }).getAttribute('aria-selected'), 'true');
    await p.close();
  });

  await check('holding the lease, Take control is hidden and a press of it keeps the lease (it locked the tab out)', async () => {
    // Issue 33: pressed while holding, the tab threw its lease id away and every lease command,
    // Disable included, was refused as held by the operator's own name.
    await page.locator('#lease-release').waitFor({ timeout: 5000 });
    assert.equal(await page.locator('#lease-take').isVisible(), false, 'Take control shown while holding the lease');
    const before = await page.evaluate(() => app.lease);
    assert.ok(before, 'no lease after login');
    await page.evaluate(() => document.getElementById('lease-take').click());
    await sleep(300);
    assert.equal(await page.evaluate(() => app.lease), before, 'Take control threw the lease away');
    await button('Disable').click();
    await sleep(300);
    assert.equal(await page.locator('#motion-error').textContent(), '', 'Disable refused after Take control');
    await button('Release control').click();
    await page.locator('#lease-holder', { hasText: 'free' }).waitFor({ timeout: 5000 });
    assert.equal(await page.locator('#session-error').textContent(), '');
    await button('Take control').click();
    await page.locator('#lease-holder', { hasText: 'Ada (you)' }).waitFor({ timeout: 5000 });
  });

  await check('CT first, so that the switch to NCT is visible', async () => {
    await panel('Gains');
    await page.getByLabel('Controller').selectOption('ct');
    await page.getByLabel('Klp').fill('20000');
    await page.getByLabel('Kld').fill('150');
    await button('Apply').click();
    await page.locator('#gains-version', { hasText: '2' }).waitFor({ timeout: 5000 });
  });

  await check('load the paper circle, preview drawn', async () => {
    await panel('Trajectory');
    await page.getByRole('combobox', { name: 'Trajectory' }).selectOption('paper-circle');
    await button('Load').click();
    await page.locator('#trajectory-info', { hasText: 'loaded as v1' }).waitFor({ timeout: 5000 });
  });

  await check('start it: running, and the 2D view and the plots change over time', async () => {
    await button('Start').click();
    await status.filter({ hasText: 'running' }).waitFor({ timeout: 5000 });
    await axeCheck(page, 'running');
    const view1 = await canvasData('#mechanism');
    const plot1 = await canvasData('#plot-error canvas');
    await sleep(400);
    const view2 = await canvasData('#mechanism');
    const plot2 = await canvasData('#plot-error canvas');
    assert.notEqual(view1, view2, 'the mechanism view did not change');
    assert.notEqual(plot1, plot2, 'the error plot did not change');
    const inset = await page.evaluate(() => window.tridentView.inset);
    assert.ok(inset.clearance > 0, `the error inset covers a chain: ${JSON.stringify(inset)}`);
    // The text alternative of the views says the mode, where the arm is and the error.
    // (Written every 2 s: the paper circle may have ended by then.)
    await page.waitForFunction(() => /^Mode (running|stopping|enabled);/.test(document.getElementById('view-summary').textContent),
      null, { timeout: 5000 });
    assert.match(await page.locator('#view-summary').textContent(),
      /^Mode (running|stopping|enabled); end-effector at x [\d.]+ mm, y [\d.]+ mm; tracking error \d+ µm/);
    assert.equal(await page.locator('#mechanism').getAttribute('aria-describedby'), 'view-summary');
    await shot(page, '02-running-ct.png');
  });

  await check('the drive panel shows each axis in CiA 402 terms while the robot runs', async () => {
    await panel('Drive');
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
    // The safety limits in effect, beside the axes.
    const limits = await page.locator('#limits dt').allInnerTexts();
    assert.ok(limits.length >= 8 && limits.some((l) => /following error/.test(l)), `limits: ${limits}`);
    await page.locator('#drive-panel').screenshot({ path: join(shots, '02b-drive-panel.png') });
  });

  await check('switch to NCT with the paper\'s parameters 1 mid-way; the gains version changes', async () => {
    await panel('Gains');
    await page.getByLabel('Controller').selectOption('nct');
    assert.equal(await page.getByLabel(/^kp /).inputValue(), '2400');
    assert.equal(await page.getByLabel(/^a1 /).inputValue(), '0.7');
    assert.equal(await page.getByLabel(/^d1 /).inputValue(), '0.0003');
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
    await panel('Alarms');
    const alarms = page.getByRole('table', { name: 'alarms' });
    await alarms.locator('tr.active', { hasText: 'e-stop' }).waitFor({ timeout: 3000 });
    await axeCheck(page, 'e-stop');
    await shot(page, '04-estop.png');
  });

  await check('plots: drag zooms and holds the window, hover shows values, double-click follows again', async () => {
    const over = page.locator('#plot-error .u-over');
    const box = await over.boundingBox();
    const range = () => page.evaluate(() => [app.plots.error.scales.x.min, app.plots.error.scales.x.max]);
    const [a, b] = await range();
    await page.mouse.move(box.x + box.width * 0.3, box.y + box.height / 2);
    await page.mouse.down();
    await page.mouse.move(box.x + box.width * 0.6, box.y + box.height / 2, { steps: 5 });
    await page.mouse.up();
    await sleep(300);
    const [za, zb] = await range();
    assert.ok(zb - za < 0.6 * (b - a), `not zoomed: ${a}–${b} → ${za}–${zb}`);
    await sleep(300);
    assert.deepEqual(await range(), [za, zb], 'the zoomed window moved with the live data');
    await page.mouse.move(box.x + box.width * 0.45, box.y + box.height / 2);
    await sleep(100);
    const legend = await page.locator('#plot-error .u-legend').innerText();
    assert.match(legend, /ex:?\s*-?\d/, `no value on hover: ${legend}`);
    await page.mouse.dblclick(box.x + box.width * 0.45, box.y + box.height / 2);
    await sleep(400);
    assert.equal(await page.evaluate(() => app.plotsFrozen), false);
    const [fa, fb] = await range();
    assert.ok(fb - fa > 0.8 * (b - a), `not following again: ${fa}–${fb}`);
  });

  await check('loop health turns amber and red past its thresholds', async () => {
    const classes = await page.evaluate(() => {
      app.overrunHistory = [];
      const out = [];
      for (const [p99, overruns] of [[50, 0], [400, 0], [1500, 0]]) {
        showLoopHealth({ period_error_us: { p99 }, overruns });
        out.push($('loop-p99-box').className);
      }
      showLoopHealth({ period_error_us: { p99: 10 }, overruns: 3 });
      out.push($('loop-overruns-box').className);
      showLoopHealth({ period_error_us: { p99: 10 }, overruns: 30 });
      out.push($('loop-overruns-box').className);
      return out;
    });
    assert.deepEqual(classes.map((c) => c.replace('health', '').trim()), ['', 'warn', 'bad', 'warn', 'bad']);
  });

  await check('an empty gain is refused next to its field (linked for screen readers) and never sent', async () => {
    await panel('Gains');
    const before = await page.locator('#gains-version').textContent();
    const kp = page.getByLabel(/^kp /);
    await kp.fill('');
    await button('Apply').click();
    const error = page.locator('#gain-kp-error');
    await error.filter({ hasText: 'enter a number' }).waitFor({ timeout: 2000 });
    assert.equal(await kp.getAttribute('aria-invalid'), 'true');
    assert.match(await kp.getAttribute('aria-describedby'), /gain-kp-error/);
    await sleep(300);
    assert.equal(await page.locator('#gains-version').textContent(), before);
    // The server refuses a zero gain whatever the page does.
    const code = await page.evaluate(async ({ token, lease }) => {
      const r = await fetch('/api/controller', { method: 'PUT', headers: { Authorization: `Bearer ${token}`, 'X-Lease-Id': lease, 'Content-Type': 'application/json' },
        body: JSON.stringify({ kind: 'nct', gains: { kp: 0, kd: 240, d1: 0.0003, d2: 0.003, a1: 0.7, a2: 1.1 } }) });
      return r.status;
    }, { token: OPERATOR, lease: await page.evaluate(() => app.lease) });
    assert.equal(code, 422);
    await page.getByLabel('Controller').selectOption('nct');
    await button('Defaults').click();
  });

  await check('a gain changed by more than 2× asks first; Cancel applies nothing', async () => {
    const before = await page.locator('#gains-version').textContent();
    await page.getByLabel(/^kp /).fill('9000');
    await button('Apply').click();
    const dialog = page.getByRole('dialog', { name: 'Large gain change' });
    await dialog.waitFor({ timeout: 2000 });
    assert.match(await dialog.innerText(), /kp 2400 → 9000/);
    // In e-stop the dialog does not speak of a running loop.
    assert.doesNotMatch(await dialog.innerText(), /running loop/);
    await axeCheck(page, 'confirmation dialog');
    await dialog.getByRole('button', { name: 'Cancel' }).click();
    await page.locator('#controller-error', { hasText: 'not confirmed' }).waitFor({ timeout: 2000 });
    assert.equal(await page.locator('#gains-version').textContent(), before);
    await button('Defaults').click();
  });

  await check('a gain outside its bounds (a1 = 2) is refused at the field, before any confirmation, and changes nothing', async () => {
    // Issue 33: it opened the "Large gain change" dialog (in e-stop too) instead.
    const before = await page.locator('#gains-version').textContent();
    const a1 = page.getByLabel(/^a1/);
    await a1.fill('2');
    await button('Apply').click();
    const fieldError = page.locator('#gain-a1-error');
    await fieldError.filter({ hasText: 'a1 must lie in 0.5–1' }).waitFor({ timeout: 3000 });
    assert.equal(await page.getByRole('dialog', { name: 'Large gain change' }).count(), 0, 'the dialog opened for an invalid value');
    assert.equal(await a1.getAttribute('aria-invalid'), 'true');
    assert.match(await a1.getAttribute('aria-describedby'), /gain-a1-error/);
    await sleep(300);
    assert.equal(await page.locator('#gains-version').textContent(), before);
    await shot(page, '05-bad-gain.png');
    // The next success clears the mark.
    await button('Defaults').click();
    await button('Apply').click();
    await page.locator('#gains-version', { hasText: String(Number(before) + 1) }).waitFor({ timeout: 5000 });
    assert.equal(await page.locator('[aria-invalid="true"]').count(), 0);
  });

  await check('gains as parameters: units, the default, a marker where a field differs, history with revert, save and load as a file', async () => {
    const kp = page.getByLabel(/^kp/);
    assert.match(await page.locator('label[for="gain-kp"]').innerText(), /kp \[s⁻²\]/);
    assert.match(await page.locator('label[for="gain-d1"]').innerText(), /d1 \[m\]/);
    assert.match(await page.locator('#gain-kp-range').innerText(), /range .* · default 2400/);
    await kp.fill('2500');
    await page.locator('.field[data-field="kp"].changed').waitFor({ timeout: 2000 });
    assert.match(await page.locator('#gain-kp-changed').innerText(), /in effect: 2400/);
    assert.equal(await page.locator('.field.changed').count(), 1);
    // Save writes the fields as the body PUT /api/controller takes; Load puts a file back.
    const [saved] = await Promise.all([page.waitForEvent('download'), button('Save…').click()]);
    const savedPath = join(shots, 'gains-saved.json');
    await saved.saveAs(savedPath);
    const body = JSON.parse(readFileSync(savedPath, 'utf8'));
    assert.equal(body.kind, 'nct');
    assert.equal(body.gains.kp, 2500);
    await button('Defaults').click();
    assert.equal(await page.locator('.field.changed').count(), 0);
    await page.locator('#gains-file').setInputFiles(savedPath);
    await page.locator('.field[data-field="kp"].changed').waitFor({ timeout: 2000 });
    assert.equal(await kp.inputValue(), '2500');
    // The history lists the versions that ran; Revert puts one back in the fields.
    const ctRow = page.locator('#gains-history tr').filter({ has: page.locator('td:nth-child(2)', { hasText: /^CT$/ }) }).first();
    await ctRow.waitFor({ timeout: 5000 });
    assert.match(await ctRow.innerText(), /Klp 20000/);
    await ctRow.getByRole('button', { name: /^Revert/ }).click();
    assert.equal(await page.getByLabel('Controller').inputValue(), 'ct');
    assert.equal(await page.getByLabel(/^Klp/).inputValue(), '20000');
    await page.locator('#gains-panel, #controller-panel').first().screenshot({ path: join(shots, '05b-gains.png') });
    await page.getByLabel('Controller').selectOption('nct');
    await button('Defaults').click();
  });

  await check('reset, jog with the on-screen arrow while held, stop on release', async () => {
    await button('Reset').click();
    await status.filter({ hasText: 'disabled' }).waitFor({ timeout: 3000 });
    // The reset cleared the e-stop's alarm, and the list says by whom.
    await panel('Alarms');
    await page.getByRole('table', { name: 'alarms' }).locator('tr:not(.details)', { hasText: 'by Ada' })
      .filter({ hasText: 'e-stop' }).waitFor({ timeout: 3000 });
    await button('Enable').click();
    await status.filter({ hasText: 'enabled' }).waitFor({ timeout: 3000 });
    await axeCheck(page, 'enabled');
    const jog = page.getByRole('button', { name: 'Jog +x' });
    const box = await jog.boundingBox();
    await page.mouse.move(box.x + box.width / 2, box.y + box.height / 2);
    await page.mouse.down();
    await status.filter({ hasText: 'jogging' }).waitFor({ timeout: 3000 });
    await sleep(400);
    await page.mouse.up();
    await status.filter({ hasText: 'enabled' }).waitFor({ timeout: 3000 });
  });

  await check('Start after a jog plans the loaded path again from where the robot is; Escape is an e-stop, but not in a dialog or a field', async () => {
    await button('Start').click();
    await status.filter({ hasText: 'running' }).waitFor({ timeout: 5000 });
    assert.match(await page.locator('#trajectory-info').textContent(), /planned again from here/);
    await status.filter({ hasText: 'enabled' }).waitFor({ timeout: 10000 });
    // Eight turns of a circle (8 s): time to change a gain and press keys while it runs.
    await panel('Trajectory');
    await page.getByRole('combobox', { name: 'Trajectory' }).selectOption('circle');
    assert.equal(await page.getByLabel('turns').inputValue(), '8');
    await button('Load').click();
    await page.locator('#trajectory-info', { hasText: 'loaded as' }).waitFor({ timeout: 5000 });
    await button('Start').click();
    await status.filter({ hasText: 'running' }).waitFor({ timeout: 5000 });
    // Issue 33: Escape in the "Large gain change" dialog e-stopped a running robot and left
    // the dialog open; Escape in a text field e-stopped too.
    await panel('Gains');
    await page.getByLabel(/^kp/).fill('9000');
    await button('Apply').click();
    const dialog = page.getByRole('dialog', { name: 'Large gain change' });
    await dialog.waitFor({ timeout: 2000 });
    assert.match(await dialog.innerText(), /Apply them to the running loop\?/);
    await page.keyboard.press('Escape');
    await dialog.waitFor({ state: 'hidden', timeout: 2000 });
    await page.locator('#controller-error', { hasText: 'not confirmed' }).waitFor({ timeout: 2000 });
    await sleep(200);
    assert.equal(await page.evaluate(() => app.latest.mode), 'running', 'Escape in the dialog e-stopped the robot');
    await page.getByLabel(/^kp/).focus();
    await page.keyboard.press('Escape');
    await page.getByLabel('jog speed [m/s]').focus();
    await page.keyboard.press('Escape');
    await page.getByLabel('Controller').focus();
    await page.keyboard.press('Escape');
    await sleep(200);
    assert.equal(await page.evaluate(() => app.latest.mode), 'running', 'Escape in a field e-stopped the robot');
    await button('Defaults').click();
    await page.locator('body').click({ position: { x: 5, y: 790 } });
    await page.keyboard.press('Escape');
    await status.filter({ hasText: 'estop' }).waitFor({ timeout: 3000 });
  });

  await check('Start loads a selected trajectory and starts it in one press; a refused one never enables the robot', async () => {
    await panel('Trajectory');
    await button('Reset').click();
    await status.filter({ hasText: 'disabled' }).waitFor({ timeout: 3000 });
    await page.getByRole('combobox', { name: 'Trajectory' }).selectOption('line');
    await page.getByLabel('to x [m]').fill('5');
    await button('Start').click();
    await page.locator('#trajectory-error, .field[data-field="to"] .error').filter({ hasText: /\S/ }).first().waitFor({ timeout: 3000 });
    await page.locator('#motion-error', { hasText: 'not started' }).waitFor({ timeout: 3000 });
    await sleep(300);
    assert.equal(await page.evaluate(() => app.latest.mode), 'disabled', 'a refused path enabled the robot');
    await page.getByLabel('to x [m]').fill('0.33');
    await button('Start').click();
    await status.filter({ hasText: 'running' }).waitFor({ timeout: 5000 });
    assert.match(await page.locator('#trajectory-info').textContent(), /loaded by Start/);
    await button('Stop').click();
    await status.filter({ hasText: 'enabled' }).waitFor({ timeout: 5000 });
  });

  await check('a following-error fault: the alarm in engineering terms, axe clean, reset', async () => {
    // CT with gains far too soft for the paper circle: the error passes the following-error
    // limit and the loop stops on it.
    await panel('Gains');
    await page.getByLabel('Controller').selectOption('ct');
    await page.getByLabel(/^Klp/).fill('1');
    await page.getByLabel(/^Kld/).fill('1');
    // Another law than the one in effect: applied without the 2× question.
    await button('Apply').click();
    await page.locator('#controller-kind', { hasText: /^CT$/ }).waitFor({ timeout: 5000 });
    await panel('Trajectory');
    await page.getByRole('combobox', { name: 'Trajectory' }).selectOption('paper-circle');
    await button('Start').click();
    await status.filter({ hasText: 'fault' }).waitFor({ timeout: 10000 });
    // The run's end in a note: how, its RMS error and peak torque.
    await page.locator('.toast.bad', { hasText: /Run ended — fault: following-error: RMS error x\/y \d+\/\d+ µm, peak torque [\d.]+ N·m/ })
      .waitFor({ timeout: 3000 });
    await panel('Alarms');
    const row = page.locator('#alarms tr.active', { hasText: 'following' }).first();
    await row.waitFor({ timeout: 5000 });
    assert.match(await row.innerText(), /mm/, 'the alarm gives no value in mm');
    await row.getByRole('button', { name: /^Details/ }).click();
    await page.locator('#alarms tr.details:not([hidden])', { hasText: 'what to do' }).waitFor({ timeout: 2000 });
    await axeCheck(page, 'following-error fault');
    await shot(page, '04b-following-error.png');
    // The flight recorder kept the seconds around the fault: the alarm's Scope link opens them in
    // the Scope tab (the link comes once the window after the fault is recorded).
    const scopeLink = row.getByRole('button', { name: /^Scope capture \S+ of alarm \d+$/ });
    await scopeLink.waitFor({ timeout: 10000 });
    const flight = (await scopeLink.getAttribute('aria-label')).split(' ')[2];
    await scopeLink.click();
    assert.equal(await page.getByRole('tab', { name: /^Scope/ }).getAttribute('aria-selected'), 'true');
    await page.locator('#scope-title', { hasText: `${flight} · flight recorder` }).waitFor({ timeout: 3000 });
    await page.locator('#scope-state', { hasText: /^done/ }).waitFor({ timeout: 10000 });
    await page.waitForFunction((id) => window.tridentScope && window.tridentScope.id === id && window.tridentScope.rows > 0
      && window.tridentScope.drawn.position && window.tridentScope.drawn.position.instant != null, flight, { timeout: 5000 });
    assert.match(await page.locator('#scope-about').innerText(), /^Trigger .*fault/);
    assert.equal(await page.getByRole('button', { name: 'Re-arm', exact: true }).isDisabled(), true, 'a flight recorder capture offers Re-arm');
    await axeCheck(page, 'the flight recorder\'s capture of the fault');
    // The fault is a moment of a long window: the wheel zooms every plot's time around it.
    await page.setViewportSize({ width: 1600, height: 2400 });
    const flightOver = page.locator('#scope-plots .u-over').first();
    const [from, to] = await page.evaluate(() => window.tridentScope.span);
    const overBox = await flightOver.boundingBox();
    await page.mouse.move(overBox.x + overBox.width * (0 - from) / (to - from), overBox.y + overBox.height / 2);
    for (let i = 0; i < 8; i += 1) await page.mouse.wheel(0, -100);
    await page.waitForFunction(() => window.tridentScope.zoom && window.tridentScope.zoom[1] - window.tridentScope.zoom[0] < 4000, null, { timeout: 3000 });
    await page.locator('#scope-panel').screenshot({ path: join(shots, '04c-flight-recorder.png') });
    await button('Whole window').click();
    await page.waitForFunction(() => window.tridentScope.zoom === null, null, { timeout: 2000 });
    await page.setViewportSize({ width: 1600, height: 1000 });
    await button('Reset').click();
    await status.filter({ hasText: 'disabled' }).waitFor({ timeout: 5000 });
    await panel('Gains');
    await page.getByLabel('Controller').selectOption('nct');
    await button('Defaults').click();
    await button('Apply').click();
    await page.locator('#controller-kind', { hasText: 'NCT' }).waitFor({ timeout: 5000 });
    await button('Enable').click();
    await status.filter({ hasText: 'enabled' }).waitFor({ timeout: 3000 });
  });

  await check('keyboard: arrows jog only with the view or the pad focused; Space held on a jog button jogs; jogging into the edge says so', async () => {
    await page.locator('body').click({ position: { x: 5, y: 990 } });
    await page.keyboard.down('ArrowRight');
    await sleep(400);
    assert.equal(await page.evaluate(() => app.latest.mode), 'enabled', 'an arrow key jogged with the page focused');
    await page.keyboard.up('ArrowRight');
    // Space held on a jog button.
    await page.getByRole('button', { name: 'Jog −x' }).focus();
    await page.keyboard.down(' ');
    await status.filter({ hasText: 'jogging' }).waitFor({ timeout: 3000 });
    await sleep(300);
    await page.keyboard.up(' ');
    await status.filter({ hasText: 'enabled' }).waitFor({ timeout: 3000 });
    // An arrow with the mechanism view focused, at the jog limit (the field clamps and says so),
    // until the workspace edge stops it.
    await page.getByLabel('jog speed [m/s]').fill('1');
    await page.locator('#mechanism').focus();
    await page.keyboard.down('ArrowRight');
    await status.filter({ hasText: 'jogging' }).waitFor({ timeout: 3000 });
    await page.locator('#jog-speed-error', { hasText: 'clamped to 0.25 m/s' }).waitFor({ timeout: 2000 });
    await page.locator('#jog-note', { hasText: 'workspace edge' }).waitFor({ timeout: 8000 });
    await page.keyboard.up('ArrowRight');
    await status.filter({ hasText: 'enabled' }).waitFor({ timeout: 3000 });
    await page.getByLabel('jog speed [m/s]').fill('0.02');
  });

  await check('the jobs panel shows an identification\'s progress, and Cancel ends it as cancelled', async () => {
    await panel('Jobs');
    await jobsPanelCheck(page);
  });

  await check('the model panel: Identify dynamics shows its progress, the result as a table with units, Apply asks first and makes v2, Revert goes back to v1', async () => {
    await panel('Model');
    const model = page.locator('#model-panel');
    await page.locator('#model-version').filter({ hasText: 'v1' }).waitFor({ timeout: 3000 });
    assert.match(await model.textContent(), /about 20 s/);
    await model.getByRole('button', { name: 'Identify dynamics', exact: true }).click();
    const bar = model.getByRole('progressbar', { name: /^dynamics identification j\d+: .+, \d+ %$/ });
    await bar.waitFor({ timeout: 10000 }).catch(async (e) => {
      throw new Error(`${e.message}; the panel says: ${await page.locator('#model-error').textContent()} ${await page.locator('#model-job-outcome').textContent()}; mode ${await page.locator('#mode').textContent()}`);
    });
    await axeCheck(page, 'a dynamics identification running');
    const table = page.getByRole('table', { name: 'Identified parameters' });
    await table.waitFor({ timeout: 60000 });
    await bar.waitFor({ state: 'detached', timeout: 3000 });
    const rows = table.locator('tbody tr');
    assert.equal(await rows.count(), 13);
    const alpha = await rows.first().textContent();
    assert.match(alpha, /α chain 1.*±.*kg·m²/, alpha);
    assert.match(await table.locator('tbody').textContent(), /N·m·s\/rad/);
    await axeCheck(page, 'a dynamics identification done');
    await page.locator('#model-panel').screenshot({ path: join(shots, '05d-model-identified.png') });
    // Apply asks first; Cancel applies nothing.
    await model.getByRole('button', { name: 'Apply', exact: true }).click();
    const dialog = page.getByRole('dialog', { name: 'Apply the identified model' });
    await dialog.waitFor({ timeout: 2000 });
    await dialog.getByRole('button', { name: 'Cancel' }).click();
    await sleep(300);
    assert.equal(await page.locator('#model-version').textContent(), 'v1', 'applied without confirmation');
    await model.getByRole('button', { name: 'Apply', exact: true }).click();
    await dialog.getByRole('button', { name: 'Apply the model' }).click();
    await page.locator('#model-version').filter({ hasText: 'v2' }).waitFor({ timeout: 5000 });
    const history = page.getByRole('table', { name: 'Model history' });
    await history.locator('tbody tr').nth(1).waitFor({ timeout: 3000 });
    const revert = history.getByRole('button', { name: 'Revert to model v1', exact: true });
    await revert.click();
    const back = page.getByRole('dialog', { name: 'Revert to model v1' });
    await back.getByRole('button', { name: 'Revert', exact: true }).click();
    await page.locator('#model-version').filter({ hasText: 'v1' }).waitFor({ timeout: 5000 });
    assert.equal(await history.locator('tbody tr').count(), 3);
    await axeCheck(page, 'the model reverted');
    await page.locator('#model-panel').screenshot({ path: join(shots, '05e-model-history.png') });
    await page.getByRole('status').filter({ hasText: 'enabled' }).waitFor({ timeout: 3000 });
  });

  await check('the Bode panel: a frequency response with its progress, the plot (model dashed, coherence, low-coherence points marked) and the margins; a second one after a gain change overlaid; light, dark', async () => {
    await panel('Bode');
    const bode = page.locator('#bode-panel');
    const startMeasurement = bode.getByRole('button', { name: 'Start measurement', exact: true });
    // Checked at the field before anything is asked or sent.
    await bode.getByLabel('f min').fill('1');
    await bode.getByLabel('f max').fill('0.5');
    await startMeasurement.click();
    await page.locator('#bode-fmax-error', { hasText: 'f max must be above f min (1 Hz)' }).waitFor({ timeout: 2000 });
    assert.equal(await bode.getByLabel('f max').getAttribute('aria-invalid'), 'true');
    assert.equal(await page.getByRole('dialog', { name: 'Measure the frequency response' }).count(), 0, 'asked with a bad field');
    await bode.getByLabel('input', { exact: true }).selectOption('reference');
    await bode.getByLabel('axis', { exact: true }).selectOption('x');
    await bode.getByLabel('f min').fill('1');
    await bode.getByLabel('f max').fill('20');
    await bode.getByLabel('duration').fill(String(FRF_DURATION_S));
    await bode.getByLabel('averages').fill('1');
    // The server checks the request on the model first: one that would cross a limit is refused,
    // saying which, next to the field it names.
    await bode.getByLabel('amplitude').fill('0.05');
    await startMeasurement.click();
    await page.getByRole('dialog', { name: 'Measure the frequency response' }).getByRole('button', { name: 'Start the measurement', exact: true }).click();
    await page.locator('#bode-amplitude-error', { hasText: /limit/ }).waitFor({ timeout: 5000 });
    await bode.getByLabel('amplitude').fill('0.0003');
    // One measurement: asked first (the robot moves), its progress, then the plot and margins.
    const measure = async () => {
      await startMeasurement.click();
      const dialog = page.getByRole('dialog', { name: 'Measure the frequency response' });
      await dialog.waitFor({ timeout: 2000 });
      assert.match(await dialog.innerText(), /robot moves/);
      await dialog.getByRole('button', { name: 'Start the measurement', exact: true }).click();
      const bar = bode.getByRole('progressbar', { name: /^frequency response j\d+: .+, \d+ %$/ });
      await bar.waitFor({ timeout: 10000 }).catch(async (e) => {
        throw new Error(`${e.message}; the panel says: ${await page.locator('#bode-error').textContent()} ${await page.locator('#bode-job-outcome').textContent()}`);
      });
      const id = (await bar.getAttribute('aria-label')).match(/j\d+/)[0];
      await page.waitForFunction((id) => window.tridentBode && window.tridentBode.plotted && window.tridentBode.shown[0] === id, id,
        { timeout: (FRF_DURATION_S + 30) * 1000 }).catch(async (e) => {
        throw new Error(`${e.message}; the panel says: ${await page.locator('#bode-error').textContent()} ${await page.locator('#bode-job-outcome').textContent()}`);
      });
      await bar.waitFor({ state: 'hidden', timeout: 3000 });
      return id;
    };
    const first = await measure();
    const plotted = await page.evaluate(() => window.tridentBode);
    assert.equal(plotted.xDistr, 3, 'the frequency axis is not logarithmic');
    assert.deepEqual(plotted.series, [`${first} measured`, `${first} model`, `${first} low coherence`]);
    for (const id of ['#bode-mag', '#bode-phase', '#bode-coherence']) await page.locator(`${id} canvas`).waitFor({ timeout: 2000 });
    const legend = await page.locator('#bode-legend').innerText();
    assert.match(legend, new RegExp(`${first}[\\s\\S]*measured[\\s\\S]*model[\\s\\S]*coherence < 0.95`), legend);
    // The margins, measured beside the model: five quantities, a number or a dash each.
    const margins = page.getByRole('table', { name: 'Margins', exact: true });
    assert.match(await margins.locator('thead').innerText(), new RegExp(`${first}[\\s\\S]*measured[\\s\\S]*model`));
    const rows = await margins.locator('tbody tr').allInnerTexts();
    assert.deepEqual(rows.map((r) => r.split('\t')[0]), ['bandwidth [Hz]', 'peak [dB]', 'gain margin [dB]', 'phase margin [°]', 'crossover [Hz]', 'phase crossover [Hz]']);
    for (const r of rows) assert.match(r, /^[a-z ]+ \[(dB|°|Hz)\](\t(-?[\d.]+|—)){2}$/, r);
    assert.ok(rows.some((r) => /\t-?[\d.]+\t/.test(`${r}\t`)), `no margin measured: ${rows.join(' / ')}`);
    // NCT (the law in effect) answers differently at another amplitude: the panel says so.
    await page.locator('#bode-amplitude-note', { hasText: /depends on the amplitude.*0\.3 mm/ }).waitFor({ timeout: 2000 });
    await axeCheck(page, 'a frequency response plotted');
    // A gain change, then a second measurement, overlaid on the first.
    await panel('Gains');
    const version = Number(await page.locator('#gains-version').textContent());
    await page.getByLabel(/^kp /).fill('3000');
    await button('Apply').click();
    await page.locator('#gains-version', { hasText: String(version + 1) }).waitFor({ timeout: 5000 });
    await panel('Bode');
    const second = await measure();
    assert.notEqual(second, first);
    await bode.getByRole('checkbox', { name: `plot ${first}`, exact: true }).check();
    await page.waitForFunction(() => window.tridentBode.shown.length === 2, null, { timeout: 3000 });
    assert.deepEqual((await page.evaluate(() => window.tridentBode)).shown, [second, first]);
    assert.match(await page.locator('#bode-legend').innerText(), new RegExp(`${second}[\\s\\S]*v${version + 1}[\\s\\S]*${first}[\\s\\S]*v${version}`));
    assert.equal(await margins.locator('tbody tr').first().locator('td').count(), 4, 'two measurements, measured and model each');
    // The whole panel, tall enough to show it all (it scrolls inside itself otherwise).
    await page.setViewportSize({ width: 1600, height: 2300 });
    await page.locator('#bode-mag .u-over').hover();
    await page.locator('#bode-hover', { hasText: /Hz: j\d+ -?[\d.]+ dB/ }).waitFor({ timeout: 2000 });
    await page.locator('#bode-panel').screenshot({ path: join(shots, '10a-bode.png') });
    await page.setViewportSize({ width: 1600, height: 1000 });
    await axeCheck(page, 'two frequency responses overlaid');
    // Dark mode, a viewer: Start disabled, the same plot readable.
    const dark = await (await browser.newContext({ viewport: { width: 1440, height: 2000 }, colorScheme: 'dark' })).newPage();
    await dark.goto(url);
    await dark.getByLabel('Token').fill(VIEWER);
    await dark.getByRole('button', { name: 'Log in', exact: true }).click();
    await dark.locator('#connection', { hasText: 'live' }).waitFor({ timeout: 5000 });
    await panel('Bode', dark);
    await dark.getByRole('checkbox', { name: `plot ${first}`, exact: true }).check();
    await dark.waitForFunction(() => window.tridentBode && window.tridentBode.plotted && window.tridentBode.shown.length === 2, null, { timeout: 5000 });
    assert.equal(await dark.getByRole('button', { name: 'Start measurement', exact: true }).isDisabled(), true, 'a viewer may start a measurement');
    await axeCheck(dark, 'two frequency responses, dark mode, viewer');
    await dark.locator('#bode-panel').screenshot({ path: join(shots, '10b-bode-dark.png') });
    await dark.close();
    // The gains back to their defaults for the checks after.
    await panel('Gains');
    await button('Defaults').click();
    await button('Apply').click();
    await page.locator('#gains-version', { hasText: String(version + 2) }).waitFor({ timeout: 5000 });
    await status.filter({ hasText: 'enabled' }).waitFor({ timeout: 5000 });
  });

  await check('the Scope panel: a level trigger on xd armed, the motion crosses it, the window drawn with the trigger level and instant, cursors read Δt; CSV and MCAP download; normal mode, Force trigger, Delete; a phone shows it', async () => {
    await panel('Scope');
    const scope = page.locator('#scope-panel');
    for (const s of ['xd', 'x', 'ex']) assert.equal(await scope.getByRole('checkbox', { name: s, exact: true }).isChecked(), true, s);
    await scope.getByLabel('trigger', { exact: true }).selectOption('level');
    await scope.getByLabel('trigger signal').selectOption('xd');
    await scope.getByLabel(/^level/).fill('0.3');
    await scope.getByLabel('edge').selectOption('rising');
    await scope.getByLabel(/^pre-trigger/).fill('25');
    await scope.getByLabel(/^repeat/).selectOption('single');
    // Checked at the field first; the server's own refusal lands at its field too.
    await scope.getByLabel(/^window/).fill('0');
    await button('Arm').click();
    await page.locator('#scope-duration-error', { hasText: 'above 0 s' }).waitFor({ timeout: 2000 });
    await scope.getByLabel(/^window/).fill('61');
    await button('Arm').click();
    await page.locator('#scope-duration-error', { hasText: /duration_s must be .* at most 60/ }).waitFor({ timeout: 3000 });
    await scope.getByLabel(/^window/).fill('0.4');
    await button('Arm').click();
    await page.locator('#scope-state', { hasText: /^armed/ }).waitFor({ timeout: 3000 });
    assert.equal(await page.locator('[aria-invalid="true"]').count(), 0);
    const id = await page.evaluate(() => window.tridentScope.id);
    await page.locator('#scope-badge', { hasText: '1' }).waitFor({ timeout: 5000 });
    // The paper circle (loaded before) crosses x = 0.3 m rising on each turn.
    await button('Start').click();
    await status.filter({ hasText: 'running' }).waitFor({ timeout: 5000 });
    await page.locator('#scope-state', { hasText: /^done/ }).waitFor({ timeout: 10000 });
    await page.waitForFunction(() => { const s = window.tridentScope; return s && s.drawn.position && s.drawn.position.level != null && s.drawn.position.instant != null; },
      null, { timeout: 3000 });
    const drawn = await page.evaluate(() => window.tridentScope);
    assert.equal(drawn.rows, 200, JSON.stringify(drawn));
    assert.deepEqual(drawn.groups, ['position', 'error']);
    // Two cursors by click; Δt between them, each on a cycle.
    const over = page.locator('#scope-plots .u-over').first();
    const box = await over.boundingBox();
    await over.click({ position: { x: box.width * 0.3, y: box.height / 2 } });
    await page.locator('#scope-dt', { hasText: 'place cursor B' }).waitFor({ timeout: 2000 });
    await over.click({ position: { x: box.width * 0.8, y: box.height / 2 } });
    await page.locator('#scope-dt', { hasText: /^Δt = [\d.]+ ms/ }).waitFor({ timeout: 2000 });
    const { dt_ms: dt } = await page.evaluate(() => window.tridentScope);
    assert.ok(dt > 100 && dt < 300 && Math.abs(dt / 2 - Math.round(dt / 2)) < 1e-6, `Δt ${dt} ms (cycles of 2 ms)`);
    // Typed: A at the trigger, where xd has just reached the level.
    await scope.getByLabel('cursor A').fill('0');
    await scope.getByLabel('cursor A').press('Enter');
    await page.waitForFunction(() => window.tridentScope.cursors.a === 0, null, { timeout: 2000 });
    const xdRow = await page.getByRole('table', { name: 'Cursor readout' }).locator('tbody tr', { hasText: 'xd' }).innerText();
    const [, atA] = xdRow.split('\t');
    assert.ok(Number(atA) >= 0.3 && Number(atA) < 0.302, `xd at the trigger: ${xdRow}`);
    await axeCheck(page, 'a scope capture with cursors');
    await page.setViewportSize({ width: 1600, height: 2000 });
    await page.locator('#scope-panel').screenshot({ path: join(shots, '10c-scope.png') });
    await page.setViewportSize({ width: 1600, height: 1000 });
    // The window as CSV (seq, t, the signals) and as MCAP, with the token.
    const [csv] = await Promise.all([page.waitForEvent('download'), scope.getByRole('button', { name: 'CSV', exact: true }).click()]);
    const csvPath = join(shots, 'capture-from-dashboard.csv');
    await csv.saveAs(csvPath);
    const lines = readFileSync(csvPath, 'utf8').trim().split('\n');
    assert.equal(lines[0], 'seq,t,xd,x,ex');
    assert.equal(lines.length, 201);
    const [mcap] = await Promise.all([page.waitForEvent('download'), scope.getByRole('button', { name: 'MCAP', exact: true }).click()]);
    const mcapPath = join(shots, 'capture-from-dashboard.mcap');
    await mcap.saveAs(mcapPath);
    assert.deepEqual([...readFileSync(mcapPath).subarray(0, 8)], [0x89, 0x4d, 0x43, 0x41, 0x50, 0x30, 0x0d, 0x0a]);
    // Normal mode takes a window at every trigger and arms again; Force trigger is the manual
    // one. Delete asks first.
    await scope.getByLabel('trigger', { exact: true }).selectOption('manual');
    await scope.getByLabel(/^window/).fill('0.1');
    await scope.getByLabel(/^repeat/).selectOption('normal');
    await button('Arm').click();
    await page.waitForFunction((id) => window.tridentScope && window.tridentScope.id !== id && window.tridentScope.state === 'armed', id, { timeout: 3000 });
    const normal = await page.evaluate(() => window.tridentScope.id);
    for (const n of [1, 2]) {
      await page.locator('#scope-state', { hasText: /^armed/ }).waitFor({ timeout: 3000 });
      await button('Force trigger').click();
      await page.locator('#scope-state', { hasText: `${n} window${n > 1 ? 's' : ''} so far` }).waitFor({ timeout: 5000 });
    }
    await page.waitForFunction(() => window.tridentScope.rows === 50, null, { timeout: 3000 });
    await button('Delete').click();
    await page.getByRole('dialog', { name: `Delete capture ${normal}` }).getByRole('button', { name: 'Delete', exact: true }).click();
    await page.locator('#scope-open').waitFor({ state: 'hidden', timeout: 3000 });
    await page.getByRole('button', { name: `Open capture ${normal}`, exact: true }).waitFor({ state: 'detached', timeout: 3000 });
    await button('Stop').click();
    await status.filter({ hasText: 'enabled' }).waitFor({ timeout: 5000 });
    // A phone opens it from the list (the flight recorder's are listed too).
    const phone = await (await browser.newContext({ viewport: { width: 390, height: 844 } })).newPage();
    await phone.goto(url);
    await phone.getByLabel('Token').fill(VIEWER);
    await phone.getByRole('button', { name: 'Log in', exact: true }).click();
    await phone.locator('#connection', { hasText: 'live' }).waitFor({ timeout: 5000 });
    await panel('Scope', phone);
    await phone.locator('#scope-list tr', { hasText: 'flight recorder' }).first().waitFor({ timeout: 5000 });
    await phone.getByRole('button', { name: `Open capture ${id}`, exact: true }).click();
    await phone.waitForFunction((id) => window.tridentScope && window.tridentScope.id === id && window.tridentScope.groups.length === 2, id, { timeout: 5000 });
    assert.ok(await phone.evaluate(() => document.documentElement.scrollWidth <= 390), 'the phone page scrolls sideways');
    assert.equal(await phone.getByRole('button', { name: 'Arm', exact: true }).isDisabled(), true, 'a viewer may arm');
    await axeCheck(phone, 'a scope capture, viewer on a phone');
    await shot(phone, '10d-scope-phone.png');
    await phone.close();
  });

  await check('a second tab of the same operator can take the lease over (confirmed) and teleoperate with a gamepad; closing it frees the lease', async () => {
    const context2 = await browser.newContext({ viewport: { width: 1440, height: 900 } });
    // A synthetic gamepad (standard mapping): the test sets its buttons and axes.
    await context2.addInitScript(() => {
      const pad = { id: 'Synthetic pad (STANDARD GAMEPAD)', index: 0, connected: true, mapping: 'standard', timestamp: 0,
        axes: [0, 0, 0, 0], buttons: Array.from({ length: 17 }, () => ({ pressed: false, touched: false, value: 0 })) };
      window.__pad = pad;
      navigator.getGamepads = () => [window.__padConnected ? pad : null, null, null, null];
      window.__padConnected = false;
    });
    const tab = await context2.newPage();
    await tab.goto(url);
    await tab.getByLabel('Token').fill(OPERATOR);
    await tab.getByLabel('Your name').fill('Ada');
    await tab.getByRole('button', { name: 'Log in', exact: true }).click();
    await tab.locator('#connection', { hasText: 'live' }).waitFor({ timeout: 5000 });
    const takeOver = tab.getByRole('button', { name: 'Take over', exact: true });
    await takeOver.waitFor({ timeout: 5000 });
    await takeOver.click();
    const dialog = tab.getByRole('dialog', { name: 'Take over control' });
    await dialog.waitFor();
    await dialog.getByRole('button', { name: 'Take over' }).click();
    await tab.locator('#lease-holder', { hasText: 'Ada (you)' }).waitFor({ timeout: 5000 });
    // The first tab's lease no longer works.
    const code = await page.evaluate(async ({ token, lease }) => (await fetch('/api/motion/disable',
      { method: 'POST', headers: { Authorization: `Bearer ${token}`, 'X-Lease-Id': lease } })).status, { token: OPERATOR, lease: await page.evaluate(() => app.lease) });
    assert.equal(code, 409);
    // Gamepad: the stick alone does nothing; with LB held it jogs; releasing LB stops.
    const tabStatus = tab.getByRole('status').filter({ hasText: /mode|enabled|jogging/ });
    await tab.evaluate(() => { window.__padConnected = true; window.__pad.axes[0] = 0.9; });
    await tab.locator('#gamepad-status', { hasText: 'hold LB' }).waitFor({ timeout: 3000 });
    await sleep(400);
    assert.equal(await tab.evaluate(() => app.latest.mode), 'enabled', 'the stick jogged without the dead-man button');
    await tab.evaluate(() => { window.__pad.axes[0] = -0.9; window.__pad.buttons[4].pressed = true; });
    await tabStatus.filter({ hasText: 'jogging' }).waitFor({ timeout: 3000 });
    // The jog ramps up at its acceleration limit: wait for the speed (not a fixed time, which a
    // stall of the machine can eat).
    await tab.waitForFunction(() => app.latest.velocity_m_s[0] < -0.005, null, { timeout: 3000 })
      .catch(async () => assert.fail(`the pad jogged at ${await tab.evaluate(() => app.latest.velocity_m_s[0])} m/s in x`));
    await tab.evaluate(() => { window.__pad.buttons[4].pressed = false; });
    await tabStatus.filter({ hasText: 'enabled' }).waitFor({ timeout: 3000 });
    // Losing the pad mid-jog stops too.
    await tab.evaluate(() => { window.__pad.buttons[4].pressed = true; });
    await tabStatus.filter({ hasText: 'jogging' }).waitFor({ timeout: 3000 });
    await tab.evaluate(() => { window.__padConnected = false; });
    await tabStatus.filter({ hasText: 'enabled' }).waitFor({ timeout: 3000 });
    // Closing the tab gives the lease back (a keepalive request from pagehide); the context
    // stays open until the first tab sees it free (closing it at once could cut that request).
    await tab.close({ runBeforeUnload: true });
    await page.locator('#lease-holder', { hasText: 'free' }).waitFor({ timeout: 10000 });
    await context2.close();
    // The first tab takes it back. Its lease id is the one taken over (stale) — unless its
    // renewal already found out: set it so, as it is on most runs. Take control then gets a
    // fresh lease (a press that did nothing with a stale id failed on a clean clone).
    await page.evaluate(() => { app.lease = 'a-lease-id-that-was-taken-over'; });
    await page.locator('#lease-take').waitFor({ timeout: 5000 });
    await button('Take control').click();
    await page.locator('#lease-holder', { hasText: 'Ada (you)' }).waitFor({ timeout: 5000 });
    const disabled = await page.evaluate(async ({ token, lease }) => (await fetch('/api/motion/disable',
      { method: 'POST', headers: { Authorization: `Bearer ${token}`, 'X-Lease-Id': lease } })).status, { token: OPERATOR, lease: await page.evaluate(() => app.lease) });
    assert.equal(disabled, 200, 'the lease the page holds does not work');
    await button('Enable').click();
    await status.filter({ hasText: 'enabled' }).waitFor({ timeout: 3000 });
  });

  await check('recorded runs are listed and two compare side by side', async () => {
    await panel('Runs');
    await button('Refresh').click();
    const rows = page.locator('#runs tr');
    await rows.nth(1).waitFor({ timeout: 5000 });
    await page.locator('[data-run]').nth(0).check();
    await page.locator('[data-run]').nth(1).check();
    await button('Compare').click();
    await page.locator('#compare-dialog[open] canvas').first().waitFor({ timeout: 5000 });
    const table = await page.locator('#compare-table').textContent();
    assert.match(table, /RMS x/);
    await axeCheck(page, 'comparison dialog');
    await shot(page, '06-compare.png');
    await button('Close').click();
  });

  await check('Replay reproduces a recorded run bit for bit; What if… with CT compares the two runs (figures, errors and torques overlaid) and lists the new run', async () => {
    await panel('Runs');
    const get = (path) => page.evaluate(async ({ token, path }) =>
      (await fetch(path, { headers: { Authorization: `Bearer ${token}` } })).json(), { token: OPERATOR, path });
    // A whole run that ended by itself (the paper circle after the jog), else any whole one.
    const { runs } = await get('/api/runs');
    const run = runs.find((r) => r.status === 'complete' && r.end_kind === 'completed') || runs.find((r) => r.status === 'complete');
    assert.ok(run, `no complete run: ${JSON.stringify(runs.map((r) => [r.id, r.status, r.end_kind]))}`);
    await button(`Replay ${run.id}`).click();
    await page.locator('#runs-status', { hasText: /0 mismatches over \d+ cycles/ }).waitFor({ timeout: 30000 }).catch(async (e) => {
      throw new Error(`${e.message}; the panel says: ${await page.locator('#runs-status').textContent()} ${await page.locator('#runs-error').textContent()}`);
    });
    const replay = await page.evaluate(() => window.tridentRuns.replay);
    assert.equal(replay.run, run.id);
    assert.ok(replay.cycles > 100 && replay.mismatches === 0 && replay.build_matches, JSON.stringify(replay));
    assert.equal(await page.locator('#runs-status.flag').count(), 0, 'a clean replay flagged');
    await axeCheck(page, 'a run replayed');

    // What if… at 1280×800: the law CT (its default gains) in place of the run's.
    await page.setViewportSize({ width: 1280, height: 800 });
    const rowsBefore = await page.locator('#runs tr').count();
    await button(`What if… ${run.id}`).click();
    const dialog = page.getByRole('dialog', { name: 'What if…' });
    await dialog.waitFor({ timeout: 2000 });
    const go = dialog.getByRole('button', { name: 'Run the what-if', exact: true });
    const posts = [];
    const onRequest = (r) => { if (r.method() === 'POST' && new URL(r.url()).pathname.endsWith('/replay')) posts.push(r.postData()); };
    page.on('request', onRequest);
    // Gains that are not JSON are refused at the field, and nothing is sent.
    await dialog.getByLabel('law').selectOption('ct');
    const gains = dialog.getByLabel(/^gains/);
    await gains.fill('{"klp": 20000, kld}');
    await go.click();
    await page.locator('#whatif-gains-error', { hasText: /^not JSON/ }).waitFor({ timeout: 2000 });
    assert.equal(await gains.getAttribute('aria-invalid'), 'true');
    assert.match(await gains.getAttribute('aria-describedby'), /whatif-gains-error/);
    // Gains of another law than the one chosen, too.
    await gains.fill('{"kind": "pd", "gains": {"kp": [1, 1, 1], "kd": [1, 1, 1]}}');
    await go.click();
    await page.locator('#whatif-gains-error', { hasText: 'these are pd gains, and the law chosen is ct' }).waitFor({ timeout: 2000 });
    await sleep(200);
    assert.deepEqual(posts, [], 'a what-if with bad gains was sent');
    // The server's refusal (a plant it does not know) is shown at its field.
    await page.evaluate(() => document.getElementById('whatif-plant').add(new Option('nowhere', 'nowhere')));
    await gains.fill('');
    await dialog.getByLabel('plant').selectOption('nowhere');
    await go.click();
    await page.locator('#whatif-plant-error', { hasText: /plant/ }).waitFor({ timeout: 5000 });
    assert.equal(await dialog.getByLabel('plant').getAttribute('aria-invalid'), 'true');
    await page.evaluate(() => document.querySelector('#whatif-plant option[value="nowhere"]').remove());
    await dialog.getByLabel('plant').selectOption('');
    await go.click();
    await page.waitForFunction(() => window.tridentRuns.whatIf && window.tridentRuns.whatIf.plotted, null, { timeout: 60000 }).catch(async (e) => {
      throw new Error(`${e.message}; the dialog says: ${await page.locator('#whatif-status').textContent()} ${await page.locator('#whatif-error').textContent()}`);
    });
    page.off('request', onRequest);
    assert.deepEqual(posts.map((p) => JSON.parse(p)), [{ what_if: { controller: 'ct', plant: 'nowhere' } }, { what_if: { controller: 'ct' } }]);
    assert.equal(await page.locator('[aria-invalid="true"]').count(), 0, 'a field still marked');
    const { result, series } = await page.evaluate(() => window.tridentRuns.whatIf);
    assert.equal(result.kind, 'what-if');
    assert.equal(result.derived_from, run.id);
    assert.match(result.run, /^run-/);
    assert.ok(result.changes.some((c) => /ct/i.test(c)), JSON.stringify(result.changes));
    // The figures side by side: recorded and what-if, a row each.
    const table = dialog.getByRole('table', { name: 'Recorded and what-if figures' });
    assert.deepEqual(await table.locator('thead th').allInnerTexts(), ['figure', 'recorded', 'what-if', 'change']);
    const figures = await table.locator('tbody tr').allInnerTexts();
    assert.equal(figures.length, 9, figures.join(' / '));
    assert.match(figures[0], /^RMS error x \[µm\]\t\d+\.\d\t\d+\.\d\t/, figures[0]);
    assert.match(figures[4], /^peak τ1 \[N·m\]\t\d+\.\d\d\t\d+\.\d\d\t/, figures[4]);
    assert.match(figures[7], /^final mode\t\w+/, figures[7]);
    // Both runs' errors and torques overlaid, the legend naming each.
    await page.locator('#whatif-plot-error canvas').first().waitFor({ timeout: 2000 });
    await page.locator('#whatif-plot-torque canvas').first().waitFor({ timeout: 2000 });
    for (const s of ['ex recorded', 'ey recorded', 'ex what-if', 'ey what-if', 'τ1 recorded', 'τ3 what-if']) assert.ok(series.includes(s), `no series ${s}: ${series}`);
    assert.match(await page.locator('#whatif-plot-torque .u-legend').innerText(), /τ2 recorded[\s\S]*τ2 what-if/);
    // Everything within the window: the dialog scrolls not.
    assert.ok(await page.locator('#whatif-dialog').evaluate((d) => d.scrollHeight <= d.clientHeight + 1), 'the what-if dialog scrolls at 1280×800');
    // The new run: its manifest says where it came from, and the list shows it.
    assert.equal((await get(`/api/runs/${result.run}`)).derived_from, run.id);
    await page.locator('#runs tr', { hasText: result.run }).waitFor({ state: 'attached', timeout: 5000 });
    if (rowsBefore < 30) assert.equal(await page.locator('#runs tr').count(), rowsBefore + 1);
    await axeCheck(page, 'the what-if dialog with its comparison');
    await page.screenshot({ path: '/tmp/r29-whatif.png' });
    await page.screenshot({ path: join(shots, '06a-what-if.png') });
    await dialog.getByRole('button', { name: 'Close', exact: true }).click();
    await dialog.waitFor({ state: 'hidden', timeout: 2000 });
    await page.setViewportSize({ width: 1600, height: 1000 });
  });

  await check('the runs list shows the full id, start, duration and a flagged end, and the retention; CSV downloads by keyboard', async () => {
    const rows = await page.locator('#runs tr').allInnerTexts();
    const cells = rows.map((r) => r.split('\t'));
    for (const c of cells) {
      // A what-if's run names its origin under its id (and offers no Replay of its own).
      const [id, origin] = c[0].split('\n');
      assert.match(id, /^run-[\w-]+$/, `run id ${c[0]}`);
      if (origin) {
        assert.match(origin.trim(), /^what-if of run-[\w-]+$/, `origin ${c[0]}`);
        assert.doesNotMatch(c[1], /Replay/, `no Replay on a what-if's run ${c[1]}`);
      }
      assert.match(c[1], /CSV/, `downloads beside the id ${c[1]}`);
      assert.match(c[3], /\d/, `started ${c[3]}`);
      assert.match(c[4], /^\d+\.\d s$|^recording$/, `duration ${c[4]}`);
    }
    // The default retention (issue 32: the runs directory grew without bound), and what it holds.
    assert.match(await page.locator('#runs-retention').innerText(),
      /^Keeps the newest 1000 runs, at most 2\.1 GB \(oldest deleted first\); \d+\.\d MB on disk now\.$/);
    const estopped = page.locator('#runs td.flag', { hasText: /e-?stop/ });
    assert.ok(await estopped.count() > 0, `no e-stopped run flagged: ${rows.join(' / ')}`);
    const csv = page.getByRole('button', { name: /^CSV of run-/ }).first();
    await csv.focus();
    const [download] = await Promise.all([page.waitForEvent('download'), page.keyboard.press('Enter')]);
    assert.match(download.suggestedFilename(), /^run-.*\.csv$/);
  });

  await check('a recorded run downloads as a rerun recording', async () => {
    const [download] = await Promise.all([page.waitForEvent('download'), page.locator('[data-rrd]').first().click()]);
    const path = join(shots, 'run-from-dashboard.rrd');
    await download.saveAs(path);
    const bytes = readFileSync(path);
    assert.equal(bytes.subarray(0, 4).toString(), 'RRF2');
  });

  await check('a recorded run downloads as MCAP', async () => {
    const mcap = page.getByRole('button', { name: /^MCAP recording of run-/ }).first();
    const [download] = await Promise.all([page.waitForEvent('download'), mcap.click()]);
    assert.match(download.suggestedFilename(), /^run-.*\.mcap$/);
    const path = join(shots, 'run-from-dashboard.mcap');
    await download.saveAs(path);
    assert.deepEqual([...readFileSync(path).subarray(0, 8)], [0x89, 0x4d, 0x43, 0x41, 0x50, 0x30, 0x0d, 0x0a]);
  });

  await check('the Connect panel gives Foxglove\'s address and the layout to import', async () => {
    await panel('Connect');
    await page.locator('#connect dd', { hasText: /ws:\/\/127\.0\.0\.1:\d+/ }).waitFor({ timeout: 5000 });
    const layout = page.getByRole('link', { name: /trident-layout\.json/ });
    const [download] = await Promise.all([page.waitForEvent('download'), layout.click()]);
    const path = join(shots, 'trident-layout.json');
    await download.saveAs(path);
    assert.ok(typeof JSON.parse(readFileSync(path, 'utf8')) === 'object');
    await axeCheck(page, 'connect panel');
  });

  await check('the page reconnects by itself after the server restarts', async () => {
    await stopServer(server);
    await page.locator('#connection', { hasText: 'reconnecting' }).waitFor({ timeout: 5000 });
    // The views say their data is old.
    await page.locator('#stale-view', { hasText: 'No data for' }).waitFor({ timeout: 5000 });
    await page.locator('#stale-plots', { hasText: 'No data for' }).waitFor({ timeout: 5000 });
    await shot(page, '06b-stale.png');
    server = await startServer(port, runsDir);
    await page.locator('#connection', { hasText: 'live' }).waitFor({ timeout: 15000 });
    await status.filter({ hasText: 'disabled' }).waitFor({ timeout: 5000 });
    await page.locator('#stale-view').waitFor({ state: 'hidden', timeout: 5000 });
  });

  await check('the event log keeps what happened and who did it across the restart; filter and export', async () => {
    await panel('Events');
    // From before the restart: Ada's gain change, from what to what, and her reset.
    const gains = page.locator('#events tr', { hasText: 'Ada' }).filter({ hasText: /gain/i }).first();
    await gains.waitFor({ timeout: 5000 });
    assert.match(await gains.innerText(), /→/, 'a gain change without from → to');
    await page.locator('#events tr', { hasText: 'Ada' }).filter({ hasText: /reset/i }).first().waitFor({ timeout: 5000 });
    assert.equal(await page.locator('#events tr', { hasText: /[0-9a-f]{32}/ }).count(), 0, 'a lease id in the log');
    const kinds = await page.locator('#events-kind option').evaluateAll((os) => os.map((o) => o.value).filter(Boolean));
    assert.ok(kinds.length >= 3, `kinds ${kinds}`);
    const kind = kinds.find((k) => /gain/.test(k)) || kinds[0];
    await page.getByLabel('Kind').selectOption(kind);
    await sleep(500);
    const shownKinds = await page.locator('#events tr td:nth-child(3)').allInnerTexts();
    assert.ok(shownKinds.length > 0 && shownKinds.every((k) => k === kind.replace(/_/g, ' ')), `filtered: ${shownKinds}`);
    const [download] = await Promise.all([page.waitForEvent('download'), button('Export CSV').click()]);
    const path = join(shots, 'events.csv');
    await download.saveAs(path);
    const csv = readFileSync(path, 'utf8').trim().split('\n');
    assert.ok(csv.length >= 2 && /seq/.test(csv[0]), `the export: ${csv.slice(0, 2)}`);
    await page.getByLabel('Kind').selectOption('');
    await shot(page, '06c-events.png');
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
    await axeCheck(viewer, 'viewer');
    await shot(viewer, '07-viewer.png');
    // Replay and What if… are the operator's: a viewer sees them disabled, saying why.
    await panel('Runs', viewer);
    for (const name of [/^Replay run-/, /^What if… run-/]) {
      const b = viewer.getByRole('button', { name }).first();
      await b.waitFor({ timeout: 5000 });
      assert.equal(await b.isDisabled(), true, `${name} enabled for a viewer`);
      assert.match(await b.getAttribute('title'), /operator/);
    }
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

  await check('the Program panel: an error named on its line and marked in the gutter; fixed, valid with its duration and the path on the view by torque; loaded and started, the running line highlighted, the M0 pause shown, Resume finishes it', async () => {
    await panel('Program');
    const text = page.getByLabel('program text');
    // Line 3 asks for cutter compensation, which the robot cannot do; line 5 pauses (M0).
    const program = (line3) => `G21 G90\nG0 X260 Y250\n${line3}\nG1 X320 Y250 F6000\nM0\nG3 X320 Y250 I-30 J0 F6000\nM2\n`;
    await text.fill(program('G41'));
    await button('Check').click();
    const error = page.locator('#program-errors li', { hasText: /^line 3, column 1: G41 is not supported/ });
    await error.waitFor({ timeout: 5000 });
    assert.match(await page.locator('#program-verdict').textContent(), /^prog-\d+ invalid: 1 error$/);
    assert.deepEqual(await page.locator('#program-gutter div.err').allInnerTexts(), ['3'], 'the gutter marks line 3');
    assert.equal(await page.locator('#program-bands .band.err').count(), 1);
    assert.equal(await button('Load').isDisabled(), true, 'Load enabled for an invalid program');
    // The error moves the caret to its line.
    await error.getByRole('button').click();
    assert.equal(await text.evaluate((t) => t.value.slice(0, t.selectionStart).split('\n').length), 3);
    // Fixed (the line kept, so that M0 stays on line 5): valid, with its figures; the re-check
    // replaced the invalid one in the kept list; the path drawn on the view in the torque bands'
    // colours, and gone with "path on the view" unticked.
    await text.fill(program('G17'));
    await button('Check').click();
    await page.locator('#program-verdict', { hasText: /^prog-\d+ valid$/ }).waitFor({ timeout: 5000 });
    assert.equal(await page.locator('#program-gutter div.err').count(), 0, 'a fixed line still marked');
    const figures = await page.locator('#program-figures').innerText();
    assert.match(figures, /duration\s+\d+\.\d\d s/);
    assert.match(figures, /peak torque\s+[\d.]+ \/ [\d.]+ \/ [\d.]+ N·m of [\d.]+/);
    await page.locator('#program-list tr').nth(0).waitFor({ timeout: 3000 });
    assert.equal(await page.locator('#program-list tr').count(), 1, 'the re-check kept the invalid program too');
    await page.waitForFunction(() => window.tridentProgram.drawn && window.tridentProgram.drawn.samples.length > 0, null, { timeout: 3000 });
    const drawn = await page.evaluate(() => window.tridentProgram.drawn);
    // Pixels of the colours of the bands drawn (red, ≥ 80 %, is the reference's too: not counted).
    const bandPixels = () => page.evaluate((bands) => {
      const c = document.getElementById('mechanism');
      const rgb = bands.map((b) => { const x = document.createElement('canvas').getContext('2d'); x.fillStyle = b; x.fillRect(0, 0, 1, 1); return [...x.getImageData(0, 0, 1, 1).data]; });
      const d = c.getContext('2d').getImageData(0, 0, c.width, c.height).data;
      let n = 0;
      for (let i = 0; i < d.length; i += 4) {
        if (d[i + 3] > 200 && rgb.some(([r, g, b]) => Math.abs(d[i] - r) + Math.abs(d[i + 1] - g) + Math.abs(d[i + 2] - b) < 24)) n += 1;
      }
      return n;
    }, [...new Set(drawn.samples.filter((x) => x.band < 2).map((x) => x.colour))]);
    assert.ok(drawn.samples.some((x) => x.band < 2), `only red drawn: ${JSON.stringify(drawn.samples)}`);
    const on = await bandPixels();
    await page.getByLabel('path on the view').uncheck();
    await page.waitForFunction(() => !window.tridentProgram.drawn, null, { timeout: 2000 });
    await sleep(100);
    const off = await bandPixels();
    assert.ok(on > 200 && off < on / 20, `torque-coloured pixels: ${on} drawn, ${off} without`);
    await page.getByLabel('path on the view').check();
    await page.waitForFunction(() => !!window.tridentProgram.drawn, null, { timeout: 2000 });
    // Load and Start: it holds at the M0 on line 5, highlighted, and says so; Resume finishes it.
    await button('Load').click();
    await page.locator('#program-progress', { hasText: /loaded as v\d+: Start runs it/ }).waitFor({ timeout: 5000 });
    assert.equal(await button('Resume').isDisabled(), true, 'Resume enabled before a pause');
    await button('Start').click();
    await status.filter({ hasText: 'running' }).waitFor({ timeout: 5000 });
    await page.locator('#program-progress.paused', { hasText: 'paused at M0 (line 5)' }).waitFor({ timeout: 10000 });
    assert.deepEqual(await page.locator('#program-gutter div.run').allInnerTexts(), ['5'], 'the running line in the gutter');
    assert.equal(await page.locator('#program-bands .band.run').evaluate((b) => b.style.top), `${4 + 4 * 18}px`);
    assert.equal(await page.evaluate(() => app.latest.mode), 'running', 'a pause is not a stop');
    await page.waitForFunction(() => (app.latest.flags & 1024) !== 0, null, { timeout: 2000 });
    assert.equal(await button('Resume').isDisabled(), false, 'Resume disabled at a pause');
    await axeCheck(page, 'a program paused at M0');
    await page.locator('#program-verdict').evaluate((e) => e.scrollIntoView({ block: 'nearest' }));
    await shot(page, 'program-panel.png');
    await button('Resume').click();
    await page.locator('#program-gutter div.run', { hasText: /^6$/ }).waitFor({ timeout: 3000 });
    await status.filter({ hasText: 'enabled' }).waitFor({ timeout: 10000 });
    await page.locator('#program-progress', { hasText: /ended after line \d/ }).waitFor({ timeout: 3000 });
    assert.equal(await page.locator('#program-gutter div.run').count(), 0, 'a line still highlighted');
    assert.equal(await button('Resume').isDisabled(), true, 'Resume enabled after the end');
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
