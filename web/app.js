// The page: camera -> worker (the wasm tracker) -> overlay, stats, views; tracker output -> robot link.
// No framework, no build step beyond web/build.sh (the wasm package in web/pkg).
//
// State for tests and debugging is on `window.spiketrack`: `log` holds one entry per tracked frame
// ({n, box, score, phase, energy_j, ann_energy_j, macs, acs, membrane_updates, ms, tag}; ms: the tracker's own stage times summed). With `?tags=1` the page reads a 16-bit frame index
// drawn into the frame's top-left corner (16 cells of 4x4 px, most significant first, white = 1), as
// the end-to-end test's synthetic camera clips carry; a real camera has no tags. The charts under the
// video (web/charts.js) are `window.spiketrack.charts`.
import { RobotLink } from './robot.js';
import { Charts } from './charts.js';
import { setupAudio, OdomFeed } from './audio.js';

const $ = (id) => document.getElementById(id);
const params = new URLSearchParams(location.search);
const state = {
  worker: null, configured: null, inFlight: false, fresh: false, stream: null, frames: 0, tracked: 0,
  lastResultAt: 0, fps: 0, phase: 'idle', tag: null, log: [], errors: [],
  auto: false, phases: [], detections: [], odom: null,
};
window.spiketrack = state;

const video = document.createElement('video');
video.muted = true;
video.playsInline = true;
const frameCanvas = $('frame');
const frameCtx = frameCanvas.getContext('2d', { willReadFrequently: true });
const overlay = $('overlay');
const overlayCtx = overlay.getContext('2d');
const charts = new Charts({ rates: $('c-rates'), energy: $('c-energy'), fps: $('c-fps'), motion: $('motion'), mask: $('mask') });
state.charts = charts;

function showError(msg) {
  state.errors.push(msg);
  const e = $('error');
  e.textContent = msg;
  e.hidden = false;
}
function clearError() { $('error').hidden = true; }

// ---------------------------------------------------------------- the worker
function settings() {
  const t = Number($('timesteps').value);
  return { mode: $('mode').value, timesteps: Number.isInteger(t) && t >= 0 ? t : 0, fusion: $('fusion').checked,
           detector: state.auto ? $('detector-mode').value : null };
}

function startWorker() {
  const w = new Worker(new URL('./worker.js', import.meta.url), { type: 'module' });
  w.onmessage = onWorkerMessage;
  w.onerror = (e) => {
    e.preventDefault();
    showError(`The tracker worker stopped (${e.message || 'crashed'}); it was restarted, select the target again.`);
    restartWorker();
  };
  state.worker = w;
  state.inFlight = false;
  state.fresh = false;
  state.phase = 'idle';
}

function restartWorker() {
  if (state.worker) state.worker.terminate();
  startWorker();
  configure(state.configured ? state.configured.model : null);
}

function configure(model) {
  state.configured = { ...settings(), model };
  $('model-info').textContent = 'loading...';
  state.worker.postMessage({ type: 'configure', ...state.configured });
}

