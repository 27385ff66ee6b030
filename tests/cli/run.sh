#!/usr/bin/env bash
# End-to-end CLI checks: the bounds on counts, sizes and rates and the ground-truth checks under
# WASI (the fixture frames: no shared data needed); then, on real sequences, the same `spiketrack`
# source natively, under node:wasi and under wasmtime must write identical result files; eval and
# bench smoke runs under WASI; the metric cross-check against got10k and vot-toolkit. The second part
# needs the shared data (SPIKETRACK_DATA, default ../shared/data) and the metrics venv that .ci/run
# makes (METRICS_PY).
set -euo pipefail
cd "$(dirname "$0")/../.."
source tests/wasm/env.sh
cargo build -q --release -p spiketrack-cli
cargo build -q --release --target wasm32-wasip1 -p spiketrack-cli
NATIVE=target/release/spiketrack
WASM=target/wasm32-wasip1/release/spiketrack.wasm

# the CLI tests of the bounds (issue items 12-15) again, each case natively, under node:wasi and
# under wasmtime: exit 1 with the bound in the message, no abort, panic or trap
# (--workspace --test: the build of `cargo test --workspace` is reused; `-p spiketrack-cli` alone
# resolves other dependency features and compiles the core crate again)
SPIKETRACK_WASM=$PWD/$WASM cargo test -q --workspace --test cli -- \
  absurd_counts event_rates ground_truth_lines frame_sizes detect_finds_people
echo "ok: bounds and ground-truth checks natively, under node:wasi and under wasmtime"

DATA=$(realpath -m "${SPIKETRACK_DATA:-../shared/data}")
if [ ! -d "$DATA/sequences" ]; then
  echo "SKIPPED the rest of tests/cli/run.sh: no sequences at $DATA (set SPIKETRACK_DATA)"
  exit 0
fi
METRICS_PY=${METRICS_PY:-target/venv-metrics/bin/python}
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
# a folder of images without ground truth, from --init (what tests/bench/run.py --video does)
$NATIVE bench "$DATA/sequences/OTB_Man/img" --init 69,48,26,39 --model "$MODEL" --frames 3 --reps 1 --warmup 1 --json | grep -q '"frame_size":\[241,193\]'
$WASMTIME bench "$DATA/sequences/OTB_Man/img" --init 69,48,26,39 --model "$MODEL" --frames 3 --reps 1 --warmup 1 --json | grep -q '"frame_size":\[241,193\]'
if $NATIVE bench "$DATA/sequences/OTB_Man/img" --model "$MODEL" --frames 3 --reps 1 2>/dev/null; then
  echo "bench without ground truth or --init should fail"; exit 1
fi
echo "ok: bench smoke native and wasmtime (sequence, and image folder with --init)"

# motion and fusion: the fusion fixture model on a real sequence, native = node:wasi; an event file
# from the emulator tracks exactly like the emulator inside the tracker; views are written.
FUSION=$PWD/crate/spiketrack/tests/fixtures/alex_fusion/model.safetensors
CROSS="$DATA/sequences/otb_Crossing"
$NATIVE track "$CROSS" --model "$FUSION" --mode ann --output "$OUT/f_native.txt" 2>/dev/null
$NODE track "$CROSS" --model "$FUSION" --mode ann --output "$OUT/f_node.txt" 2>/dev/null
cmp "$OUT/f_native.txt" "$OUT/f_node.txt"
$NATIVE events "$CROSS" -o "$OUT/events.txt" 2>/dev/null
$NODE events "$CROSS" -o "$OUT/events_wasi.txt" 2>/dev/null
cmp "$OUT/events.txt" "$OUT/events_wasi.txt"
$NATIVE track "$CROSS" --model "$FUSION" --mode ann --motion dvs --output "$OUT/f_dvs.txt" 2>/dev/null
$NATIVE track "$CROSS" --model "$FUSION" --mode ann --events "$OUT/events.txt" --output "$OUT/f_events.txt" \
  --views "$OUT/views" 2>/dev/null
cmp "$OUT/f_dvs.txt" "$OUT/f_events.txt"
$NATIVE track "$CROSS" --model "$FUSION" --mode ann --no-fusion --output "$OUT/f_rgb.txt" 2>/dev/null
if cmp -s "$OUT/f_native.txt" "$OUT/f_rgb.txt"; then echo "--no-fusion changed nothing"; exit 1; fi
test -s "$OUT/views/motion_00001.png" && test -s "$OUT/views/mask_00001.png" && test -s "$OUT/views/mask_00000.png"
# VOT supervised runs re-initialise after failures and observe the frame before: native = node:wasi
$NATIVE eval "$OUT/ds" --protocol vot --model "$FUSION" --mode ann --report "$OUT/fn" > /dev/null 2>&1
$NODE eval "$OUT/ds" --protocol vot --model "$FUSION" --mode ann --report "$OUT/fw" > /dev/null 2>&1
cmp "$OUT/fn/vot/spiketrack/baseline/OTB_Dudek/OTB_Dudek_001.txt" "$OUT/fw/vot/spiketrack/baseline/OTB_Dudek/OTB_Dudek_001.txt"
echo "ok: fusion model native = node:wasi; events file = internal emulator ($(wc -l < "$OUT/events.txt") events); views; --no-fusion"
$NATIVE motion "$DATA/sequences/VOT2015_ball1" --frames 30 --json 2>/dev/null > "$OUT/motion.json"
python3 - "$OUT/motion.json" <<'PY'
import json, sys
cells = json.load(open(sys.argv[1]))
assert {c["source"] for c in cells} == {"mfe", "dvs"}, cells
for c in cells:  # the ball moves over a static background
    assert c["inside"] > 0.1 and c["outside"] < 0.03 and c["contrast"] > 10, c
PY
echo "ok: motion selectivity on VOT2015_ball1"

$METRICS_PY tests/metrics/crosscheck.py --bin $NATIVE --data "$DATA/sequences" --model "$MODEL" 2>/dev/null
# the validation tables' paired comparisons (models/train/paired.py) against scipy.stats
$METRICS_PY tests/metrics/paired_check.py
