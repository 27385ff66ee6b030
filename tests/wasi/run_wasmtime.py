"""Cargo runner for wasm32-wasip1 under wasmtime (PyPI `wasmtime`), the second WASI runtime.

Usage: python3 tests/wasi/run_wasmtime.py file.wasm [args...]; the current directory is preopened as `.` and
the root as `/` (absolute paths), like tests/wasi/run.mjs does for Node. Exits with the program's exit code.
"""
import sys

import wasmtime


def main() -> int:
    wasm, *args = sys.argv[1:]
    config = wasmtime.Config()
    config.wasm_simd = True
    engine = wasmtime.Engine(config)
    linker = wasmtime.Linker(engine)
    linker.define_wasi()
    store = wasmtime.Store(engine)
    wasi = wasmtime.WasiConfig()
    wasi.argv = [wasm, *args]
    wasi.inherit_stdin()
    wasi.inherit_stdout()
    wasi.inherit_stderr()
    wasi.preopen_dir(".", ".")
    wasi.preopen_dir("/", "/")
    store.set_wasi(wasi)
    module = wasmtime.Module.from_file(engine, wasm)
    instance = linker.instantiate(store, module)
    try:
        instance.exports(store)["_start"](store)
    except wasmtime.ExitTrap as e:
        return e.code
    return 0


if __name__ == "__main__":
    sys.exit(main())