function onWorkerMessage(e) {
  const m = e.data;
  if (m.type === 'ready') {
    const schedule = m.schedule === 'layerwise' ? 'layerwise (integrate-then-fire)' : 'time-stepped';
    $('model-info').textContent = `${m.model}: ${m.mode === 'snn' ? `SNN, T = ${m.timesteps}, ${schedule}` : 'ANN'}` +
      (m.fusion ? ', motion fusion on' : ', RGB only');
    if (m.mode === 'snn') $('timesteps').placeholder = String(m.timesteps); // the T in use when the field is empty
    $('fusion').disabled = !m.hasFusion; // an RGB-only model (the default) has no fusion to switch
    $('fusion').title = m.hasFusion ? '' : 'this model has no fusion module (RGB only)';
    $('views').hidden = !m.fusion; // the motion map and the mask exist only with the fusion on
    charts.clear();
    state.ready = m;
    if (state.auto) state.worker.postMessage({ type: 'listen' });
  } else if (m.type === 'turn') {
    state.phase = m.phase; // the turn runs between frames too (no camera needed)
    $('phase').textContent = m.phase;
    if (link.following) link.command(m.cmd.linear_x, m.cmd.angular_z);
  } else if (m.type === 'woke') {
    if (m.taken) { state.phase = m.phase; $('phase').textContent = m.phase; }
    if (m.taken) $('hint').textContent = m.phase === 'turning' ? 'Heard a voice: turning toward it.' : 'Heard a voice: looking for the speaker.';
  } else if (m.type === 'error') {
    showError(`Error while ${m.during}: ${m.message}`);
    if (m.during === 'loading the model' && state.configured && state.configured.model) {
      $('model-info').textContent = 'that model could not be loaded; back to the built-in default';
      configure(null);
    }
  } else if (m.type === 'frame') {
    state.inFlight = false;
    if (m.phase !== state.phase) {
      state.phases.push({ phase: m.phase, tag: state.tag, t: performance.now() });
      $('phase').textContent = m.phase;
    }
    state.phase = m.phase;
    const r = m.record;
    state.detections = r && r.detections.length ? r.detections : state.detections;
    if (r && r.score !== null) onResult(m);
    else drawOverlay(r || null);
    if (r && r.phase === 'initialising' && state.auto) $('hint').textContent = 'Found the person: tracking.';
    if (r && r.selected) state.selected = { index: r.selected[0], reason: r.selected[1], box: r.box, tag: state.tag };
    if (r && r.score === null && link.following && !(state.audio && state.audio.turning)) {
      // listening, turning, detecting, initialising: the session's command (zero unless turning)
      link.command(r.cmd.linear_x, r.cmd.angular_z);
    }
    if (state.fresh && state.stream) sendFrame();
  }
}

// ---------------------------------------------------------------- the camera
async function listDevices() {
  try {
    const devices = (await navigator.mediaDevices.enumerateDevices()).filter((d) => d.kind === 'videoinput');
    const sel = $('device');
    const current = sel.value;
    sel.innerHTML = '<option value="">default</option>';
    for (const d of devices) {
      const o = document.createElement('option');
      o.value = d.deviceId;
      o.textContent = d.label || `camera ${sel.length}`;
      sel.append(o);
    }
    sel.value = current;
  } catch { /* no device list: the default camera still works */ }
}

async function startCamera() {
  clearError();
  if (!navigator.mediaDevices || !navigator.mediaDevices.getUserMedia) {
    showError('This browser gives no camera access here (a secure context is needed: open the page from localhost or https).');
    return;
  }
  stopCamera();
  const [w, h] = $('resolution').value.split('x').map(Number);
  const video_ = { width: { ideal: w }, height: { ideal: h } };
  if ($('device').value) video_.deviceId = { exact: $('device').value };
  try {
    state.stream = await navigator.mediaDevices.getUserMedia({ video: video_, audio: false });
  } catch (e) {
    const why = {
      NotAllowedError: 'Camera access was denied: allow it in the site settings and press Start camera again.',
      NotFoundError: 'No camera was found.',
      NotReadableError: 'The camera is in use by another program.',
      OverconstrainedError: 'The camera does not offer that device or resolution.',
    }[e.name] || `The camera could not be opened: ${e.message}`;
    showError(why);
    return;
  }
  video.srcObject = state.stream;
  await video.play();
  await listDevices();
  $('camera-start').disabled = true;
  $('camera-stop').disabled = false;
  $('hint').textContent = 'Drag a box around the target.';
  scheduleFrame();
}

function stopCamera() {
  if (state.stream) state.stream.getTracks().forEach((t) => t.stop());
  state.stream = null;
  $('camera-start').disabled = false;
  $('camera-stop').disabled = true;
  link.zero();
}

