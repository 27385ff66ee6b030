//! `--threads`: the rayon pool that the tracker's kernels split their outputs across
//! (`spiketrack::par`), natively. Under WASI (no threads) the kernels run in the calling thread.
use anyhow::Result;

/// Most `--threads`.
pub const MAX_THREADS: usize = 256;

/// The kernels' thread pool (none under WASI).
#[cfg(not(target_os = "wasi"))]
pub type Pool = rayon::ThreadPool;
/// The kernels' thread pool (none under WASI).
#[cfg(target_os = "wasi")]
pub type Pool = ();

/// The pool for `--threads n` (default: the available cores), or an error for 0, more than
/// [`MAX_THREADS`], or more than 1 under WASI.
pub fn pool(n: Option<usize>) -> Result<Pool> {
    if let Some(n) = n {
        if n == 0 || n > MAX_THREADS {
            anyhow::bail!("--threads {n}: must be 1 to {MAX_THREADS}");
        }
    }
    native(n)
}

#[cfg(not(target_os = "wasi"))]
fn native(n: Option<usize>) -> Result<Pool> {
    let n = n.unwrap_or_else(|| std::thread::available_parallelism().map_or(1, |n| n.get()));
    Ok(rayon::ThreadPoolBuilder::new()
        .num_threads(n.min(MAX_THREADS))
        // the main thread's stack: the whole command runs on a worker of the pool
        .stack_size(8 << 20)
        .thread_name(|i| format!("spiketrack-{i}"))
        .build()?)
}

#[cfg(target_os = "wasi")]
fn native(n: Option<usize>) -> Result<Pool> {
    match n {
        None | Some(1) => Ok(()),
        Some(n) => anyhow::bail!(
            "--threads {n}: this wasm32-wasip1 build has no threads (run the native build for more than 1)"
        ),
    }
}

/// Runs `f` with the kernels on `pool`'s threads.
#[cfg(not(target_os = "wasi"))]
pub fn install<R: Send>(pool: Pool, f: impl FnOnce() -> R + Send) -> R {
    pool.install(f)
}

/// Runs `f` (in this thread: WASI has no threads).
#[cfg(target_os = "wasi")]
pub fn install<R>(_pool: Pool, f: impl FnOnce() -> R) -> R {
    f()
}
