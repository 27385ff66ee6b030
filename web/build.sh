#!/usr/bin/env bash
# Builds the wasm package of crate/spiketrack-web (simd128, settings from wasm-pack.toml):
#   web/pkg/      ES module for the browser (--target web), with TypeScript types
#   target/pkg-node/  CommonJS package for Node (--target nodejs), used by tests/web/node_smoke.cjs
set -euo pipefail
cd "$(dirname "$0")/.."
source tests/wasm/env.sh
cargo build -q --release --target wasm32-unknown-unknown -p spiketrack-web
WASM=target/wasm32-unknown-unknown/release/spiketrack_web.wasm
wasm-bindgen --target web --out-dir web/pkg "$WASM"
wasm-bindgen --target nodejs --out-dir target/pkg-node "$WASM"
echo "built web/pkg ($(du -k web/pkg/spiketrack_web_bg.wasm | cut -f1) kB wasm) and target/pkg-node"
