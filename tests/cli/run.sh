#!/usr/bin/env bash
# End-to-end CLI checks on real sequences: the same `spiketrack` source natively, under node:wasi and
# under wasmtime must write identical result files; eval and bench smoke runs under WASI; the metric
# cross-check against got10k and vot-toolkit. Needs the shared data (SPIKETRACK_DATA, default
# ../shared/data) and the metrics venv that .ci/run makes (METRICS_PY).
set -euo pipefail
cd "$(dirname "$0")/../.."
source tests/wasm/env.sh
DATA=$(realpath -m "${SPIKETRACK_DATA:-../shared/data}")
if [ ! -d "$DATA/sequences" ]; then
  echo "SKIPPED tests/cli/run.sh: no sequences at $DATA (set SPIKETRACK_DATA)"
  exit 0
fi
METRICS_PY=${METRICS_PY:-target/venv-metrics/bin/python}
cargo build -q --release -p spiketrack-cli
cargo build -q --release --target wasm32-wasip1 -p spiketrack-cli
NATIVE=target/release/spiketrack
WASM=target/wasm32-wasip1/release/spiketrack.wasm
NODE="node --no-warnings --no-turbo-fast-api-calls tests/wasi/run.mjs $WASM"
WASMTIME="python3 tests/wasi/run_wasmtime.py $WASM"
MODEL=$PWD/crate/spiketrack/tests/fixtures/alex_tiny/model.safetensors
OUT=$(mktemp -d)
trap 'rm -rf "$OUT"' EXIT

for mode in ann snn; do
  for seq in OTB_Dudek VOT2015_ball1; do
    args=(track "$DATA/sequences/$seq" --model "$MODEL" --mode "$mode" --timesteps 4)
    $NATIVE "${args[@]}" --output "$OUT/native.txt"
    $NODE "${args[@]}" --output "$OUT/node.txt"
    $WASMTIME "${args[@]}" --output "$OUT/wasmtime.txt"
    cmp "$OUT/native.txt" "$OUT/node.txt"
    cmp "$OUT/native.txt" "$OUT/wasmtime.txt"
    echo "ok: $seq $mode: native, node:wasi and wasmtime boxes identical ($(wc -l < "$OUT/native.txt") frames)"
  done
done

# eval under WASI scores like native (same summary numbers).
mkdir -p "$OUT/ds" && ln -s "$DATA/sequences/OTB_Dudek" "$OUT/ds/OTB_Dudek"
for proto in otb vot; do
  $NATIVE eval "$OUT/ds" --protocol $proto --model "$MODEL" --mode ann --report "$OUT/rn" > /dev/null 2>&1
  $NODE eval "$OUT/ds" --protocol $proto --model "$MODEL" --mode ann --report "$OUT/rw" > /dev/null 2>&1
  python3 - "$OUT/rn/$proto/summary.json" "$OUT/rw/$proto/summary.json" <<'PY'
import json, sys
a, b = (json.load(open(p)) for p in sys.argv[1:])
strip = lambda t: [{k: v for k, v in s.items() if k != "fps"} for s in t[0]["sequences"]]
assert strip(a) == strip(b), (a, b)
PY
  echo "ok: eval --protocol $proto under node:wasi equals native"
done

# bench smoke (the full benchmark is tests/bench/run.py, outside CI)
$NATIVE bench "$DATA/sequences/OTB_Man" --model "$MODEL" --frames 3 --reps 1 --warmup 1 --timesteps 4 > /dev/null
$WASMTIME bench "$DATA/sequences/OTB_Man" --model "$MODEL" --frames 3 --reps 1 --warmup 1 --timesteps 4 > /dev/null
echo "ok: bench smoke native and wasmtime"

$METRICS_PY tests/metrics/crosscheck.py --bin $NATIVE --data "$DATA/sequences" --model "$MODEL" 2>/dev/null
