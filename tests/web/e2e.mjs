// The page end to end in Debian's Chromium, driven by playwright-core: a fake webcam plays a Y4M clip
// of a real sequence (tests/web/make_clip.py, frame index tags in the corner), the test drags the
// ground-truth box through the UI, lets the default model track (SNN, in the worker), reads the boxes
// back from the page and scores them against the ground truth; then the robot panel against a
// recording rosbridge server (Twists at the set rate while following, a zero after the e-stop and
// before the socket closes); then the bad inputs (a box of zero size, a corrupt model file, the
// worker crashing, a denied camera) leave the page saying what happened and usable, and a fusion
// model (models/fused/) turns the fusion switch on. The charts (firing rates, energy, fps; the fusion
// model's motion map and mask) are drawn and redrawn as frames come. Saves screenshots (the page,
// the charts). Usage: node tests/web/e2e.mjs CLIP.y4m CLIP.json OUT_DIR
import { createRequire } from 'node:module';
import fs from 'node:fs';
import path from 'node:path';
import { chromium } from 'playwright-core';
import { chromiumFlags, dragTruth as drag, iou, launch, removeProfiles, servePage, webRoot as root } from './harness.mjs';

const require = createRequire(new URL('../gateway/', import.meta.url));
const { WebSocketServer } = require('ws');
const [clip, gtFile, outDir] = process.argv.slice(2);
const gt = JSON.parse(fs.readFileSync(gtFile, 'utf8'));
fs.mkdirSync(outDir, { recursive: true });
let failed = 0;
const check = (ok, what) => { console.log(`${ok ? 'ok  ' : 'FAIL'} ${what}`); if (!ok) failed++; };
const sleep = (ms) => new Promise((r) => setTimeout(r, ms));

// the page, served as files (what `spiketrack-gateway --web web` does)
const { server, base } = await servePage();

// a recording rosbridge server
const got = [];
const wss = new WebSocketServer({ port: 0, host: '127.0.0.1' });
await new Promise((r) => wss.once('listening', r));
wss.on('connection', (s) => s.on('message', (d) => got.push({ t: Date.now(), m: JSON.parse(String(d)) })));
const rosUrl = `ws://127.0.0.1:${wss.address().port}`;

const flags = chromiumFlags(clip);
const ctx = await launch(clip, outDir);
const page = ctx.pages()[0] || await ctx.newPage();
page.on('console', (m) => { if (m.type() === 'error') console.log('page error:', m.text()); });
page.on('pageerror', (e) => console.log('page exception:', e.message));
const errors = () => page.evaluate(() => window.spiketrack.errors.slice());

await page.goto(`${base}/?tags=1`);
await page.waitForFunction(() => /spiketrack_nano/.test(document.getElementById('model-info').textContent), null, { timeout: 60000 });
check(true, `the default model loads in the worker: ${await page.textContent('#model-info')}`);
// the default is RGB only (its fusion module was taken out): the page says so and offers no switch
check(/RGB only/.test(await page.textContent('#model-info')) && await page.isDisabled('#fusion'),
  'the default model is RGB only and the fusion switch is disabled');
await page.click('#camera-start');
await page.waitForFunction(() => window.spiketrack.frames > 2, null, { timeout: 20000 });

// drag the ground-truth box of the frame on screen (tests/web/harness.mjs)
const dragTruth = (early) => drag(page, gt, early);
await dragTruth(true);

