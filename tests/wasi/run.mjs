// Cargo runner for wasm32-wasip1: runs a test (or any) .wasm under Node's built-in WASI (preview1).
// Preopens the current folder (relative paths) and `/` (absolute paths, e.g. the shared data).
// Usage (set by tests/wasm/env.sh): node --no-warnings --no-turbo-fast-api-calls tests/wasi/run.mjs file.wasm [args...]
import { readFile } from 'node:fs/promises';
import { WASI } from 'node:wasi';
import { argv, exit } from 'node:process';

const [, , wasmPath, ...args] = argv;
const wasi = new WASI({ version: 'preview1', args: [wasmPath, ...args], env: {}, returnOnExit: true, preopens: { '.': '.', '/': '/' } });
const module = await WebAssembly.compile(await readFile(wasmPath));
const instance = await WebAssembly.instantiate(module, wasi.getImportObject());
exit(wasi.start(instance));
