//! What the CLI's end-to-end tests share: the runtimes the binary runs under (native, and the
//! wasm32-wasip1 build under node:wasi and wasmtime when `SPIKETRACK_WASM` names it).
use std::io::Write;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Output, Stdio};

/// Where the binary runs.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Runtime {
    Native,
    Node,
    Wasmtime,
}

/// The repository root.
pub fn repo() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../..")
}

/// The native binary under test: this build's, or `SPIKETRACK_BIN` (to run these tests against
/// another build, e.g. an older one).
pub fn bin() -> PathBuf {
    std::env::var_os("SPIKETRACK_BIN").map_or_else(
        || PathBuf::from(env!("CARGO_BIN_EXE_spiketrack")),
        PathBuf::from,
    )
}

/// The wasm32-wasip1 build, when `SPIKETRACK_WASM` names it.
pub fn wasm() -> Option<PathBuf> {
    std::env::var_os("SPIKETRACK_WASM")
        .filter(|p| !p.is_empty())
        .map(PathBuf::from)
}

/// Native, and both WASI runtimes when `SPIKETRACK_WASM` names the .wasm.
pub fn runtimes() -> Vec<Runtime> {
    match wasm() {
        Some(w) => {
            assert!(w.is_file(), "SPIKETRACK_WASM={} is not a file", w.display());
            vec![Runtime::Native, Runtime::Node, Runtime::Wasmtime]
        }
        None => {
            eprintln!("WASI runs skipped: SPIKETRACK_WASM is not set (tests/cli/run.sh sets it)");
            vec![Runtime::Native]
        }
    }
}

/// The command that runs the binary under `rt` (arguments follow).
pub fn command(rt: Runtime) -> Command {
    match rt {
        Runtime::Native => Command::new(bin()),
        Runtime::Node => {
            let mut c = Command::new("node");
            c.args(["--no-warnings", "--no-turbo-fast-api-calls"])
                .arg(repo().join("tests/wasi/run.mjs"))
                .arg(wasm().unwrap());
            c
        }
        Runtime::Wasmtime => {
            let mut c = Command::new("python3");
            c.arg(repo().join("tests/wasi/run_wasmtime.py"))
                .arg(wasm().unwrap());
            c
        }
    }
}

/// Runs `c` to the end with `stdin` piped in (or none) and its output captured.
pub fn output(c: Command, stdin: Option<&[u8]>) -> Output {
    spawn(c, stdin).wait_with_output().unwrap()
}

/// Starts `c` with `stdin` written to it from a thread (or none) and its output piped.
pub fn spawn(mut c: Command, stdin: Option<&[u8]>) -> Child {
    c.stdin(if stdin.is_some() {
        Stdio::piped()
    } else {
        Stdio::null()
    })
    .stdout(Stdio::piped())
    .stderr(Stdio::piped());
    let mut child = c.spawn().unwrap();
    if let Some(data) = stdin {
        let mut s = child.stdin.take().unwrap();
        let data = data.to_vec();
        // write from a thread: the child's stdout must be drained at the same time
        std::thread::spawn(move || {
            let _ = s.write_all(&data);
        });
    }
    child
}