// track the rest of this pass of the clip
const t0 = Date.now();
await page.waitForFunction((n) => {
  const l = window.spiketrack.log;
  return l.length > 2 && (l[l.length - 1].tag >= n - 3 || l[l.length - 1].tag < l[0].tag);
}, gt.frames, { timeout: 90000, polling: 200 });
const log = await page.evaluate(() => window.spiketrack.log.slice());
const pass = [];
for (const e of log) { if (pass.length && e.tag < pass[pass.length - 1].tag) break; pass.push(e); }
const ious = pass.map((e) => iou(e.box, gt.gt[e.tag]));
const good = ious.filter((v) => v >= 0.5).length;
const fps = pass.length / ((Date.now() - t0) / 1000);
console.log(`tracked ${pass.length} frames (tags ${pass[0].tag}..${pass[pass.length - 1].tag}), IoU >= 0.5 on ${good}, mean IoU ${(ious.reduce((a, b) => a + b, 0) / ious.length).toFixed(3)}, ~${fps.toFixed(1)} fps`);
const ms = pass.map((e) => e.ms).sort((a, b) => a - b);
console.log(`the worker's tracker: median ${ms[ms.length >> 1].toFixed(1)} ms per frame (crop to decode, its own clock)`);
console.log('first frames:', pass.slice(0, 3).map((e) => `tag ${e.tag} box ${e.box.map((v) => v.toFixed(0))} gt ${gt.gt[e.tag]}`).join('; '));
check(pass.length >= 10, 'the page tracked at least 10 frames of the clip');
check(good >= 0.7 * pass.length, 'IoU >= 0.5 with the ground truth on most (70 %) of the tracked frames');
// the energy is 4.6 pJ per MAC + 0.9 pJ per AC and membrane update (models/MODEL_CARD.md), and the
// ANN's beside it
const joules = (e) => (4.6 * e.macs + 0.9 * (e.acs + e.membrane_updates)) * 1e-12;
check(pass.every((e) => e.ann_energy_j > 0 && e.acs > 0 && e.membrane_updates > 0
                 && Math.abs(e.energy_j - joules(e)) <= 1e-9 * e.energy_j),
      'every frame reports its energy (MACs, ACs and membrane updates at 4.6 / 0.9 pJ) and the ANN\'s');
await page.screenshot({ path: path.join(outDir, 'screenshot.png') });

// the charts (web/charts.js): each canvas has ink (pixels other than its background) and changes
// between two samples a few tracked frames apart; `bg` is the chart's background colour
async function sampleCharts(ids) {
  return page.evaluate((ids) => ids.map(([id, bg]) => {
    const c = document.getElementById(id);
    const d = c.getContext('2d').getImageData(0, 0, c.width, c.height).data;
    let ink = 0, hash = 2166136261;
    for (let i = 0; i < d.length; i += 4) {
      const a = d[i + 3] / 255; // composited over the background, as seen
      const px = [0, 1, 2].map((k) => Math.round(d[i + k] * a + bg[k] * (1 - a)));
      if (px.some((v, k) => Math.abs(v - bg[k]) > 8)) ink++;
      hash = Math.imul(hash ^ (px[0] | (px[1] << 8) | (px[2] << 16)), 16777619);
    }
    return { id, ink, hash, pixels: d.length / 4 };
  }), ids);
}
async function chartsUpdate(ids, what) {
  const next = async (frames) => {
    const n = await page.evaluate(() => window.spiketrack.tracked);
    await page.waitForFunction((n) => window.spiketrack.tracked >= n, n + frames, { timeout: 30000, polling: 100 });
    await page.evaluate(() => new Promise((r) => requestAnimationFrame(() => requestAnimationFrame(r)))); // drawn
    return sampleCharts(ids);
  };
  const a = await next(1), b = await next(2);
  for (let i = 0; i < ids.length; i++) {
    check(a[i].ink > 0 && b[i].ink > 0 && a[i].hash !== b[i].hash,
      `${what}: #${ids[i][0]} is drawn (${a[i].ink}, ${b[i].ink} of ${a[i].pixels} pixels inked) and redrawn a few frames later`);
  }
}
const WHITE = [255, 255, 255], BLACK = [0, 0, 0];
// The mask view follows the mask: sampled after each tracked frame (only when the charts have drawn
// the values they hold), its canvas changes wherever the values' range moved (at the 4 decimals it
// writes) and stays the same where the values did not; the range must move at least twice within
// `frames` tracked frames.
async function maskFollows(what, frames = 60) {
  const samples = [];
  for (let f = 0; f < frames && samples.filter((s) => s.moved).length < 2; f++) {
    const n = await page.evaluate(() => window.spiketrack.tracked);
    await page.waitForFunction((n) => window.spiketrack.tracked > n, n, { timeout: 30000, polling: 50 });
    const s = await page.evaluate(() => new Promise((r) => requestAnimationFrame(() => requestAnimationFrame(() => {
      const ch = window.spiketrack.charts;
      if (ch.dirty.has('mask') || !ch.maps.mask) return r(null); // the canvas lags the values: skip
      const c = document.getElementById('mask');
      const d = c.getContext('2d').getImageData(0, 0, c.width, c.height).data;
      let hash = 2166136261, ink = 0; // ink: pixels other than the black background, as seen
      for (let i = 0; i < d.length; i++) hash = Math.imul(hash ^ d[i], 16777619);
      for (let i = 0; i < d.length; i += 4) if (Math.max(d[i], d[i + 1], d[i + 2]) * d[i + 3] / 255 > 8) ink++;
      r({ hash, ink, values: Array.from(ch.maps.mask.values) });
    }))));
    if (!s) continue;
    const last = samples[samples.length - 1];
    const fin = s.values.filter(Number.isFinite);
    s.label = `${Math.min(...fin).toFixed(4)} .. ${Math.max(...fin).toFixed(4)}`; // the range the view writes
    if (last) {
      s.moved = s.label !== last.label; // its text must change, whatever the colours' rounding does
      s.same = s.values.every((v, i) => Object.is(v, last.values[i]));
      s.redrawn = s.hash !== last.hash;
    }
    samples.push(s);
  }
  const pairs = samples.slice(1);
  const moved = pairs.filter((s) => s.moved), same = pairs.filter((s) => s.same);
  const inked = samples.filter((s) => s.ink > 0).length;
  check(samples.length > 0 && inked === samples.length && moved.length >= 2 && moved.every((s) => s.redrawn)
    && same.every((s) => !s.redrawn),
    `${what}: the mask is drawn (ink in ${inked} of ${samples.length} samples) and its view follows its values (${pairs.length} pairs of samples: the range moved in ${moved.length}, `
    + `the view changed in ${moved.filter((s) => s.redrawn).length} of them; the same values in ${same.length}, `
    + `the same view in ${same.filter((s) => !s.redrawn).length})`);
}
await chartsUpdate([['c-rates', WHITE], ['c-energy', WHITE], ['c-fps', WHITE]], 'the charts');
const drawn = await page.evaluate(() => ({ draws: window.spiketrack.charts.draws, tracked: window.spiketrack.tracked }));
check(drawn.draws <= drawn.tracked + 3, `the charts draw once per animation frame at most, not per message (${drawn.draws} draws for ${drawn.tracked} frames)`);
const layers = await page.evaluate(() => window.spiketrack.charts.sites.length);
check(layers >= 10 && await page.isHidden('#views'), `the bars show the ${layers} firing sites of the search pass; the RGB-only model shows no motion views`);
await page.locator('#charts').screenshot({ path: path.join(outDir, 'charts.png') });
await page.screenshot({ path: path.join(outDir, 'page.png'), fullPage: true });