function scheduleFrame() {
  if (!state.stream) return;
  if (video.requestVideoFrameCallback) video.requestVideoFrameCallback(onVideoFrame);
  else requestAnimationFrame(onVideoFrame);
}

function readTag(px, width) {
  let v = 0;
  for (let i = 0; i < 16; i++) v = (v << 1) | (px[(2 * width + 4 * i + 2) * 4] > 128 ? 1 : 0);
  return v;
}

// One frame in the worker at a time (back-pressure). A camera frame that comes while one is in
// flight is not queued; it marks that a newer frame than the worker's exists (`state.fresh`), and the
// worker's reply takes the video's current frame at once instead of waiting for the camera's next
// one (up to a camera frame interval of idle worker per frame when the tracker is the slower).
function onVideoFrame() {
  if (!state.stream) return;
  if (state.inFlight) state.fresh = true;
  else sendFrame();
  scheduleFrame();
}

function sendFrame() {
  state.fresh = false;
  const w = video.videoWidth, h = video.videoHeight;
  if (w && h && !state.inFlight && !document.hidden) {
    if (frameCanvas.width !== w || frameCanvas.height !== h) {
      frameCanvas.width = overlay.width = w;
      frameCanvas.height = overlay.height = h;
    }
    frameCtx.drawImage(video, 0, 0, w, h);
    const img = frameCtx.getImageData(0, 0, w, h);
    state.frames += 1;
    state.tag = params.get('tags') === '1' ? readTag(img.data, w) : null;
    state.inFlight = true;
    const buf = img.data.buffer;
    state.worker.postMessage({ type: 'frame', id: state.frames, width: w, height: h, rgba: buf, views: true,
                               t_s: performance.now() / 1000 }, [buf]);
  }
}

// ---------------------------------------------------------------- selection and results
let drag = null;
function toFrame(e) {
  const r = overlay.getBoundingClientRect();
  return { x: (e.clientX - r.left) * (overlay.width / r.width), y: (e.clientY - r.top) * (overlay.height / r.height) };
}
overlay.addEventListener('pointerdown', (e) => {
  if (!state.stream) { showError('Start the camera first.'); return; }
  overlay.setPointerCapture(e.pointerId);
  drag = { a: toFrame(e), b: toFrame(e) };
});
overlay.addEventListener('pointermove', (e) => {
  if (!drag) return;
  drag.b = toFrame(e);
  drawOverlay(null);
});
overlay.addEventListener('pointerup', (e) => {
  if (!drag) return;
  drag.b = toFrame(e);
  const x = Math.min(drag.a.x, drag.b.x), y = Math.min(drag.a.y, drag.b.y);
  const box = { x, y, w: Math.abs(drag.b.x - drag.a.x), h: Math.abs(drag.b.y - drag.a.y) };
  drag = null;
  if (box.w < 4 || box.h < 4) {
    showError('That box is too small (at least 4 x 4 pixels): drag a box around the target.');
    drawOverlay(null);
    return;
  }
  clearError();
  select(box);
});

function select(box) {
  state.log = [];
  state.selected = box;
  state.worker.postMessage({ type: 'select', box });
  $('hint').textContent = 'Tracking (the next frame gives the template, with the motion since the frame before).';
}

function drawOverlay(r) {
  overlayCtx.clearRect(0, 0, overlay.width, overlay.height);
  overlayCtx.lineWidth = 2;
  if (drag) {
    overlayCtx.strokeStyle = '#ff0';
    overlayCtx.strokeRect(drag.a.x, drag.a.y, drag.b.x - drag.a.x, drag.b.y - drag.a.y);
  }
  if (r && r.detections) {
    overlayCtx.font = '12px system-ui';
    r.detections.forEach((d, i) => {
      const chosen = r.selected && r.selected[0] === i;
      overlayCtx.strokeStyle = overlayCtx.fillStyle = chosen ? '#0ff' : '#48f';
      overlayCtx.strokeRect(d.box[0], d.box[1], d.box[2], d.box[3]);
      overlayCtx.fillText(`${d.class} ${d.score.toFixed(2)}${chosen ? ` (${r.selected[1]})` : ''}`, d.box[0], Math.max(12, d.box[1] - 4));
    });
  }
  if (r && r.box && r.score !== null) {
    const [x, y, w, h] = r.box;
    overlayCtx.strokeStyle = r.phase === 'lost' ? '#f80' : '#0f0';
    overlayCtx.strokeRect(x, y, w, h);
    overlayCtx.fillStyle = overlayCtx.strokeStyle;
    overlayCtx.font = '14px system-ui';
    overlayCtx.fillText(`${r.score.toFixed(2)} ${r.phase}`, x, Math.max(12, y - 4));
  }
}

