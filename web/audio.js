// Listening on the page: the microphone (getUserMedia with echo cancellation, noise suppression and
// auto gain off, 2 channels where the device has them) -> an AudioWorklet (audio-worklet.js) -> the
// audio worker (audio-worker.js: the wasm core's listener) -> a level meter, a direction dial and
// wakes. With the robot panel connected, a wake turns the robot by its bearing through the core's
// turn phase (odometry yaw from the gateway's /odom as feedback, the link's 10 Hz commands), then
// hands over to target selection: in auto mode the tracker worker's Session turns, detects and picks
// the speaker (app.js); otherwise the user drags a box.
//
// State for tests and debugging on `window.spiketrack.audio`: {state, channels, rate, array, blocks,
// wakes: [{azimuth_deg, bearing_deg, confidence, start_s, end_s, t_s}], turns: [{bearing_deg,
// status, yaw0, yaw1, ms}], turning, errors, lastLevel}.
const ARRAYS_BY_CHANNELS = { 2: 'stereo', 4: 'respeaker4', 6: 'respeaker6' };
const MAX_ANGULAR = 1.0; // rad/s: the gateway's default --max-angular
const ODOM_STALE_MS = 500;

/** The robot's yaw from the gateway's /odom (a read-only second socket: the link keeps commanding). */
export class OdomFeed {
  constructor(url) {
    this.yaw = NaN; this.at = 0; this.ws = null;
    try { this.ws = new WebSocket(url); } catch { return; }
    this.ws.onopen = () => this.ws.send(JSON.stringify({ op: 'subscribe', id: 'subscribe:/odom:audio', topic: '/odom',
                                                          type: 'nav_msgs/Odometry', throttle_rate: 0 }));
    this.ws.onmessage = (e) => {
      try {
        const m = JSON.parse(e.data);
        if (m.op !== 'publish' || m.topic !== '/odom') return;
        const q = m.msg.pose.pose.orientation;
        this.yaw = Math.atan2(2 * (q.w * q.z + q.x * q.y), 1 - 2 * (q.y * q.y + q.z * q.z));
        this.at = performance.now();
      } catch { /* not odometry */ }
    };
  }
  /** The latest yaw, or NaN when none came for ODOM_STALE_MS. */
  current() { return performance.now() - this.at < ODOM_STALE_MS ? this.yaw : NaN; }
  close() { if (this.ws) this.ws.close(); }
}

