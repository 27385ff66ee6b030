// What the page's browser tests share (tests/web/e2e.mjs, tests/web/throughput.mjs): the page served
// as files (what `spiketrack-gateway --web web` does), Debian's Chromium with a fake webcam playing a
// Y4M clip (tests/web/make_clip.py: frame index tags in the corner), and a drag of the ground-truth
// box through the UI.
import fs from 'node:fs';
import http from 'node:http';
import path from 'node:path';
import { chromium } from 'playwright-core';

export const webRoot = path.join(path.dirname(new URL(import.meta.url).pathname), '..', '..', 'web');

/** Serves web/ on a free local port: `{ server, base }`. */
export async function servePage(root = webRoot) {
  const types = { '.html': 'text/html', '.js': 'text/javascript', '.css': 'text/css', '.wasm': 'application/wasm', '.json': 'application/json' };
  const server = http.createServer((req, res) => {
    const p = path.join(root, decodeURIComponent(new URL(req.url, 'http://x').pathname));
    const f = p.endsWith('/') ? path.join(p, 'index.html') : p;
    if (!f.startsWith(root) || !fs.existsSync(f)) { res.writeHead(404); res.end(); return; }
    res.writeHead(200, { 'content-type': types[path.extname(f)] || 'application/octet-stream' });
    fs.createReadStream(f).pipe(res);
  });
  await new Promise((r) => server.listen(0, '127.0.0.1', r));
  return { server, base: `http://127.0.0.1:${server.address().port}` };
}

/** Chromium's flags for a headless run whose fake webcam plays `clip` (no camera prompt: see `launch`). */
export function chromiumFlags(clip) {
  return ['--headless', '--no-sandbox', '--disable-gpu', '--disable-quic', '--no-first-run',
    '--disable-background-networking', '--disable-component-update', '--disable-sync',
    '--use-fake-device-for-media-stream', `--use-file-for-fake-video-capture=${clip}`];
}

/** A persistent Chromium context in a fresh profile under `outDir` with the camera granted. */
export async function launch(clip, outDir) {
  const userDir = fs.mkdtempSync(path.join(outDir, 'profile-'));
  return chromium.launchPersistentContext(userDir, {
    executablePath: process.env.CHROMIUM || '/usr/bin/chromium',
    args: [...chromiumFlags(clip), '--use-fake-ui-for-media-stream'],
    viewport: { width: 1100, height: 700 },
  });
}

/** Drags the ground-truth box of the frame on screen (`gt` from make_clip.py). The clip loops;
 * `early`: waits for one of its first frames, so that a whole pass of the clip follows. */
export async function dragTruth(page, gt, early) {
  const upTo = early ? 6 : gt.frames;
  await page.waitForFunction((n) => window.spiketrack.tag !== null && window.spiketrack.tag < n, upTo, { timeout: 40000 });
  const tag = await page.evaluate(() => window.spiketrack.tag);
  const [x, y, w, h] = gt.gt[tag];
  await page.locator('#overlay').scrollIntoViewIfNeeded();
  const ob = await page.locator('#overlay').boundingBox();
  const sx = ob.width / gt.width, sy = ob.height / gt.height;
  await page.mouse.move(ob.x + x * sx, ob.y + y * sy);
  await page.mouse.down();
  await page.mouse.move(ob.x + (x + w / 2) * sx, ob.y + (y + h / 2) * sy, { steps: 3 });
  await page.mouse.move(ob.x + (x + w) * sx, ob.y + (y + h) * sy, { steps: 3 });
  await page.mouse.up();
}

/** Intersection over union of two `[x, y, w, h]` boxes. */
export function iou(a, b) {
  const ix = Math.max(0, Math.min(a[0] + a[2], b[0] + b[2]) - Math.max(a[0], b[0]));
  const iy = Math.max(0, Math.min(a[1] + a[3], b[1] + b[3]) - Math.max(a[1], b[1]));
  return ix * iy / (a[2] * a[3] + b[2] * b[3] - ix * iy);
}

/** Removes the `profile-*` folders `launch` made under `outDir`. */
export function removeProfiles(outDir) {
  for (const d of fs.readdirSync(outDir)) if (d.startsWith('profile-')) fs.rmSync(path.join(outDir, d), { recursive: true, force: true });
}
