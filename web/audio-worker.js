// The listener's Web Worker: the wasm core's WebListener on the microphone blocks the AudioWorklet
// sends through a MessagePort, and the core's turn phase (WebTurn) when a wake turns the robot.
// Messages in:  {type: 'start', array, rate, channels, port}   (port: the worklet's blocks)
//               {type: 'stop'}
//               {type: 'turn', yaw, bearing_rad, max_angular}  starts a turn from the odometry yaw
//               {type: 'turn-step', yaw, t}                   yaw NaN = no odometry; t seconds
// Messages out: {type: 'ready', array, channels, rate, linear, forward_deg}
//               {type: 'level', t_s, level_db, floor_db, voiced, azimuth_deg, coherence, ms}  per block
//               {type: 'wake', azimuth_deg, bearing_deg, confidence, start_s, end_s, t_s}
//               {type: 'turn-cmd', angular_z, error_rad, done, timed_out}
//               {type: 'error', message, during}
import init, { WebListener, WebTurn } from './pkg/spiketrack_web.js';

const ready = init();
let listener = null;
let port = null;
let turn = null;

function fail(during, e) { postMessage({ type: 'error', during, message: (e && e.message) || String(e) }); }

function onBlock(m) {
  if (!listener) return;
  if (m.channels !== listener.channels) {
    fail('listening', new Error(`the microphone sends ${m.channels} channels, the array ${listener.array_name} has ${listener.channels}`));
    listener.free(); listener = null;
    return;
  }
  const t0 = performance.now();
  const u = listener.push(m.samples);
  const ms = performance.now() - t0;
  if (u.frames > 0) {
    postMessage({ type: 'level', t_s: u.t_s, level_db: u.level_db, floor_db: u.floor_db, voiced: u.voiced,
                  azimuth_deg: u.azimuth_deg, coherence: u.coherence, ms, frames: m.samples.length / m.channels });
  }
  if (u.wake) {
    postMessage({ type: 'wake', azimuth_deg: u.wake_azimuth_deg, bearing_deg: u.wake_bearing_deg,
                  confidence: u.wake_confidence, start_s: u.wake_start_s, end_s: u.wake_end_s, t_s: u.t_s });
  }
  u.free();
}

onmessage = async (e) => {
  const m = e.data;
  try { await ready; } catch (err) { fail('loading the WebAssembly module', err); return; }
  try {
    if (m.type === 'start') {
      if (listener) listener.free();
      listener = new WebListener(m.array, m.rate, m.channels);
      if (port) port.close();
      port = m.port;
      port.onmessage = (b) => { try { onBlock(b.data); } catch (err) { fail('listening', err); } };
      postMessage({ type: 'ready', array: listener.array_name, channels: listener.channels, rate: m.rate,
                    linear: listener.linear, forward_deg: listener.forward_deg });
    } else if (m.type === 'stop') {
      if (port) port.close();
      port = null;
      if (listener) listener.free();
      listener = null;
    } else if (m.type === 'turn') {
      if (turn) turn.free();
      turn = new WebTurn(m.yaw, m.bearing_rad, m.max_angular);
    } else if (m.type === 'turn-step' && turn) {
      const u = turn.update(Number.isFinite(m.yaw) ? m.yaw : NaN, m.t);
      postMessage({ type: 'turn-cmd', angular_z: u.angular_z, error_rad: u.error_rad, done: u.done, timed_out: u.timed_out });
      if (u.done || u.timed_out) { turn.free(); turn = null; }
      u.free();
    }
  } catch (err) {
    fail(m.type === 'start' ? 'starting the listener' : m.type, err);
  }
};
