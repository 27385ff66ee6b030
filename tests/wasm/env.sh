# Sourced by .ci/run: reads wasm-pack.toml and exports the wasm test settings.
WASM_BINDGEN_CLI=$(python3 -c "import tomllib;print(tomllib.load(open('wasm-pack.toml','rb'))['wasm']['wasm_bindgen_cli'])")
WASM_RUSTFLAGS=$(python3 -c "import tomllib;print(tomllib.load(open('wasm-pack.toml','rb'))['wasm']['rustflags'])")
export WASM_BINDGEN_CLI
export CARGO_TARGET_WASM32_UNKNOWN_UNKNOWN_RUSTFLAGS="$WASM_RUSTFLAGS"
export CARGO_TARGET_WASM32_WASIP1_RUSTFLAGS="$WASM_RUSTFLAGS"
export CARGO_TARGET_WASM32_UNKNOWN_UNKNOWN_RUNNER=wasm-bindgen-test-runner
export CARGO_TARGET_WASM32_WASIP1_RUNNER="node --no-warnings --no-turbo-fast-api-calls $PWD/tests/wasi/run.mjs"
