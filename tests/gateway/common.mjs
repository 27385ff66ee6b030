// Starts the gateway binary on a free port and resolves with its ws:// URL and the child process.
import { spawn } from 'node:child_process';

export function startGateway(bin, extra = []) {
  return new Promise((resolve, reject) => {
    const p = spawn(bin, ['--bind', '127.0.0.1:0', ...extra], { stdio: ['ignore', 'ignore', 'pipe'] });
    // check() exits the test on a failure: never leave a gateway running behind it
    process.on('exit', () => { if (p.exitCode === null) p.kill('SIGKILL'); });
    let buf = '';
    const t = setTimeout(() => reject(new Error('gateway did not start: ' + buf)), 10000);
    p.stderr.on('data', (d) => {
      buf += d;
      // the whole line: stderr is unbuffered, so the address can arrive split over several reads
      const m = buf.match(/listening on (ws:\/\/[0-9.:]+)\r?\n/);
      if (m) { clearTimeout(t); resolve({ url: m[1], proc: p }); }
    });
    p.on('exit', (c) => reject(new Error('gateway exited ' + c + ': ' + buf)));
  });
}

export const sleep = (ms) => new Promise((r) => setTimeout(r, ms));

export function check(cond, msg) {
  if (!cond) { console.error('FAIL: ' + msg); process.exit(1); }
  console.log('ok: ' + msg);
}
