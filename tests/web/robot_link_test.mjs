// web/robot.js against a recording rosbridge server (npm ws) and against spiketrack-gateway:
// Twists at the set rate while following; a zero after stop, e-stop and lost target; nothing
// replayed after the server drops the socket; reconnection with back-off; the real gateway drives.
// Usage: node tests/web/robot_link_test.mjs target/release/spiketrack-gateway
import { createRequire } from 'node:module';
import { RobotLink } from '../../web/robot.js';
import { startGateway, sleep, check } from '../gateway/common.mjs';

const require = createRequire(new URL('../gateway/', import.meta.url));
const { WebSocket, WebSocketServer } = require('ws');

// a recording server
const got = [];
let sockets = [];
const wss = new WebSocketServer({ port: 0, host: '127.0.0.1' });
await new Promise((r) => wss.once('listening', r));
wss.on('connection', (s) => {
  sockets.push(s);
  s.on('message', (d) => got.push({ t: performance.now(), m: JSON.parse(String(d)) }));
});
const url = `ws://127.0.0.1:${wss.address().port}`;
const pubs = (from) => got.filter((g) => g.t >= from && g.m.op === 'publish').map((g) => g.m.msg);
const isZero = (m) => m.linear.x === 0 && m.angular.z === 0;
// resolves once the link reports `connected` (a loaded CI machine may take a while)
const connected = (link, ms = 5000) => new Promise((res, rej) => {
  if (link.state === 'connected') { res(); return; }
  const t = setTimeout(() => rej(new Error('link did not connect')), ms);
  link.addEventListener('status', (e) => { if (e.detail.state === 'connected') { clearTimeout(t); res(); } });
});

const link = new RobotLink({ url, rateHz: 10, WebSocketImpl: WebSocket, backoffMs: [100, 400] });
link.connect();
await connected(link);
await sleep(100);
check(got[0].m.op === 'advertise' && got[0].m.type === 'geometry_msgs/Twist', 'advertises /cmd_vel as geometry_msgs/Twist');
check(got[1].m.op === 'publish' && isZero(got[1].m.msg), 'a fresh link starts with a zero Twist');
link.follow();
link.command(0.3, -0.2);
const t0 = performance.now();
await sleep(2000);
const n = pubs(t0).length;
check(n >= 18 && n <= 22, `10 Hz while following: ${n} Twists in 2 s`);
check(pubs(t0).slice(1).every((m) => m.linear.x === 0.3 && m.angular.z === -0.2), 'the latest command, never a queue');
const t1 = performance.now();
link.zero();
await sleep(30);
check(isZero(pubs(t1)[0]), 'lost target: zero at once');
link.command(0.3, 0);
const t2 = performance.now();
link.stop();
await sleep(300);
check(pubs(t2).length === 1 && isZero(pubs(t2)[0]), 'stop: one zero, then silence');
link.follow(); link.command(0.2, 0);
await sleep(250);
const t3 = performance.now();
link.estop();
await sleep(300);
const after = got.filter((g) => g.t >= t3);
check(after.length >= 2 && isZero(after[0].m.msg), 'e-stop: zero first');
check(after.some((g) => g.m.op === 'call_service' && g.m.service === '/gateway/estop' && g.m.args.data === true), 'e-stop: latches the gateway e-stop');
check(pubs(t3 + 150).length <= 1, 'e-stop: no more commands');
// the server drops the socket while following: nothing is replayed, the link comes back with a zero
link.follow(); link.command(0.4, 0);
await sleep(200);
const dropped = new Promise((res) => link.addEventListener('status', (e) => {
  if (e.detail.state === 'disconnected') res();
}));
for (const s of sockets) s.terminate();
sockets = [];
await dropped;
link.command(0.5, 0.5); // set while disconnected: must never be sent
const t4 = performance.now();
await connected(link);
await sleep(200);
check(link.state === 'connected', 'reconnected with back-off');
const back = got.filter((g) => g.t >= t4);
check(back[0].m.op === 'advertise' && isZero(back[1].m.msg), 'after a reconnect: advertise, then a zero Twist');
check(!link.following && pubs(t4).every(isZero), 'nothing replayed and following is off after a reconnect');
link.disconnect();
await sleep(100);
wss.close();

// the real gateway
const { url: gw, proc } = await startGateway(process.argv[2]);
try {
  // short back-off and a longer wait: on a loaded CI machine the first attempt can miss the new
  // gateway, and the default back-off (0.5, 1, 2, 4 s) then outlasts a 5 s wait
  const l = new RobotLink({ url: gw, rateHz: 20, WebSocketImpl: WebSocket, backoffMs: [100, 400] });
  l.connect();
  await connected(l, 15000);
  l.follow(); l.command(0.3, 0);
  await sleep(1000);
  const probe = new WebSocket(gw);
  await new Promise((r) => probe.once('open', r));
  const status = await new Promise((r) => {
    probe.on('message', (d) => { const m = JSON.parse(String(d)); if (m.op === 'service_response') r(JSON.parse(m.values.message)); });
    probe.send(JSON.stringify({ op: 'call_service', service: '/gateway/get_status', id: 1 }));
  });
  check(status.output.linear_x === 0.3, `spiketrack-gateway drives: output ${status.output.linear_x} m/s`);
  l.estop();
  await sleep(200);
  const st2 = await new Promise((r) => {
    probe.removeAllListeners('message');
    probe.on('message', (d) => { const m = JSON.parse(String(d)); if (m.op === 'service_response') r(JSON.parse(m.values.message)); });
    probe.send(JSON.stringify({ op: 'call_service', service: '/gateway/get_status', id: 2 }));
  });
  check(st2.estop && st2.output.linear_x === 0, 'the page e-stop latches the gateway and stops the robot');
  probe.close(); l.disconnect();
} finally {
  proc.kill('SIGINT');
}
process.exit(0);
