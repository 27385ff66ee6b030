#!/usr/bin/env bash
# The page end to end (tests/web/e2e.mjs): a Y4M clip of OTB_Man with frame tags for the fake webcam,
# then Chromium + playwright-core. Needs web/pkg (web/build.sh), tests/gateway's npm ws, Chromium.
set -euo pipefail
cd "$(dirname "$0")/../.."
PY=${PY:-$([ -x target/venv-train/bin/python ] && echo target/venv-train/bin/python || echo python3)}
out=target/e2e
mkdir -p "$out"
"$PY" tests/web/make_clip.py "${SPIKETRACK_DATA:-../shared/data}/sequences/OTB_Man" "$out/clip.y4m" "$out/clip.json" 8
node tests/web/e2e.mjs "$out/clip.y4m" "$out/clip.json" "$out"
