#!/usr/bin/env bash
# CI smoke of the detector's quality script (tests/detect/quality.py) on 3 frames at T = 2: the CLI's
# --json lines parsed and scored for the ANN, the time-stepped and the layerwise SNN, and the
# onnxruntime reference when the python has onnxruntime and cv2 (PY; the full table's command is in
# models/detector/MODEL_CARD.md). Needs the shared data (SPIKETRACK_DATA, default ../shared/data).
set -euo pipefail
cd "$(dirname "$0")/../.."
PY=${PY:-$([ -x target/venv-train/bin/python ] && echo target/venv-train/bin/python || echo python3)}
DATA=${SPIKETRACK_DATA:-../shared/data}
if [ ! -d "$DATA/sequences" ]; then
  echo "SKIPPED tests/detect/smoke.sh: no sequences at $DATA (set SPIKETRACK_DATA)"
  exit 0
fi
cargo build -q --release -p spiketrack-cli
ref=--no-reference
"$PY" -c "import onnxruntime, cv2" 2>/dev/null && ref=
out=$(mktemp)
trap 'rm -f "$out"' EXIT
"$PY" tests/detect/quality.py --bin target/release/spiketrack --limit 3 --timesteps 2 --layerwise 2 $ref --out "$out"
test "$(grep -c '^| spiketrack' "$out")" -eq 3
# --site-levels: one frame with the SPP's sites at their own levels (named in the report's header)
"$PY" tests/detect/quality.py --bin target/release/spiketrack --limit 1 --timesteps 2 --layerwise "" \
  --no-reference --site-levels SPP=16 --out "$out"
grep -q "site levels SPP=16" "$out"
test "$(grep -c '^| spiketrack' "$out")" -eq 2
echo "ok: detector quality smoke"
