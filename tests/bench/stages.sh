#!/usr/bin/env bash
# The engine's micro-benchmarks (per-stage latency; kernel throughput), native and wasm32-wasip1 (simd128) under Node and wasmtime,
# in one run on the same machine. Prints one markdown table per runtime.
set -euo pipefail
cd "$(dirname "$0")/../.."
source tests/wasm/env.sh
python3 -c "import wasmtime" 2>/dev/null || pip install --quiet wasmtime
for bench in stages kernels; do
  echo "## $bench"
  echo "### native"; cargo bench -q -p spiketrack --bench $bench 2>/dev/null
  cargo bench -q --no-run --target wasm32-wasip1 -p spiketrack --bench $bench 2>/dev/null
  wasm=$(ls -t target/wasm32-wasip1/release/deps/$bench-*.wasm | head -1)
  echo "### wasm32-wasip1, Node $(node --version) (--no-liftoff: TurboFan only, no tiering during the runs)"
  node --no-warnings --no-turbo-fast-api-calls --no-liftoff tests/wasi/run.mjs "$wasm"
  echo "### wasm32-wasip1, wasmtime $(python3 -c 'import importlib.metadata as m;print(m.version("wasmtime"))') (PyPI)"
  python3 tests/wasi/run_wasmtime.py "$wasm"
done
