// npm roslib against the gateway: a Twist published with ROSLIB.Topic moves the simulated robot
// (seen on /odom through ROSLIB.Topic.subscribe); a roslibjs publisher killed with SIGKILL
// mid-stream stops the robot within 0.5 s (seen on /gateway/status); the status service answers;
// with a token, `?token=` serves it and a wrong one is refused; an idle client answers the pings.
// Usage: node tests/gateway/roslib_test.mjs target/release/spiketrack-gateway
import * as ROSLIB from 'roslib';
import { spawn } from 'node:child_process';
import { startGateway, sleep, check } from './common.mjs';

const bin = process.argv[2];
const { url, proc } = await startGateway(bin);
try {
  const ros = new ROSLIB.Ros({ url });
  await new Promise((res, rej) => { ros.on('connection', res); ros.on('error', rej); });
  let odom = null;
  let status = null;
  const statuses = [];
  new ROSLIB.Topic({ ros, name: '/odom', messageType: 'nav_msgs/msg/Odometry' }).subscribe((m) => { odom = m; });
  new ROSLIB.Topic({ ros, name: '/gateway/status', messageType: 'std_msgs/String' }).subscribe((m) => {
    status = JSON.parse(m.data);
    statuses.push({ t: performance.now(), s: status });
  });
  const cmd = new ROSLIB.Topic({ ros, name: '/cmd_vel', messageType: 'geometry_msgs/Twist' });
  for (let i = 0; i < 30; i++) {
    cmd.publish({ linear: { x: 0.4, y: 0, z: 0 }, angular: { x: 0, y: 0, z: 0 } });
    await sleep(50);
  }
  await sleep(200);
  check(odom && odom.pose.pose.position.x > 0.2, `roslib Twist moved the robot: x = ${odom && odom.pose.pose.position.x.toFixed(3)} m`);
  check(status && status.output.linear_x > 0.3, `status reports the output ${status && status.output.linear_x}`);
  // after 0.5 s without commands the watchdog stops it
  await sleep(700);
  check(status.output.linear_x === 0 && status.last_stop.reason === 'watchdog', 'watchdog stopped the robot');

  // a second process publishing, then killed
  const pub = spawn(process.execPath, [new URL('./publisher.mjs', import.meta.url).pathname, url], { stdio: ['ignore', 'pipe', 'inherit'] });
  await new Promise((res) => pub.stdout.once('data', res));
  await sleep(800);
  check(status.output.linear_x > 0 && status.commander !== null, 'the publisher process commands the robot');
  const killed = performance.now();
  pub.kill('SIGKILL');
  let stopped = null;
  while (performance.now() - killed < 2000) {
    const s = statuses.find((x) => x.t > killed && x.s.output.linear_x === 0 && x.s.output.angular_z === 0);
    if (s) { stopped = s; break; }
    await sleep(2);
  }
  check(stopped !== null, 'zero command after the kill');
  const latency = stopped.t - killed;
  console.log(`watchdog latency (roslibjs publisher SIGKILLed -> zero on /gateway/status): ${latency.toFixed(1)} ms, reason ${stopped.s.last_stop.reason}`);
  check(latency < 500, 'under 0.5 s');

  // a service call through ROSLIB.Service
  const svc = new ROSLIB.Service({ ros, name: '/gateway/get_status', serviceType: 'std_srvs/Trigger' });
  const r = await new Promise((res, rej) => svc.callService({}, res, rej));
  check(JSON.parse(r.message).backend === 'sim', 'get_status service answers roslibjs');
  ros.close();
} finally {
  proc.kill('SIGINT');
}

// with a token: roslibjs cannot set headers, so it passes the token in the URL
{
  const token = 'roslib-test-token-0123456789';
  const { url: turl, proc: tproc } = await startGateway(bin, ['--token', token]);
  try {
    const ros = new ROSLIB.Ros({ url: `${turl}/?token=${token}` });
    await new Promise((res, rej) => { ros.on('connection', res); ros.on('error', rej); });
    const svc = new ROSLIB.Service({ ros, name: '/gateway/get_status', serviceType: 'std_srvs/Trigger' });
    const r = await new Promise((res, rej) => svc.callService({}, res, rej));
    check(JSON.parse(r.message).backend === 'sim', 'roslibjs with ?token= is served');
    ros.close();
    // a wrong token is refused at the handshake
    const bad = new ROSLIB.Ros({ url: `${turl}/?token=wrong-token-0123456789` });
    const outcome = await new Promise((res) => {
      bad.on('connection', () => res('connected'));
      bad.on('error', () => res('refused'));
      bad.on('close', () => res('refused'));
      setTimeout(() => res('timeout'), 5000);
    });
    check(outcome === 'refused', `roslibjs with a wrong token: ${outcome}`);
    bad.close();
  } finally {
    tproc.kill('SIGINT');
  }
}
// an idle roslibjs client answers the gateway's pings (every third of the idle timeout)
{
  const { url: iurl, proc: iproc } = await startGateway(bin, ['--idle-timeout-ms', '1500']);
  try {
    const ros = new ROSLIB.Ros({ url: iurl });
    let closed = false;
    await new Promise((res, rej) => { ros.on('connection', res); ros.on('error', rej); });
    ros.on('close', () => { closed = true; });
    await sleep(4500);
    const svc = new ROSLIB.Service({ ros, name: '/gateway/get_status', serviceType: 'std_srvs/Trigger' });
    const r = await new Promise((res, rej) => svc.callService({}, res, rej));
    check(!closed && JSON.parse(r.message).connections.open === 1, 'an idle roslibjs client answers pings: connected after 3 idle timeouts');
    ros.close();
  } finally {
    iproc.kill('SIGINT');
  }
}
process.exit(0);
