#!/usr/bin/env bash
# The README's test command: lint, native tests, the same tests under wasm32 (Node) and WASI (node:wasi).
set -euo pipefail
cd "$(dirname "$0")/.."
source tests/wasm/env.sh
cargo fmt --all -- --check
cargo clippy --workspace --all-targets -- -D warnings
cargo test --workspace
# snn.rs crashes node:wasi (SIGSEGV in V8) and runs under wasm32-unknown-unknown below instead.
cargo test --target wasm32-wasip1 -p spiketrack --lib --test parity --test robustness
cargo test --target wasm32-unknown-unknown -p spiketrack --test parity --test snn
