// The page's listening path end to end in Debian's Chromium, driven by playwright-core: Chromium's
// fake microphone plays a stereo WAV (`--use-file-for-fake-audio-capture`: the committed
// pyroomacoustics clip crate/spiketrack/tests/fixtures/audio/stereo_white.wav, a talker at 126.7
// degrees of the stereo pair, i.e. 36.7 degrees to the left of straight ahead); the page is served
// by spiketrack-gateway itself (`--web web`: under its CSP, the simulated robot behind it). The test
// connects the robot panel, presses Listen, and checks: 2 channels reach the AudioWorklet and the
// worker, the level meter runs, a wake comes with the talker's bearing, the robot turns by it
// (odometry yaw before and after, through the gateway) and stops, and the page hands over to target
// selection. Usage: node tests/web/audio_e2e.mjs target/release/spiketrack-gateway OUT_DIR
import fs from 'node:fs';
import path from 'node:path';
import { chromium } from 'playwright-core';
import { startGateway } from '../gateway/common.mjs';

const [bin, outDir] = process.argv.slice(2);
const root = path.resolve(path.dirname(new URL(import.meta.url).pathname), '..', '..');
const clip = path.join(root, 'crate/spiketrack/tests/fixtures/audio/stereo_white.wav');
const meta = JSON.parse(fs.readFileSync(path.join(path.dirname(clip), 'meta.json'), 'utf8'));
const truth = meta.clips.find((c) => c.file === 'stereo_white.wav').azimuth_deg - 90; // bearing, CCW
fs.mkdirSync(outDir, { recursive: true });
let failed = 0;
const check = (ok, what) => { console.log(`${ok ? 'ok  ' : 'FAIL'} ${what}`); if (!ok) failed++; };
const wrap = (d) => ((d + 540) % 360) - 180;

const { url, proc } = await startGateway(bin, ['--web', path.join(root, 'web')]);
const base = url.replace('ws://', 'http://');
const userDir = fs.mkdtempSync(path.join(outDir, 'profile-'));
const ctx = await chromium.launchPersistentContext(userDir, {
  executablePath: process.env.CHROMIUM || '/usr/bin/chromium',
  args: ['--headless', '--no-sandbox', '--disable-gpu', '--disable-quic', '--no-first-run',
    '--disable-background-networking', '--disable-component-update', '--disable-sync',
    '--use-fake-device-for-media-stream', '--use-fake-ui-for-media-stream',
    `--use-file-for-fake-audio-capture=${clip}`, '--autoplay-policy=no-user-gesture-required'],
  viewport: { width: 1100, height: 900 },
});
try {
  const page = ctx.pages()[0] || await ctx.newPage();
  page.on('console', (m) => { if (m.type() === 'error') console.log('page error:', m.text()); });
  page.on('pageerror', (e) => console.log('page exception:', e.message));
  await page.goto(`${base}/`);
  await page.fill('#gateway-url', url);
  await page.click('#connect');
  await page.waitForFunction(() => window.spiketrack.link.state === 'connected', null, { timeout: 10000 });
  check(true, 'the robot panel connects to the gateway');
  const t0 = Date.now();
  await page.click('#listen-start');
  await page.waitForFunction(() => window.spiketrack.audio.state === 'listening', null, { timeout: 20000 });
  const a = await page.evaluate(() => ({ ...window.spiketrack.audio }));
  check(a.channels === 2 && a.array === 'stereo', `the microphone gives ${a.channels} channels at ${a.rate} Hz, array ${a.array}`);
  await page.waitForFunction(() => window.spiketrack.audio.wakes.length > 0, null, { timeout: 20000 });
  const s = await page.evaluate(() => ({ ...window.spiketrack.audio }));
  const w = s.wakes[0];
  check(s.blocks > 10 && Number.isFinite(s.lastLevel.level_db), `the level meter runs (${s.blocks} blocks, ${s.lastLevel.level_db.toFixed(1)} dB, floor ${s.lastLevel.floor_db.toFixed(1)} dB, worker ${s.lastLevel.ms.toFixed(2)} ms per ${s.lastLevel.frames}-frame block)`);
  check(Math.abs(wrap(w.bearing_deg - truth)) <= 10,
    `a wake ${((Date.now() - t0) / 1000).toFixed(1)} s after Listen: bearing ${w.bearing_deg.toFixed(1)} deg (true ${truth.toFixed(1)}), confidence ${w.confidence.toFixed(2)}`);
  await page.waitForFunction(() => { const t = window.spiketrack.audio.turns[0]; return t && t.status !== 'turning' && t.status !== 'waiting for odometry'; },
    null, { timeout: 20000 });
  const turn = await page.evaluate(() => ({ ...window.spiketrack.audio.turns[0] }));
  const turned = wrap(((turn.yaw1 - turn.yaw0) * 180) / Math.PI);
  check(turn.status === 'done' && Math.abs(wrap(turned - turn.bearing_deg)) <= 5,
    `the robot turned ${turned.toFixed(1)} deg for a bearing of ${turn.bearing_deg.toFixed(1)} in ${(turn.ms / 1000).toFixed(2)} s (${turn.status})`);
  // read at the end of the turn (the clip loops: the next wake starts another turn later)
  check(/drag a box/.test(turn.hint), `it hands over to target selection: "${turn.hint}"`);
  await page.click('#listen-stop');
  await page.screenshot({ path: path.join(outDir, 'audio.png') });
  const errors = await page.evaluate(() => window.spiketrack.audio.errors.concat(window.spiketrack.errors));
  check(errors.length === 0, `no errors reported on the page ${JSON.stringify(errors)}`);
} finally {
  await ctx.close();
  proc.kill('SIGTERM');
  fs.rmSync(userDir, { recursive: true, force: true });
}
if (failed) { console.log(`${failed} check(s) failed`); process.exit(1); }
