#!/usr/bin/env bash
# The README's test command: lint, native tests, the same tests under wasm32 (Node) and WASI (node:wasi).
set -euo pipefail
cd "$(dirname "$0")/.."
source tests/wasm/env.sh
cargo fmt --all -- --check
cargo clippy --workspace --all-targets -- -D warnings
cargo test --workspace
cargo test --target wasm32-wasip1 -p spiketrack
cargo test --target wasm32-unknown-unknown -p spiketrack --test parity --test snn
