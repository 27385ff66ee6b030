// The tracker's Web Worker: every computation is the wasm core's (web/pkg, built by web/build.sh).
// Messages in:  {type: 'configure', mode ('snn', 'snn:layerwise' or 'ann'), timesteps, fusion, model: null | {json, weights}}
//               {type: 'select', box: {x, y, w, h}}  the next two frames initialise motion and the
//                                                    template; tracking starts at the third
//               {type: 'reset'}
//               {type: 'frame', id, width, height, rgba: ArrayBuffer}  (transferred)
// Messages out: {type: 'ready', model, mode, timesteps, schedule, fusion}
//               {type: 'frame', id, phase, result?, motion?, mask?, rgba}  (one reply per frame: back-pressure;
//               the frame buffer is handed back for reuse)
//               {type: 'error', message, during}
import init, { WebTracker } from './pkg/spiketrack_web.js';

const ready = init();
let tracker = null;
let phase = 'idle'; // idle -> observe -> init -> track
let box = null;

function fail(during, e) {
  postMessage({ type: 'error', during, message: (e && e.message) || String(e) });
}

function configure(m) {
  const old = tracker;
  const t = m.model
    ? new WebTracker(m.model.json, new Uint8Array(m.model.weights), m.mode, m.timesteps)
    : WebTracker.default_model(m.mode, m.timesteps);
  if (!m.fusion && t.fusion) t.enable_fusion(false);
  tracker = t;
  if (old) old.free();
  phase = 'idle';
  postMessage({ type: 'ready', model: t.model_name, mode: t.mode, timesteps: t.timesteps, schedule: t.schedule, fusion: t.fusion });
}

function onFrame(m) {
  const px = new Uint8Array(m.rgba);
  const reply = { type: 'frame', id: m.id, phase };
  if (!tracker) return reply;
  if (phase === 'observe') {
    tracker.observe(px, m.width, m.height);
    phase = 'init';
  } else if (phase === 'init') {
    phase = 'idle'; // until init succeeds
    tracker.init(px, m.width, m.height, box.x, box.y, box.w, box.h);
    phase = 'track';
  } else if (phase === 'track') {
    const r = tracker.track(px, m.width, m.height);
    reply.result = {
      x: r.x, y: r.y, w: r.w, h: r.h, score: r.score, energy_j: r.energy_j, ann_energy_j: r.ann_energy_j,
      macs: r.macs, acs: r.acs, membrane_updates: r.membrane_updates, spikes: r.spikes, crop_ms: r.crop_ms, motion_ms: r.motion_ms,
      fusion_ms: r.fusion_ms, network_ms: r.network_ms, decode_ms: r.decode_ms, linear_x: r.linear_x, angular_z: r.angular_z,
      bearing_rad: r.bearing_rad, distance_m: r.distance_m,
    };
    r.free();
    if (m.views) {
      reply.motion = tracker.motion_rgba().buffer;
      reply.mask = tracker.mask_rgba().buffer;
      reply.maskSize = tracker.mask_size;
    }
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
    else if (m.type === 'select') { box = m.box; phase = 'observe'; }
    else if (m.type === 'reset') { phase = 'idle'; if (tracker) tracker.reset(); }
    else if (m.type === 'frame') {
      let reply;
      try {
        reply = onFrame(m);
      } catch (err) {
        const during = phase === 'idle' ? 'starting the track' : 'tracking';
        phase = 'idle';
        if (tracker) tracker.reset();
        fail(during, err);
        reply = { type: 'frame', id: m.id, phase: 'idle' };
      }
      reply.phase = phase;
      reply.rgba = m.rgba;
      const transfer = [m.rgba];
      if (reply.motion) transfer.push(reply.motion);
      if (reply.mask) transfer.push(reply.mask);
      postMessage(reply, transfer);
    }
  } catch (err) {
    fail(m.type === 'configure' ? 'loading the model' : m.type, err);
  }
};
