// Velocity commands to a robot over rosbridge v2 (ROSBRIDGE_PROTOCOL.md): the page's only link to
// the robot. Unlike roslibjs it never queues or replays: a command is the latest value, sent at a
// fixed rate while following and connected; stop, e-stop, a lost target, a hidden tab and a socket
// close all send (or leave the robot with) an explicit zero; after a reconnect following is off and
// the first message is a zero Twist.
//
//   const link = new RobotLink({ url: 'ws://127.0.0.1:9090', rateHz: 10 });
//   link.addEventListener('status', (e) => console.log(e.detail));
//   link.connect(); link.follow(); link.command(0.2, -0.1); link.stop(); link.estop();

const ZERO = { linear: { x: 0, y: 0, z: 0 }, angular: { x: 0, y: 0, z: 0 } };

export class RobotLink extends EventTarget {
  constructor({ url, rateHz = 10, WebSocketImpl = globalThis.WebSocket, backoffMs = [500, 5000],
                topic = '/cmd_vel', type = 'geometry_msgs/Twist' }) {
    super();
    if (!(rateHz >= 1 && rateHz <= 50)) throw new Error(`rateHz ${rateHz} must be in 1..50`);
    this.url = url; this.rateHz = rateHz; this.WS = WebSocketImpl; this.backoff = backoffMs;
    this.topic = topic; this.type = type;
    this.ws = null; this.state = 'disconnected'; this.following = false; this.wanted = false;
    this.cmd = ZERO; this.timer = null; this.retry = null; this.delay = backoffMs[0]; this.seq = 0;
    this.lastError = null;
  }

  emit() {
    this.dispatchEvent(Object.assign(new Event('status'), {
      detail: { state: this.state, following: this.following, lastError: this.lastError },
    }));
  }

  send(op) {
    if (this.ws && this.ws.readyState === 1) { this.ws.send(JSON.stringify(op)); return true; }
    return false;
  }

  publish(msg) {
    return this.send({ op: 'publish', id: `publish:${this.topic}:${++this.seq}`, topic: this.topic, msg });
  }

  /** Opens the socket (and keeps reopening it with back-off until disconnect()). */
  connect() {
    this.wanted = true;
    if (this.ws) return;
    this.state = 'connecting'; this.emit();
    let ws;
    try { ws = new this.WS(this.url); } catch (e) { this.lastError = String(e); this.scheduleRetry(); return; }
    this.ws = ws;
    ws.onopen = () => {
      this.state = 'connected'; this.delay = this.backoff[0]; this.lastError = null;
      this.send({ op: 'advertise', id: `advertise:${this.topic}:${++this.seq}`, topic: this.topic, type: this.type });
      this.publish(ZERO); // a fresh link starts from rest
      this.emit();
    };
    ws.onmessage = (e) => {
      try {
        const m = JSON.parse(typeof e.data === 'string' ? e.data : String(e.data));
        if (m.op === 'status' && m.level === 'error') { this.lastError = m.msg; this.emit(); }
      } catch { /* not ours to judge */ }
    };
    ws.onerror = () => { this.lastError = 'websocket error'; };
    ws.onclose = () => {
      this.ws = null;
      this.setFollowing(false); // nothing is replayed after a reconnect
      this.state = 'disconnected'; this.emit();
      if (this.wanted) this.scheduleRetry();
    };
  }

  scheduleRetry() {
    this.ws = null; this.state = 'disconnected'; this.emit();
    clearTimeout(this.retry);
    this.retry = setTimeout(() => { this.retry = null; if (this.wanted) this.connect(); }, this.delay);
    this.delay = Math.min(this.delay * 2, this.backoff[1]);
  }

  /** Closes the socket after a zero Twist; no reconnect. */
  disconnect() {
    this.wanted = false; clearTimeout(this.retry); this.retry = null;
    this.stop();
    if (this.ws) this.ws.close();
  }

  setFollowing(on) {
    this.following = on;
    clearInterval(this.timer); this.timer = null;
    if (on) this.timer = setInterval(() => this.publish(this.cmd), 1000 / this.rateHz);
  }

  /** Starts publishing the latest command at the fixed rate (only while connected). */
  follow() {
    if (this.state !== 'connected') throw new Error('not connected to the robot');
    this.cmd = ZERO; this.setFollowing(true); this.emit();
  }

  /** The latest velocity (m/s, rad/s); sent on the next tick, never queued. */
  command(linearX, angularZ) {
    if (!Number.isFinite(linearX) || !Number.isFinite(angularZ)) { this.zero(); return; }
    this.cmd = { linear: { x: linearX, y: 0, z: 0 }, angular: { x: 0, y: 0, z: angularZ } };
  }

  /** Zero now and keep following (a lost target, a hidden tab). */
  zero() { this.cmd = ZERO; this.publish(ZERO); }

  /** Zero now and stop publishing. */
  stop() { this.cmd = ZERO; this.publish(ZERO); this.setFollowing(false); this.emit(); }

  /** Zero now, stop, and latch the gateway's e-stop (a stock rosbridge answers with an error status). */
  estop() {
    this.stop();
    this.send({ op: 'call_service', id: `call_service:/gateway/estop:${++this.seq}`, service: '/gateway/estop',
                type: 'std_srvs/SetBool', args: { data: true } });
    this.publish({ ...ZERO });
  }
}