const si = (v) => (v >= 1e6 ? `${(v / 1e6).toFixed(1)} M` : v >= 1e3 ? `${(v / 1e3).toFixed(1)} k` : `${v}`);
// One record per tracked frame (the core's per-frame record; its `phase` carries the lost-target
// rule, defined once in the core's Session).
function onResult(m) {
  const r = m.record;
  const now = performance.now();
  if (state.lastResultAt) state.fps = state.fps ? 0.9 * state.fps + 0.1 * (1000 / (now - state.lastResultAt)) : 1000 / (now - state.lastResultAt);
  state.lastResultAt = now;
  state.tracked += 1;
  const ms = r.ms.crop + r.ms.motion + r.ms.fusion + r.ms.network + r.ms.decode;
  state.log.push({ n: state.tracked, tag: state.tag, box: r.box, score: r.score, phase: r.phase,
                   energy_j: r.energy_j, ann_energy_j: r.ann_energy_j,
                   macs: r.macs, acs: r.acs, membrane_updates: r.membrane_updates, ms });
  drawOverlay(r);
  $('s-fps').textContent = state.fps.toFixed(1);
  $('s-score').textContent = r.score.toFixed(3);
  $('s-energy').textContent = `${(r.energy_j * 1e3).toFixed(3)} mJ`;
  const ratio = r.ann_energy_j / r.energy_j;
  $('s-ratio').textContent = (ratio >= 1 ? `${ratio.toFixed(2)}x less than` : `${(1 / ratio).toFixed(2)}x more than`)
    + ` the ANN (${(r.ann_energy_j * 1e3).toFixed(3)} mJ)`;
  $('s-ops').textContent = `${si(r.macs)} / ${si(r.acs)} / ${si(r.membrane_updates)}`;
  $('s-spikes').textContent = si(r.spikes);
  $('s-ms').textContent = `${r.ms.crop.toFixed(1)} / ${r.ms.motion.toFixed(1)} / ${r.ms.fusion.toFixed(1)} / ${r.ms.network.toFixed(1)}`;
  charts.push({
    energy_j: r.energy_j, ann_energy_j: r.ann_energy_j, fps: state.tracked > 1 ? state.fps : NaN,
    sites: m.sites, rates: m.rates,
    motion: m.motion && m.motionSize ? { cols: m.motionSize[0], rows: m.motionSize[1], px: new Uint8Array(m.motion) } : null,
    mask: m.mask && m.maskSize ? { size: m.maskSize, values: new Float32Array(m.mask) } : null,
  });
  if (r.phase === 'lost') {
    $('hint').textContent = 'Target lost (low score): the robot is told to stop. Drag a new box to re-select.';
    link.zero();
  } else if (link.following && !(state.audio && state.audio.turning)) { // a wake's turn has the robot
    link.command(r.cmd.linear_x, r.cmd.angular_z);
  }
  $('robot-cmd').textContent = link.following
    ? `v ${link.cmd.linear.x.toFixed(2)} m/s, w ${link.cmd.angular.z.toFixed(2)} rad/s` : '-';
}

