// The tracker's Web Worker: every computation is the wasm core's `Session` (web/pkg, built by
// web/build.sh); this file only moves messages.
// Messages in:  {type: 'configure', mode ('snn', 'snn:layerwise' or 'ann'), timesteps, fusion, model: null | {json, weights},
//                detector: null | 'ann' | 'snn' (the embedded FastestDet for auto mode)}
//               {type: 'select', box: {x, y, w, h}}  the next frame gives the template (the frames
//                                                    before it fed the motion source); tracking
//                                                    starts on the one after
//               {type: 'listen'} | {type: 'stop'} | {type: 'reset'}
//               {type: 'wake', bearing_rad}          a wake from the audio worker (taken while listening)
//               {type: 'odometry', yaw_rad}          NaN: none
//               {type: 'tick', t_s}                  -> {type: 'turn', cmd} while turning
//               {type: 'frame', id, width, height, rgba: ArrayBuffer, t_s, views}  (transferred)
// Messages out: {type: 'ready', model, mode, timesteps, schedule, fusion, hasFusion}  (hasFusion: the
//                model has a fusion module; the default is RGB only)
//               {type: 'frame', id, phase, record?, sites?, rates?, motion?, motionSize?, mask?, maskSize?, rgba}
//               (one reply per frame: back-pressure; `record` is the core's per-frame record; the
//               buffer is handed back). On a tracked frame: `sites` the search pass's firing sites
//               (layer names, in order) and `rates` their spikes per neuron and step (Float32Array);
//               with the fusion on and `views`, `motion` a [cols, rows] = motionSize u8 map (255 ON,
//               128 OFF, 0 none; bytes) and `mask` the maskSize x maskSize fusion mask (float32s), ArrayBuffers.
//               {type: 'error', message, during}
import init, { WebSession } from './pkg/spiketrack_web.js';

const ready = init();
const VIEW_COLS = 160; // the motion map's width on the page
let session = null;

function fail(during, e) {
  postMessage({ type: 'error', during, message: (e && e.message) || String(e) });
}

function configure(m) {
  const old = session;
  const s = m.model
    ? new WebSession(m.model.json, new Uint8Array(m.model.weights), m.mode, m.timesteps)
    : WebSession.default_model(m.mode, m.timesteps);
  if (!m.fusion && s.fusion) s.enable_fusion(false);
  if (m.detector) s.use_detector('', new Uint8Array(0), m.detector, 0);
  session = s;
  if (old) old.free();
  postMessage({ type: 'ready', model: s.model_name, mode: s.mode, timesteps: s.timesteps, schedule: s.schedule, fusion: s.fusion,
                hasFusion: s.mask_size > 0, detector: s.detector });
}

function onFrame(m) {
  const reply = { type: 'frame', id: m.id, phase: session ? session.phase : 'idle' };
  if (!session) return reply;
  const r = session.frame(new Uint8Array(m.rgba), m.width, m.height, m.t_s);
  reply.record = r;
  reply.phase = r.phase;
  if (r.score === null) return reply; // no search pass on this frame
  reply.sites = session.firing_sites();
  reply.rates = session.firing_rates();
  if (m.views && session.fusion) {
    // small maps: the page draws them at thumbnail size
    const cols = Math.min(VIEW_COLS, m.width), rows = Math.max(1, Math.round((cols * m.height) / m.width));
    const motion = session.motion_map(cols, rows);
    if (motion.length === cols * rows) { reply.motion = motion.buffer; reply.motionSize = [cols, rows]; }
    const n = session.mask_size, mask = session.mask_values();
    if (n > 0 && mask.length === n * n) { reply.mask = mask.buffer; reply.maskSize = n; }
  }
  return reply;
}

onmessage = async (e) => {
  const m = e.data;
  try {
    await ready;
  } catch (err) {
    fail('loading the WebAssembly module', err);
    return;
  }
  try {
    if (m.type === 'configure') configure(m);
    else if (!session) return;
    else if (m.type === 'select') session.select(m.box.x, m.box.y, m.box.w, m.box.h);
    else if (m.type === 'reset') session.reset();
    else if (m.type === 'listen') session.listen();
    else if (m.type === 'stop') session.stop();
    else if (m.type === 'wake') postMessage({ type: 'woke', taken: session.wake(m.bearing_rad), phase: session.phase });
    else if (m.type === 'odometry') session.odometry(m.yaw_rad);
    else if (m.type === 'tick') {
      const cmd = session.tick(m.t_s);
      if (cmd) postMessage({ type: 'turn', cmd, phase: session.phase });
    } else if (m.type === 'frame') {
      let reply;
      try {
        reply = onFrame(m);
      } catch (err) {
        // the session dropped the target: the page sends zero
        fail(session.phase === 'idle' ? 'starting the track' : 'tracking', err);
        reply = { type: 'frame', id: m.id, phase: session.phase };
      }
      reply.rgba = m.rgba;
      const transfer = [m.rgba];
      if (reply.motion) transfer.push(reply.motion);
      if (reply.mask) transfer.push(reply.mask);
      if (reply.rates) transfer.push(reply.rates.buffer);
      postMessage(reply, transfer);
    }
  } catch (err) {
    fail(m.type === 'configure' ? 'loading the model' : m.type, err);
  }
};