// the robot panel
await page.fill('#gateway-url', rosUrl);
await page.click('#connect');
await page.waitForFunction(() => window.spiketrack.link.state === 'connected', null, { timeout: 10000 });
await page.click('#follow');
const f0 = Date.now();
await sleep(3000);
const pubs = (from, to = Infinity) => got.filter((g) => g.t >= from && g.t < to && g.m.op === 'publish' && g.m.topic === '/cmd_vel');
const rate = pubs(f0 + 200, f0 + 2800).length / 2.6;
check(got.some((g) => g.m.op === 'advertise' && g.m.topic === '/cmd_vel' && g.m.type === 'geometry_msgs/Twist'), 'advertises /cmd_vel as geometry_msgs/Twist');
check(rate >= 7 && rate <= 13, `Twists arrive at the set 10 Hz while following (${rate.toFixed(1)} Hz)`);
const isZero = (m) => m.linear.x === 0 && m.angular.z === 0;
// the moment the page receives the click (a capturing listener runs before the button's handler; the
// page and this script read the same clock): playwright's dispatch may take a few follow ticks on a
// loaded machine, and those ticks were sent before the e-stop, legitimately
await page.evaluate(() => window.addEventListener('click', (e) => {
  if (e.target && e.target.id === 'estop') window.spiketrack.estopClickAt = Date.now();
}, true));
const e0 = Date.now();
await page.click('#estop');
await sleep(600);
const clickAt = await page.evaluate(() => window.spiketrack.estopClickAt);
// from the e-stop's own zero on, nothing but zeros; before it only ticks sent before the click
// arrived (received within 50 ms of it); the zero within 250 ms of the click
const after = pubs(e0);
const stopAt = after.findIndex((g) => isZero(g.m.msg));
const early = after.slice(0, Math.max(stopAt, 0));
check(typeof clickAt === 'number' && stopAt >= 0 && after.slice(stopAt).every((g) => isZero(g.m.msg))
      && early.every((g) => g.t < clickAt + 50) && after[stopAt].t - clickAt < 250,
      `the e-stop sends a zero Twist and nothing else after it (${after.length} after the click began, the page got the click ${clickAt - e0} ms after it began, ${early.length} tick(s) before it, the zero ${stopAt >= 0 ? after[stopAt].t - clickAt : '-'} ms after the click, non-zero after it: ${JSON.stringify(after.slice(Math.max(stopAt, 0)).filter((g) => !isZero(g.m.msg)).slice(0, 2).map((g) => g.m.msg))})`);
