// The page's throughput at a real camera's rate (a benchmark, not a timed test): Chromium's fake webcam
// plays a clip at its own frame rate (tests/web/make_clip.py; 30 fps in tests/web/throughput.sh),
// the ground-truth box is dragged on one of its first frames, and for SECONDS the page tracks what
// the camera gives it. Reports the tracked frames per second (what the user sees move), the share of
// the camera's frames tracked, the worker's own median per frame (the tracker, crop to decode) and
// the mean IoU of the tracked frames against the clip's ground truth (that the page tracked, not how
// well: the clip's frames skipped by a slow tracker are larger moves for it).
// Usage: node tests/web/throughput.mjs CLIP.y4m CLIP.json OUT_DIR [SECONDS]. Prints one JSON line last.
import fs from 'node:fs';
import { dragTruth, iou, launch, removeProfiles, servePage } from './harness.mjs';

const [clip, gtFile, outDir, seconds = '20'] = process.argv.slice(2);
const gt = JSON.parse(fs.readFileSync(gtFile, 'utf8'));
fs.mkdirSync(outDir, { recursive: true });
const { server, base } = await servePage();
const ctx = await launch(clip, outDir);
const page = ctx.pages()[0] || await ctx.newPage();
page.on('pageerror', (e) => console.log('page exception:', e.message));
await page.goto(`${base}/?tags=1`);
await page.waitForFunction(() => /spiketrack_nano/.test(document.getElementById('model-info').textContent), null, { timeout: 60000 });
const model = await page.textContent('#model-info');
await page.click('#camera-start');
await page.waitForFunction(() => window.spiketrack.frames > 2, null, { timeout: 20000 });
await dragTruth(page, gt, true);
// from the first tracked frames on (the template pass and the first search are not the steady state)
await page.waitForFunction(() => window.spiketrack.log.length >= 3, null, { timeout: 60000 });
const first = await page.evaluate(() => window.spiketrack.log.length);
const t0 = Date.now();
await new Promise((r) => setTimeout(r, 1000 * Number(seconds)));
const log = await page.evaluate(() => window.spiketrack.log.slice());
const wall = (Date.now() - t0) / 1000;
const win = log.slice(first);
const ms = win.map((e) => e.ms).sort((a, b) => a - b);
const ious = win.filter((e) => e.tag !== null && gt.gt[e.tag]).map((e) => iou(e.box, gt.gt[e.tag]));
const result = {
  model: model.trim(), clip_fps: gt.fps, seconds: Number(wall.toFixed(2)), tracked: win.length,
  tracked_fps: Number((win.length / wall).toFixed(2)),
  camera_share: Number((win.length / (wall * gt.fps)).toFixed(3)),
  worker_median_ms: ms.length ? Number(ms[ms.length >> 1].toFixed(1)) : null,
  mean_iou: ious.length ? Number((ious.reduce((a, b) => a + b, 0) / ious.length).toFixed(3)) : null,
};
await ctx.close();
server.close();
removeProfiles(outDir);
console.log(`${result.model}: ${result.tracked} frames tracked in ${result.seconds} s of a ${result.clip_fps} fps camera: ` +
  `${result.tracked_fps} fps (${(100 * result.camera_share).toFixed(0)} % of its frames), the worker's median ` +
  `${result.worker_median_ms} ms per frame, mean IoU ${result.mean_iou}`);
console.log(JSON.stringify(result));
if (win.length < 3) { console.log('FAIL: the page tracked fewer than 3 frames'); process.exit(1); }
