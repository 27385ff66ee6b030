// The web page served by the gateway itself (`--web web`, so under its Content-Security-Policy and
// other security headers) in headless Chromium: the default model loads in the module worker (wasm
// compiled under 'wasm-unsafe-eval'), the robot panel connects to the gateway over a websocket on
// another host name (localhost vs 127.0.0.1: the ws: source), and no CSP violation is reported.
// Needs web/pkg (web/build.sh), Chromium and tests/web's playwright-core; without them it says
// "skip:" and exits 0, except under CI where that is a failure.
// Usage: node tests/gateway/page_csp.mjs target/release/spiketrack-gateway
import fs from 'node:fs';
import path from 'node:path';
import { createRequire } from 'node:module';
import { startGateway, check } from './common.mjs';

const bin = process.argv[2];
const root = path.resolve(path.dirname(new URL(import.meta.url).pathname), '..', '..');
const chromiumPath = process.env.CHROMIUM || '/usr/bin/chromium';
let chromium;
try {
  ({ chromium } = createRequire(path.join(root, 'tests', 'web', 'package.json'))('playwright-core'));
} catch (e) { chromium = null; }
const missing = [
  !fs.existsSync(path.join(root, 'web', 'pkg', 'spiketrack_web.js')) && 'web/pkg (bash web/build.sh)',
  !fs.existsSync(chromiumPath) && chromiumPath,
  !chromium && 'tests/web/node_modules/playwright-core (cd tests/web && npm ci)',
].filter(Boolean);
if (missing.length) {
  if (process.env.CI) { console.error('FAIL: missing ' + missing.join(', ')); process.exit(1); }
  console.log('skip: the page CSP check needs ' + missing.join(', '));
  process.exit(0);
}

const { url, proc } = await startGateway(bin, ['--web', path.join(root, 'web')]);
const base = url.replace('ws://', 'http://');
const userDir = fs.mkdtempSync(path.join(root, 'target', 'csp-profile-'));
let ctx;
try {
  ctx = await chromium.launchPersistentContext(userDir, {
    executablePath: chromiumPath,
    args: ['--headless', '--no-sandbox', '--disable-gpu', '--no-first-run', '--disable-background-networking',
      '--disable-component-update', '--disable-sync'],
  });
  const page = ctx.pages()[0] || await ctx.newPage();
  const violations = [];
  const errors = [];
  page.on('console', (m) => {
    if (/Content Security Policy|Refused to/i.test(m.text())) violations.push(m.text());
    else if (m.type() === 'error') errors.push(m.text());
  });
  page.on('worker', (w) => w.on('console', (m) => {
    if (/Content Security Policy|Refused to/i.test(m.text())) violations.push('worker: ' + m.text());
  }));
  await page.addInitScript(() => {
    window.__csp = [];
    document.addEventListener('securitypolicyviolation', (e) => window.__csp.push(`${e.violatedDirective} ${e.blockedURI}`));
  });
  const resp = await page.goto(`${base}/`);
  const h = resp.headers();
  check(/script-src 'self' 'wasm-unsafe-eval'/.test(h['content-security-policy'] || ''), `the page carries the CSP: ${h['content-security-policy']}`);
  check(h['x-content-type-options'] === 'nosniff' && h['x-frame-options'] === 'DENY' && h['referrer-policy'] === 'no-referrer', 'nosniff, DENY, no-referrer');
  await page.waitForFunction(() => /spiketrack_nano/.test(document.getElementById('model-info').textContent), null, { timeout: 90000 });
  check(true, `the default model loads in the worker under the CSP: ${await page.textContent('#model-info')}`);
  // the robot panel, to the gateway under another host name than the page's
  const other = url.replace('127.0.0.1', 'localhost');
  await page.fill('#gateway-url', other);
  await page.click('#connect');
  await page.waitForFunction(() => window.spiketrack.link.state === 'connected', null, { timeout: 15000 });
  check(true, `the robot panel connects to ${other}`);
  const seen = await page.evaluate(() => window.__csp.slice());
  check(seen.length === 0 && violations.length === 0, `no CSP violation (${JSON.stringify([...seen, ...violations])})`);
  if (errors.length) console.log('page errors (not CSP):', errors.join(' | '));
} finally {
  if (ctx) await ctx.close();
  fs.rmSync(userDir, { recursive: true, force: true });
  proc.kill('SIGINT');
}
process.exit(0);
