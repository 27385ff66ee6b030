#!/usr/bin/env bash
# CI smoke of the listening evaluation (the full report is outside CI: see docs/audio.md
# and docs/audio_eval.md): a tiny set from tests/audio/generate.py (2 rooms at RT60 0.4 s, SNR 10 dB, 4-mic array,
# 20 s of noise per kind), scored by tests/audio/report.py beside pyroomacoustics' SRP-PHAT and
# NormMUSIC; a directional-noise set of 2 utterances and 30 s of the noise alone; a talk show on from
# the first sample (12 utterances, 30 s of the show alone); then the WASI build's speed under node:wasi on 60 s of 4-channel audio.
# Needs the venv .ci/run makes (target/venv-audio: pyroomacoustics, numpy, scipy) and espeak-ng.
set -euo pipefail
cd "$(dirname "$0")/../.."
PY=${AUDIO_PY:-target/venv-audio/bin/python}
OUT=target/audio-smoke
rm -rf "$OUT"
cargo build -q --release -p spiketrack-cli
"$PY" tests/audio/generate.py --out "$OUT" --rooms 2 --rt60 0.4 --snr 10 --arrays respeaker4 --noise-minutes 0.34 --seed 7 > /dev/null
"$PY" tests/audio/report.py --data "$OUT" --json-out "$OUT/report.json" --out "$OUT/report.md" > /dev/null
"$PY" - "$OUT/report.json" <<'PY'
import json, sys
r = json.load(open(sys.argv[1]))["rows"]
woke = [x for x in r if x["woke"]]
errs = sorted(x["error"] for x in woke)
assert len(r) == 6, len(r)
assert len(woke) >= 4, f"only {len(woke)} of {len(r)} utterances woke"
assert errs[len(errs) // 2] < 15, errs
assert all(x["SRP"] is not None and x["NormMUSIC"] is not None for x in r)
print(f"ok: audio report smoke: {len(woke)}/{len(r)} utterances woke, median error {errs[len(errs) // 2]:.1f} deg")
PY
# directional noise: band-limited noise 10 dB below the speech from 60-150 degrees away, commands
# with commas; one wake per utterance, from the talker, and none from the noise alone (30 s)
DIR=target/audio-smoke-dir
rm -rf "$DIR"
"$PY" tests/audio/generate.py --out "$DIR" --rooms 2 --rt60 0.4 --snr 15 --arrays respeaker4 --noises dir-band \
  --dir-snr 10 --phrases commands --noise-minutes 0.5 --seed 7 > /dev/null
"$PY" tests/audio/report.py --data "$DIR" --json-out "$DIR/report.json" --out "$DIR/report.md" > /dev/null
"$PY" - "$DIR/report.json" <<'PY'
import json, sys
j = json.load(open(sys.argv[1]))
r, fw = j["rows"], j["false_wakes"]
assert len(r) == 2, len(r)
assert all(x["wakes"] == 1 for x in r), [x["wakes"] for x in r]
assert all(x["error"] < 15 for x in r), [x["error"] for x in r]
alone = sum(x[3] for x in fw if x[0] == "noise")
assert alone == 0, f"{alone} wakes on the directional noise alone"
print(f"ok: directional-noise smoke: one wake per utterance, errors {[round(x['error'], 1) for x in r]} deg, no wake on the noise alone")
PY
# a talk show on from the first sample (espeak-ng babble 5-10 dB below the speech, from elsewhere),
# the talker 1-2 s in: the noise field learns the show in the listener's first second
# (audio::noise::STARTUP_FRAMES), so the talker wakes the robot once, towards them, and the show
# alone never does (a tuning seed: 9 of 12 before the start-up window, 12 of 12 with it)
SHOW=target/audio-smoke-show
rm -rf "$SHOW"
"$PY" tests/audio/generate.py --out "$SHOW" --rooms 6 --rt60 0.3 --snr 15 --arrays respeaker4 --noises dir-babble \
  --dir-snr 5,10 --phrases commands --noise-minutes 0.5 --seed 12 > /dev/null
"$PY" tests/audio/report.py --data "$SHOW" --no-peers --json-out "$SHOW/report.json" --out "$SHOW/report.md" > /dev/null
"$PY" - "$SHOW/report.json" <<'PY'
import json, sys
j = json.load(open(sys.argv[1]))
r, fw = j["rows"], j["false_wakes"]
good = [x for x in r if x["wakes"] == 1 and not x["at_noise"] and x["error"] is not None and x["error"] <= 15]
assert len(r) == 12, len(r)
assert len(good) >= 11, f"only {len(good)} of {len(r)} utterances gave one wake within 15 degrees"
assert not any(x["at_noise"] for x in r), "a first wake at the talk show"
alone = sum(x[3] for x in fw if x[0] == "noise")
assert alone == 0, f"{alone} wakes on the talk show alone"
print(f"ok: talk-show smoke: {len(good)}/{len(r)} one wake within 15 degrees, none at the show, none on the show alone")
PY
# processing speed in wasm under Node, one thread: 60 s of 4-channel 16 kHz audio
cargo build -q --release --target wasm32-wasip1 -p spiketrack-cli
"$PY" - "$OUT/long.wav" <<'PY'
import sys
import numpy as np, scipy.io.wavfile as w
rng = np.random.default_rng(0)
w.write(sys.argv[1], 16000, (rng.standard_normal((60 * 16000, 4)) * 1000).astype(np.int16))
PY
# an absolute path: node:wasi resolves a relative one against `/`, not the current folder
t0=$(date +%s.%N)
node --no-warnings --no-turbo-fast-api-calls tests/wasi/run.mjs target/wasm32-wasip1/release/spiketrack.wasm \
  listen "$PWD/$OUT/long.wav" --array respeaker4 --json --wakes-only > "$OUT/long.out"
t1=$(date +%s.%N)
# white noise alone: no wake
! grep -q '"event":"wake"' "$OUT/long.out" || { echo "FAIL: a wake on 60 s of white noise"; exit 1; }
python3 -c "import sys; t=float(sys.argv[2])-float(sys.argv[1]); print(f'ok: wasm32-wasip1 under node:wasi: 60 s of 4-channel audio in {t:.2f} s ({100*t/60:.2f} % of real time)')" "$t0" "$t1"
