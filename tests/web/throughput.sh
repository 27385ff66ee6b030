#!/usr/bin/env bash
# The page's throughput at a real camera's rate (tests/web/throughput.mjs): a Y4M clip of OTB_Woman
# (597 frames, a walking person) at FPS (default 30) for the fake webcam, then SECONDS (default 20) of
# tracking in Chromium. Needs web/pkg (web/build.sh), playwright-core (tests/web), Chromium.
# Usage: bash tests/web/throughput.sh [SECONDS] [FPS]
set -euo pipefail
cd "$(dirname "$0")/../.."
PY=${PY:-$([ -x target/venv-train/bin/python ] && echo target/venv-train/bin/python || echo python3)}
seconds=${1:-20}
fps=${2:-30}
out=target/throughput
mkdir -p "$out"
[ -s "$out/clip$fps.y4m" ] || "$PY" tests/web/make_clip.py "${SPIKETRACK_DATA:-../shared/data}/sequences/OTB_Woman" "$out/clip$fps.y4m" "$out/clip$fps.json" "$fps"
node tests/web/throughput.mjs "$out/clip$fps.y4m" "$out/clip$fps.json" "$out" "$seconds"
