// The generated Node package (target/pkg-node, built by web/build.sh) tracks a synthetic moving square: the
// same bindings the page uses, through wasm-bindgen's JS glue and its TypeScript-typed API
// (decoding the fixture PNGs in Node would need a dependency).
const assert = require('node:assert');
const fs = require('node:fs');
const path = require('node:path');
const root = path.join(__dirname, '..', '..');
const { WebTracker } = require(path.join(root, 'target', 'pkg-node', 'spiketrack_web.js'));
const fx = path.join(root, 'crate', 'spiketrack', 'tests', 'fixtures', 'alex_tiny');
const json = fs.readFileSync(path.join(fx, 'model.json'), 'utf8');
const weights = fs.readFileSync(path.join(fx, 'model.safetensors'));
const W = 160, H = 120;
function frame(cx, cy) {
  const px = new Uint8Array(W * H * 4);
  for (let y = 0; y < H; y++) for (let x = 0; x < W; x++) {
    const i = (y * W + x) * 4;
    const inside = Math.abs(x - cx) < 12 && Math.abs(y - cy) < 12;
    const checker = ((x >> 3) + (y >> 3)) & 1;
    px[i] = inside ? 230 : 60 + 40 * checker; px[i + 1] = inside ? 40 : 70; px[i + 2] = inside ? 40 : 80 + 30 * checker; px[i + 3] = 255;
  }
  return px;
}
const t = new WebTracker(json, weights, 'snn', 4);
t.init(frame(60, 60), W, H, 48, 48, 24, 24);
const r = t.track(frame(63, 61), W, H);
assert.ok(Number.isFinite(r.x) && r.w > 0 && r.h > 0, 'a box');
assert.ok(r.macs > 0 && r.acs > 0 && r.energy_j > 0 && r.spikes > 0, 'SNN op counts and energy');
assert.ok(Number.isFinite(r.linear_x) && Number.isFinite(r.angular_z), 'a velocity command');
assert.throws(() => t.track(frame(60, 60), W + 1, H), /frame buffer has/, 'wrong size is a JS Error with the core message');
assert.throws(() => new WebTracker('{', weights, 'ann', 0), /invalid model config/);
assert.throws(() => t.init(frame(60, 60), W, H, 10, 10, 0, 5), /zero or negative area/);
assert.ok(t.track(frame(64, 62), W, H).w > 0, 'usable after errors');
console.log(`ok: Node package: box [${[r.x, r.y, r.w, r.h].map((v) => v.toFixed(1))}], ${r.macs} MACs, ${r.acs} ACs, ${(r.energy_j * 1e6).toFixed(1)} µJ; errors are JS exceptions`);
