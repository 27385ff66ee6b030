// The generated Node package (target/pkg-node, built by web/build.sh) runs a session over a synthetic moving
// square: the same bindings the page uses, through wasm-bindgen's JS glue and its TypeScript-typed API
// (decoding the fixture PNGs in Node would need a dependency).
const assert = require('node:assert');
const fs = require('node:fs');
const path = require('node:path');
const root = path.join(__dirname, '..', '..');
const { WebSession } = require(path.join(root, 'target', 'pkg-node', 'spiketrack_web.js'));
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
const t = new WebSession(json, weights, 'snn', 4);
assert.strictEqual(t.frame(frame(58, 59), W, H, 0).phase, 'idle', 'frames before a selection feed the motion source');
t.select(48, 48, 24, 24);
const r0 = t.frame(frame(60, 60), W, H, 0.033);
assert.strictEqual(r0.phase, 'initialising');
const r = t.frame(frame(63, 61), W, H, 0.067);
const [x, y, w, h] = r.box;
assert.ok(Number.isFinite(x) && w > 0 && h > 0, 'a box');
assert.ok(['tracking', 'holding', 'lost'].includes(r.phase), r.phase);
assert.ok(r.macs > 0 && r.acs > 0 && r.energy_j > 0 && r.spikes > 0 && r.membrane_updates > 0, 'SNN op counts and energy');
assert.strictEqual(r.schedule, 'time_stepped');
assert.ok(Number.isFinite(r.cmd.linear_x) && Number.isFinite(r.cmd.angular_z), 'a velocity command');
assert.throws(() => t.frame(frame(60, 60), W + 1, H, 0.1), /frame buffer has/, 'wrong size is a JS Error with the core message');
assert.strictEqual(t.phase, 'idle', 'an error drops the target');
assert.throws(() => new WebSession('{', weights, 'ann', 0), /invalid model config/);
assert.throws(() => t.select(10, 10, 0, 5), /zero or negative area/);
t.select(48, 48, 24, 24);
t.frame(frame(60, 60), W, H, 0.2);
assert.ok(t.frame(frame(64, 62), W, H, 0.233).box[2] > 0, 'usable after errors');
console.log(`ok: Node package: record ${JSON.stringify({ phase: r.phase, box: r.box.map((v) => +v.toFixed(1)), macs: r.macs, acs: r.acs })}, ${(r.energy_j * 1e6).toFixed(1)} µJ; errors are JS exceptions`);
