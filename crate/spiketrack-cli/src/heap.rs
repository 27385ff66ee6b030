//! The process heap's settings, natively with glibc: the tracker allocates and frees its layers'
//! buffers (up to a few MB each) on every frame, on a worker thread of the kernels' pool. With
//! glibc's defaults that worker's arena gives the freed top of its heap back to the kernel
//! (`madvise`, above the trim threshold) and large buffers come from fresh `mmap`s, so the next
//! frame faults the same pages in again, zeroed: on this project's 2-core VM that was about a
//! sixth of the ANN's frame in the kernel (`perf`), and the frame took about 1.5x longer
//! (docs/benchmark.md). Raising both thresholds keeps the pages; the heap then stays at its peak
//! (tens of MB), which a tracker reaches on its first frame anyway.

/// Bytes of free heap top that glibc keeps instead of trimming.
#[cfg(all(target_os = "linux", target_env = "gnu"))]
const TRIM_THRESHOLD: libc::c_int = 1 << 30;
/// Allocations from this size on get their own `mmap` (glibc's largest: 32 MB on 64-bit hosts).
#[cfg(all(target_os = "linux", target_env = "gnu"))]
const MMAP_THRESHOLD: libc::c_int = 32 << 20;

/// Applies the settings above (glibc only; elsewhere nothing). Called once, before any thread
/// starts. Returns whether both were accepted.
pub fn keep_pages() -> bool {
    #[cfg(all(target_os = "linux", target_env = "gnu"))]
    {
        // SAFETY: mallopt only sets allocator parameters; it is called before other threads exist.
        unsafe {
            libc::mallopt(libc::M_TRIM_THRESHOLD, TRIM_THRESHOLD) == 1
                && libc::mallopt(libc::M_MMAP_THRESHOLD, MMAP_THRESHOLD) == 1
        }
    }
    #[cfg(not(all(target_os = "linux", target_env = "gnu")))]
    {
        false
    }
}
