#!/usr/bin/env bash
# The README's test command: lint, native tests, the same tests under wasm32 (Node) and WASI (node:wasi),
# then the CLI end to end on real sequences.
set -euo pipefail
cd "$(dirname "$0")/.."
source tests/wasm/env.sh
cargo fmt --all -- --check
cargo clippy --workspace --all-targets -- -D warnings
cargo test --workspace
# node:wasi runs with --no-turbo-fast-api-calls (tests/wasm/env.sh): Node 20's WASI fast calls segfault (nodejs/node#53087).
cargo test --target wasm32-wasip1 -p spiketrack --lib --tests
cargo test --target wasm32-unknown-unknown -p spiketrack --test parity --test snn --test motion --test default_model --test stepped --test audio --test session
# the wasm-bindgen bindings: their tests in Node, then the generated packages (web and Node)
cargo test --target wasm32-unknown-unknown -p spiketrack-web
# the same binding tests in headless Chromium (wasm-bindgen-test-runner drives it through chromedriver)
WASM_BINDGEN_USE_BROWSER=1 CHROMEDRIVER="$(command -v chromedriver)" cargo test --target wasm32-unknown-unknown -p spiketrack-web
bash web/build.sh
node tests/web/node_smoke.cjs
# the gateway with roslibjs and roslibpy
bash tests/gateway/run.sh
# the page's robot link (web/robot.js) against a recording rosbridge server and the gateway
node tests/web/robot_link_test.mjs target/release/spiketrack-gateway
# the page end to end in headless Chromium with a fake webcam (a real sequence): tracking, the charts
# (drawn and redrawn; screenshots in target/e2e), the robot panel, bad inputs
bash tests/web/e2e.sh
# the page's throughput at a 30 fps camera, a 5 s smoke (the benchmark: docs/benchmark.md)
bash tests/web/throughput.sh 5 30
# the model pipeline: training stages and export on a few frames, the export run by the tracker
bash models/train/smoke.sh
# the detector's quality script on 3 frames (the full table: models/detector/MODEL_CARD.md)
bash tests/detect/smoke.sh
# the CLI on real sequences: native = node:wasi = wasmtime, eval/bench smoke, metric cross-check
bash tests/cli/run.sh
# one record type: the CLI (native) and the web bindings (wasm in Node) give equal per-frame records
node tests/web/record_parity.cjs target/release/spiketrack

# listening (wake, direction, turn): the core audio tests and the wake closed loop
# (crate/spiketrack-gateway/tests/wake_loop.rs) ran above natively and under WASI, and in wasm32
# under Node with the others; the CLI's listen subcommand natively = node:wasi = wasmtime, bad
# inputs named
cargo build -q --release --target wasm32-wasip1 -p spiketrack-cli
# (`--workspace --test X` reuses the build of `cargo test --workspace` above: `-p spiketrack-cli`
# alone resolves other dependency features and compiles the core crate again, ~1.5 min on 2 cores)
SPIKETRACK_WASM=$PWD/target/wasm32-wasip1/release/spiketrack.wasm cargo test --workspace --test listen
# the robot command (one Session: video, audio, detector, tracker, rosbridge) natively = node:wasi =
# wasmtime, and natively over a websocket with odometry
SPIKETRACK_WASM=$PWD/target/wasm32-wasip1/release/spiketrack.wasm cargo test --workspace --test robot
# the page's listening path in headless Chromium with a fake microphone (needs web/pkg and the gateway)
cargo build -q --release -p spiketrack-gateway
node tests/web/audio_e2e.mjs target/release/spiketrack-gateway target/e2e-audio
# the evaluation against pyroomacoustics (small N) and the wasm speed under node:wasi
bash tests/audio/smoke.sh

# the README's commands (quick start and its picture, the run command, the library example) on a
# clone of HEAD with nothing beside it, and every README command accounted for (last: its builds
# share target/ and replace target/release/spiketrack with the clone's build of the same commit)
bash tests/readme/run.sh