check(got.some((g) => g.t >= e0 && g.m.op === 'call_service' && g.m.service === '/gateway/estop'), 'the e-stop calls the gateway e-stop service');
await page.click('#follow');
await sleep(500);
const c0 = Date.now();
await page.click('#disconnect');
await sleep(500);
const last = pubs(c0);
check(last.length > 0 && isZero(last[last.length - 1].m.msg), 'a zero Twist is the last message before the socket closes');

// auto mode: a given bearing (the page's test hook; a wake from the microphone takes the same path,
// tests/web/audio_e2e.mjs), no robot connected (no odometry: no turn), the detector finds the man,
// the session picks him and tracks
await page.click('#auto-start');
await page.waitForFunction(() => window.spiketrack.ready && window.spiketrack.ready.detector, null, { timeout: 60000 });
await sleep(300);
await page.evaluate(() => window.spiketrack.autoWake(0));
await page.waitForFunction(() => window.spiketrack.phases.some((p) => p.phase === 'tracking' || p.phase === 'holding'), null, { timeout: 60000 });
const autoPhases = await page.evaluate(() => window.spiketrack.phases.map((p) => p.phase));
const autoDets = await page.evaluate(() => window.spiketrack.detections);
const picked = await page.evaluate(() => window.spiketrack.selected);
// the wake at bearing 0 (no odometry: no turn) puts the session in `detecting`; the frame that finds
// the man is already `initialising`
const iListen = autoPhases.indexOf('listening'), iInit = autoPhases.indexOf('initialising');
const man = picked && picked.tag !== null ? gt.gt[picked.tag] : null;
const inside = man && picked.box[0] <= man[0] + 2 && picked.box[1] <= man[1] + 2
  && picked.box[0] + picked.box[2] >= man[0] + man[2] - 2;
check(iListen >= 0 && iInit > iListen && autoDets.some((d) => d.class === 'person') && picked && picked.reason === 'sound' && inside,
      `auto mode: listening, a wake, the person detected and picked at the sound's bearing (${picked && picked.reason}), tracking (${autoPhases.join(' > ')}; ${autoDets.length} detection(s); box ${picked && picked.box.map((v) => v.toFixed(0))} around the ground truth's face ${man})`);
await page.click('#auto-stop');