export function setupAudio({ link, showError, setHint, onWake: wakeHook }) {
  const $ = (id) => document.getElementById(id);
  const st = { state: 'idle', channels: 0, rate: 0, array: null, blocks: 0, wakes: [], turns: [], turning: false,
               errors: [], lastLevel: null, linear: false, forward: 0 };
  window.spiketrack.audio = st;
  let ctx = null, stream = null, node = null, worker = null, odom = null, turnTimer = null, turnInfo = null;
  const fail = (msg) => { st.errors.push(msg); showError(msg); };

  function startWorker() {
    worker = new Worker(new URL('./audio-worker.js', import.meta.url), { type: 'module' });
    worker.onerror = (e) => { e.preventDefault(); fail(`The listening worker stopped (${e.message || 'crashed'}).`); stop(); };
    worker.onmessage = (e) => {
      const m = e.data;
      if (m.type === 'ready') {
        Object.assign(st, { state: 'listening', array: m.array, linear: m.linear, forward: m.forward_deg });
        $('listen-wake').textContent = `listening (${m.array}, ${m.channels} channels, ${m.rate} Hz)`;
      } else if (m.type === 'level') {
        st.blocks += 1; st.lastLevel = m;
        drawLevel(m); drawDial(m.coherence > 0.25 && m.voiced ? bearing(m.azimuth_deg) : null, null);
      } else if (m.type === 'wake') {
        st.wakes.push(m);
        $('listen-wake').textContent = `${m.azimuth_deg.toFixed(1)} deg (turn ${m.bearing_deg >= 0 ? '+' : ''}${m.bearing_deg.toFixed(1)}), ` +
          `confidence ${m.confidence.toFixed(2)}, ${m.start_s.toFixed(2)}-${m.end_s.toFixed(2)} s`;
        drawDial(null, m.bearing_deg);
        onWake(m);
      } else if (m.type === 'turn-cmd') {
        onTurnCmd(m);
      } else if (m.type === 'error') {
        fail(`Error while ${m.during}: ${m.message}`);
        if (m.during !== 'turn-step') stop();
      }
    };
  }

  const bearing = (az) => ((az - st.forward + 540) % 360) - 180;

  async function start() {
    if (!navigator.mediaDevices || !navigator.mediaDevices.getUserMedia) {
      fail('This browser gives no microphone access here (a secure context is needed: localhost or https).');
      return;
    }
    stop();
    try {
      stream = await navigator.mediaDevices.getUserMedia({
        audio: { echoCancellation: false, noiseSuppression: false, autoGainControl: false, channelCount: { ideal: 2 } },
        video: false,
      });
    } catch (e) {
      fail({ NotAllowedError: 'Microphone access was denied: allow it in the site settings and press Listen again.',
             NotFoundError: 'No microphone was found.' }[e.name] || `The microphone could not be opened: ${e.message}`);
      return;
    }
    const track = stream.getAudioTracks()[0];
    const settings = track.getSettings ? track.getSettings() : {};
    ctx = new AudioContext({ latencyHint: 'interactive' });
    await ctx.audioWorklet.addModule(new URL('./audio-worklet.js', import.meta.url));
    const src = ctx.createMediaStreamSource(stream);
    const channels = settings.channelCount || src.channelCount || 1;
    const choice = $('listen-array').value;
    const array = choice === 'auto' ? ARRAYS_BY_CHANNELS[channels] : choice;
    Object.assign(st, { channels, rate: ctx.sampleRate });
    if (!array) {
      fail(`The microphone gives ${channels} channel${channels === 1 ? '' : 's'}: a direction needs 2 (stereo), 4 or 6.`);
      stop();
      return;
    }
    node = new AudioWorkletNode(ctx, 'spiketrack-capture', { numberOfInputs: 1, numberOfOutputs: 0, channelCount: channels,
                                                             channelCountMode: 'explicit', channelInterpretation: 'discrete' });
    src.connect(node);
    if (!worker) startWorker();
    const ch = new MessageChannel();
    node.port.postMessage({ port: ch.port1 }, [ch.port1]);
    worker.postMessage({ type: 'start', array, rate: ctx.sampleRate, channels, port: ch.port2 }, [ch.port2]);
    if (ctx.state === 'suspended') await ctx.resume();
    $('listen-start').disabled = true;
    $('listen-stop').disabled = false;
  }

  function stop() {
    if (stream) stream.getTracks().forEach((t) => t.stop());
    if (node) node.disconnect();
    if (ctx) ctx.close();
    if (worker) worker.postMessage({ type: 'stop' });
    stream = ctx = node = null;
    endTurn('stopped');
    st.state = 'idle';
    $('listen-start').disabled = false;
    $('listen-stop').disabled = true;
  }

  // ------------------------------------------------------------ turning to a wake
  function onWake(w) {
    // auto mode: the tracker worker's session takes the wake (it turns, then detects)
    if ($('listen-turn').checked && wakeHook && wakeHook(w)) return;
    if (!$('listen-turn').checked || link.state !== 'connected' || st.turning) return;
    if (!odom) odom = new OdomFeed(link.url);
    const t0 = performance.now();
    turnInfo = { bearing_deg: w.bearing_deg, status: 'waiting for odometry', yaw0: NaN, yaw1: NaN, ms: 0, t0 };
    st.turns.push(turnInfo);
    st.turning = true;
    setHint(`Heard a voice at ${w.bearing_deg.toFixed(0)} deg: turning toward it.`);
    let started = false;
    turnTimer = setInterval(() => {
      const yaw = odom.current();
      if (!started) {
        if (!Number.isFinite(yaw)) {
          if (performance.now() - t0 > 3000) endTurn('no odometry from the gateway');
          return;
        }
        started = true;
        turnInfo.yaw0 = yaw;
        turnInfo.status = 'turning';
        worker.postMessage({ type: 'turn', yaw, bearing_rad: (w.bearing_deg * Math.PI) / 180, max_angular: MAX_ANGULAR });
        if (!link.following) link.follow();
      }
      worker.postMessage({ type: 'turn-step', yaw, t: (performance.now() - t0) / 1000 });
    }, 1000 / link.rateHz);
  }

  function onTurnCmd(m) {
    if (!st.turning) return;
    link.command(0, m.angular_z);
    if (m.done || m.timed_out) endTurn(m.done ? 'done' : 'timed out');
  }

  function endTurn(status) {
    if (turnTimer) clearInterval(turnTimer);
    turnTimer = null;
    if (!st.turning) return;
    st.turning = false;
    link.zero();
    if (turnInfo) {
      turnInfo.status = status;
      turnInfo.yaw1 = odom ? odom.current() : NaN;
      turnInfo.ms = performance.now() - turnInfo.t0;
    }
    // hand over to target selection (the `select` issue); until it exists the user drags a box
    const hint = status === 'done' ? 'Facing the voice: drag a box around the target to follow it.'
      : `The turn stopped (${status}); the robot was told to stop.`;
    if (turnInfo) turnInfo.hint = hint;
    setHint(hint);
  }

  // ------------------------------------------------------------ meter and dial
  function drawLevel(m) {
    const c = $('listen-level'), g = c.getContext('2d');
    const x = (db) => Math.max(0, Math.min(1, (db + 90) / 90)) * c.width;
    g.clearRect(0, 0, c.width, c.height);
    g.fillStyle = m.voiced ? '#0a0' : '#888';
    g.fillRect(0, 0, x(m.level_db), c.height);
    g.fillStyle = '#f80';
    g.fillRect(x(m.floor_db) - 1, 0, 2, c.height);
  }

  function drawDial(now, wake) {
    const c = $('listen-dial'), g = c.getContext('2d');
    const r = c.width / 2 - 4, cx = c.width / 2, cy = c.height / 2;
    g.clearRect(0, 0, c.width, c.height);
    g.strokeStyle = '#666';
    g.beginPath();
    if (st.linear) g.arc(cx, cy, r, Math.PI, 2 * Math.PI); else g.arc(cx, cy, r, 0, 2 * Math.PI);
    g.stroke();
    // straight ahead is up; counter-clockwise bearings to the left
    const ray = (deg, colour, w) => {
      const a = (deg * Math.PI) / 180;
      g.strokeStyle = colour; g.lineWidth = w;
      g.beginPath(); g.moveTo(cx, cy); g.lineTo(cx - r * Math.sin(a), cy - r * Math.cos(a)); g.stroke();
      g.lineWidth = 1;
    };
    ray(0, '#ccc', 1);
    const last = st.wakes.length ? st.wakes[st.wakes.length - 1].bearing_deg : null;
    if (wake !== null || last !== null) ray(wake !== null ? wake : last, '#d00', 3);
    if (now !== null) ray(now, '#0a0', 2);
  }

  $('listen-start').onclick = () => start().catch((e) => { fail(`Listening failed: ${e.message}`); stop(); });
  $('listen-stop').onclick = stop;
  document.addEventListener('visibilitychange', () => { if (document.hidden && st.turning) endTurn('hidden tab'); });
  drawDial(null, null);
  return st;
}
