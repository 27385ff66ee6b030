#!/usr/bin/env bash
# The gateway against clients no one here wrote: npm roslib (roslibjs) and PyPI roslibpy.
# .ci/run installs them (tests/gateway/node_modules from package-lock.json; target/venv-gateway).
set -euo pipefail
cd "$(dirname "$0")/../.."
cargo build -q --release -p spiketrack-gateway
BIN=$PWD/target/release/spiketrack-gateway
node tests/gateway/roslib_test.mjs "$BIN"
# roslibpy logs a traceback for every status op it has no handler for; the checks print "ok:" lines
target/venv-gateway/bin/python tests/gateway/roslibpy_test.py "$BIN" 2> >(grep -v -e "^Traceback" -e "^  " -e "RosBridgeException" -e "^Exception on start_listening" >&2)
# the page served by the gateway (--web web) under its CSP in headless Chromium (needs web/pkg)
node tests/gateway/page_csp.mjs "$BIN"