// bad inputs
const before = (await errors()).length;
await page.locator('#overlay').scrollIntoViewIfNeeded();
const ob2 = await page.locator('#overlay').boundingBox();
await page.mouse.move(ob2.x + 50, ob2.y + 50);
await page.mouse.down();
await page.mouse.up();
check((await errors()).slice(before).some((m) => /too small/.test(m)), 'a box of zero size is refused with a message');
await page.setInputFiles('#model-file', [
  { name: 'bad.json', mimeType: 'application/json', buffer: Buffer.from('{"name": "broken"') },
  { name: 'bad.safetensors', mimeType: 'application/octet-stream', buffer: Buffer.from('not a model') },
]);
await page.click('#apply');
await page.waitForFunction(() => window.spiketrack.errors.some((m) => /loading the model/.test(m)), null, { timeout: 20000 });
await page.waitForFunction(() => /spiketrack_nano/.test(document.getElementById('model-info').textContent), null, { timeout: 60000 });
check(true, 'a corrupt model file is reported and the page falls back to the default model');
// a fusion model (models/fused/: the default with the paper's fusion in front) enables the switch
const fused = path.join(root, '..', 'models', 'fused', 'spiketrack_nanoban_onoff_fusion');
await page.setInputFiles('#model-file', [fused + '.json', fused + '.safetensors']);
await page.click('#apply');
await page.waitForFunction(() => /_fusion: .*motion fusion on/.test(document.getElementById('model-info').textContent), null, { timeout: 60000 });
check(!(await page.isDisabled('#fusion')), `a fusion model runs with the fusion and its switch enabled: ${await page.textContent('#model-info')}`);
// its motion map and fusion mask are drawn beside the charts while it tracks
check(await page.isVisible('#views'), 'the fusion model shows the motion map and the fusion mask');
await dragTruth(false);
await chartsUpdate([['motion', BLACK], ['c-rates', WHITE]], 'the fusion model');
// its trained mask is 1 to 4 decimals (the channel attention's ReLUs are off on this clip): drawn,
// flat, with its value written; a fixture with random fusion weights shows one that moves
const [mask] = await sampleCharts([['mask', BLACK]]);
check(mask.ink > 0, `the fusion model's mask is drawn (${mask.ink} pixels inked: its value)`);
await page.locator('#charts').screenshot({ path: path.join(outDir, 'charts_fusion.png') });
const fixture = path.join(root, '..', 'crate', 'spiketrack', 'tests', 'fixtures', 'alex_fusion', 'model');
await page.setInputFiles('#model-file', [fixture + '.json', fixture + '.safetensors']);
await page.click('#apply');
await page.waitForFunction(() => /alex_fusion: .*motion fusion on/.test(document.getElementById('model-info').textContent), null, { timeout: 60000 });
await dragTruth(false);
// the random fusion's mask changes only with the motion map inside the search crop, which is empty
// on some stretches of the clip (CI once saw the same mask 6 frames apart): so the check follows the
// mask's values, frame by frame, and asks that the view changes exactly when they do
await chartsUpdate([['motion', BLACK]], 'a fusion fixture with random weights');
await maskFollows('a fusion fixture with random weights');
await page.setInputFiles('#model-file', []);
await page.click('#apply');
await page.waitForFunction(() => /RGB only/.test(document.getElementById('model-info').textContent), null, { timeout: 60000 });
check(await page.isDisabled('#fusion') && await page.isHidden('#views'), 'back on the default, the switch is disabled again and the views hidden');
await page.evaluate(() => window.spiketrack.worker.dispatchEvent(new ErrorEvent('error', { message: 'simulated crash' })));
await page.waitForFunction(() => window.spiketrack.errors.some((m) => /worker stopped/.test(m)), null, { timeout: 5000 });
await page.waitForFunction(() => /spiketrack_nano/.test(document.getElementById('model-info').textContent), null, { timeout: 60000 });
const n0 = await page.evaluate(() => window.spiketrack.log.length);
await page.locator('#overlay').scrollIntoViewIfNeeded();
const ob3 = await page.locator('#overlay').boundingBox();
await page.mouse.move(ob3.x + 60, ob3.y + 40);
await page.mouse.down();
await page.mouse.move(ob3.x + 100, ob3.y + 100, { steps: 3 });
await page.mouse.up();
await page.waitForFunction((n) => window.spiketrack.log.length > 0 && window.spiketrack.log.length !== n, n0, { timeout: 30000 });
check(true, 'after a worker crash the page restarts it and tracks again');
await ctx.close();

// a denied camera: no fake-UI auto-accept, permission refused
const ctx2 = await chromium.launchPersistentContext(fs.mkdtempSync(path.join(outDir, 'profile-')), {
  executablePath: process.env.CHROMIUM || '/usr/bin/chromium', args: flags, permissions: [],
});
const p2 = ctx2.pages()[0] || await ctx2.newPage();
await p2.goto(base);
await p2.click('#camera-start');
await p2.waitForFunction(() => !document.getElementById('error').hidden, null, { timeout: 20000 });
const msg = await p2.textContent('#error');
check(/camera/i.test(msg), `a denied camera is reported: "${msg}"`);
check(await p2.isEnabled('#camera-start'), 'and the page stays usable (Start camera can be pressed again)');
await ctx2.close();

server.close();
wss.close();
removeProfiles(outDir);
if (failed) { console.log(`${failed} check(s) failed`); process.exit(1); }
console.log('web e2e: all checks passed');