// ---------------------------------------------------------------- the robot link
const link = new RobotLink({ url: $('gateway-url').value, rateHz: 10 });
window.spiketrack.link = link;
link.addEventListener('status', (e) => {
  const d = e.detail;
  $('robot-status').textContent = d.state + (d.following ? ', following' : '') + (d.lastError ? ` (${d.lastError})` : '');
  $('connect').disabled = d.state !== 'disconnected' || link.wanted;
  $('disconnect').disabled = !link.wanted;
  $('follow').disabled = d.state !== 'connected' || d.following;
  $('unfollow').disabled = !d.following;
});
$('connect').onclick = () => {
  try {
    const u = new URL($('gateway-url').value);
    if (u.protocol !== 'ws:' && u.protocol !== 'wss:') throw new Error('use a ws:// or wss:// URL');
    link.url = u.href;
    link.connect();
  } catch (e) { showError(`Gateway URL: ${e.message}`); }
};
$('disconnect').onclick = () => link.disconnect();
$('follow').onclick = () => { try { link.follow(); } catch (e) { showError(e.message); } };
$('unfollow').onclick = () => link.stop();
$('estop').onclick = () => link.estop();
document.addEventListener('visibilitychange', () => { if (document.hidden) link.zero(); });
window.addEventListener('pagehide', () => link.disconnect());

// ---------------------------------------------------------------- controls
$('camera-start').onclick = startCamera;
$('camera-stop').onclick = stopCamera;
$('reset').onclick = () => { state.worker.postMessage({ type: 'reset' }); link.zero(); drawOverlay(null); };
$('apply').onclick = async () => {
  clearError();
  const files = [...$('model-file').files];
  if (!files.length) { configure(null); return; }
  const json = files.find((f) => f.name.endsWith('.json'));
  const weights = files.find((f) => f.name.endsWith('.safetensors'));
  if (!json || !weights) { showError('Pick a model .json and its .safetensors together.'); return; }
  configure({ json: await json.text(), weights: await weights.arrayBuffer() });
};

// ---------------------------------------------------------------- auto mode
// listen -> (wake) turn -> detect -> pick -> follow, all in the worker's Session; the page forwards
// wakes from the audio worker, the gateway's odometry and a 10 Hz tick (the turn between frames).
function autoWake(bearingDeg) {
  if (!state.auto) return false;
  state.worker.postMessage({ type: 'wake', bearing_rad: (bearingDeg * Math.PI) / 180 });
  return true;
}
window.spiketrack.autoWake = autoWake;
let autoTimer = null;
function startAuto() {
  clearError();
  state.auto = true;
  state.phases = [];
  configure(state.configured ? state.configured.model : null);
  $('auto-start').disabled = true;
  $('auto-stop').disabled = false;
  $('hint').textContent = state.audio && state.audio.state === 'listening'
    ? 'Auto: waiting for a voice.' : 'Auto: press Listen (or the robot waits for a voice forever).';
  if (link.state === 'connected' && !state.odom) state.odom = new OdomFeed(link.url);
  autoTimer = setInterval(() => {
    if (link.state === 'connected' && !state.odom) state.odom = new OdomFeed(link.url);
    state.worker.postMessage({ type: 'odometry', yaw_rad: state.odom ? state.odom.current() : NaN });
    if (state.phase === 'turning') {
      if (link.state === 'connected' && !link.following) link.follow();
      state.worker.postMessage({ type: 'tick', t_s: performance.now() / 1000 });
    }
  }, 100);
}
function stopAuto() {
  state.auto = false;
  clearInterval(autoTimer);
  autoTimer = null;
  if (state.odom) { state.odom.close(); state.odom = null; }
  link.zero();
  configure(state.configured ? state.configured.model : null);
  $('auto-start').disabled = false;
  $('auto-stop').disabled = true;
}
$('auto-start').onclick = startAuto;
$('auto-stop').onclick = stopAuto;

startWorker();
configure(null);
state.audio = setupAudio({ link, showError, setHint: (t) => { $('hint').textContent = t; }, onWake: (w) => autoWake(w.bearing_deg) });
