// One record type: the web bindings (target/pkg-node's WebSession) and the CLI (`spiketrack track
// - --json` on the same frames as a full-range mono Y4M, so R = G = B = Y exactly) give the same
// per-frame records for the same frames: the same keys, phases, boxes, scores, op counts, energy and
// commands (stage times aside). Usage: node tests/web/record_parity.cjs [path/to/spiketrack]
const assert = require('node:assert');
const fs = require('node:fs');
const path = require('node:path');
const { execFileSync } = require('node:child_process');
const root = path.join(__dirname, '..', '..');
const bin = process.argv[2] || path.join(root, 'target', 'release', 'spiketrack');
const { WebSession } = require(path.join(root, 'target', 'pkg-node', 'spiketrack_web.js'));
const fx = path.join(root, 'crate', 'spiketrack', 'tests', 'fixtures', 'alex_tiny');
const json = fs.readFileSync(path.join(fx, 'model.json'), 'utf8');
const weights = fs.readFileSync(path.join(fx, 'model.safetensors'));
const W = 160, H = 120, N = 8;
function grey(k) {
  const g = new Uint8Array(W * H);
  const cx = 60 + 3 * k, cy = 60 + k;
  for (let y = 0; y < H; y++) for (let x = 0; x < W; x++) {
    const inside = Math.abs(x - cx) < 12 && Math.abs(y - cy) < 12;
    g[y * W + x] = inside ? 220 : 50 + 40 * (((x >> 3) + (y >> 3)) & 1);
  }
  return g;
}
const frames = Array.from({ length: N }, (_, k) => grey(k));
const y4m = [Buffer.from(`YUV4MPEG2 W${W} H${H} F30:1 Cmono XCOLORRANGE=FULL\n`)];
for (const g of frames) { y4m.push(Buffer.from('FRAME\n')); y4m.push(Buffer.from(g)); }
const box = [48, 48, 24, 24];
// equal values; a number equal as f64, or as f32 (serde_json writes an f32 score in its shortest f32
// form, serde-wasm-bindgen hands over its exact f64 value)
function same(a, b) {
  if (typeof a === 'number' && typeof b === 'number') return a === b || Math.fround(a) === Math.fround(b);
  if (Array.isArray(a) && Array.isArray(b)) return a.length === b.length && a.every((v, i) => same(v, b[i]));
  if (a && b && typeof a === 'object' && typeof b === 'object') {
    const ka = Object.keys(a).sort(), kb = Object.keys(b).sort();
    return same(ka, kb) && ka.every((k) => same(a[k], b[k]));
  }
  return a === b;
}
for (const mode of ['ann', 'snn']) {
  const cli = execFileSync(bin, ['track', '-', '--model', path.join(fx, 'model.safetensors'), '--mode', mode,
    '--timesteps', '4', '--init', box.join(','), '--json'], { input: Buffer.concat(y4m), stdio: ['pipe', 'pipe', 'ignore'] })
    .toString().trim().split('\n').map((l) => JSON.parse(l));
  const s = new WebSession(json, weights, mode, 4);
  s.select(...box);
  const web = frames.map((g, k) => {
    const rgba = new Uint8Array(W * H * 4);
    for (let i = 0; i < W * H; i++) { rgba[4 * i] = rgba[4 * i + 1] = rgba[4 * i + 2] = g[i]; rgba[4 * i + 3] = 255; }
    return s.frame(rgba, W, H, k / 30);
  });
  assert.strictEqual(cli.length, N);
  for (let k = 0; k < N; k++) {
    const a = cli[k], b = web[k];
    assert.deepStrictEqual(Object.keys(a).sort(), Object.keys(b).sort(), `frame ${k}: the same keys`);
    for (const key of Object.keys(a)) {
      if (key === 'ms') continue; // clocks differ
      assert.ok(same(a[key], b[key]), `${mode} frame ${k}: ${key}: CLI ${JSON.stringify(a[key])}, web ${JSON.stringify(b[key])}`);
    }
  }
  console.log(`ok: ${mode}: ${N} records from the CLI and the web bindings are equal but for their stage times (phases ${[...new Set(cli.map((r) => r.phase))].join(', ')})`);
}
