//! Data parallelism of the kernels: an output buffer split into consecutive parts, one per thread
//! of the current rayon pool (the `threads` feature, native builds), each part computed by the same
//! code, in the same order, as the whole buffer would be in one thread. Every output element's
//! operations are therefore those of the sequential kernel, and the result is bit for bit the same
//! for any number of threads.
//!
//! Without the feature (wasm, or a caller that wants none) and in a pool of one thread, the work
//! runs in the calling thread. A caller picks the thread count with
//! `rayon::ThreadPool::install`; outside one, rayon's global pool (every core) is used.

/// Below this many multiply-adds (or equivalent element operations) a kernel stays in one thread:
/// handing work to another thread costs a few microseconds.
pub const MIN_PARALLEL_WORK: usize = 1 << 15;

/// The threads a kernel may use now: those of the current rayon pool (`threads` feature), else 1.
pub fn threads() -> usize {
    #[cfg(feature = "threads")]
    {
        rayon::current_num_threads()
    }
    #[cfg(not(feature = "threads"))]
    {
        1
    }
}

/// Runs `f(first_unit, part)` over `out` viewed as `out.len() / unit` units of `unit` elements
/// (e.g. the output rows of a matrix), split into consecutive parts of whole units, one part per
/// thread (at most [`threads`] parts; one part, the whole of `out`, when `work` is below
/// [`MIN_PARALLEL_WORK`] or there is one thread). `first_unit` is the index of `part`'s first unit.
/// The parts are disjoint, so `f` may write its part freely; what it reads must not depend on the
/// other parts' writes.
pub fn for_parts<T, F>(out: &mut [T], unit: usize, work: usize, f: F)
where
    T: Send,
    F: Fn(usize, &mut [T]) + Sync + Send,
{
    let units = out.len().checked_div(unit).unwrap_or(0);
    let parts = parts(units, work);
    if parts <= 1 {
        f(0, out);
        return;
    }
    let per = units.div_ceil(parts);
    #[cfg(feature = "threads")]
    {
        use rayon::prelude::*;
        out.par_chunks_mut(per * unit)
            .enumerate()
            .for_each(|(i, part)| f(i * per, part));
    }
    #[cfg(not(feature = "threads"))]
    {
        for (i, part) in out.chunks_mut(per * unit).enumerate() {
            f(i * per, part);
        }
    }
}

/// How many parts `n` items of `work` operations in all are split into now: [`threads`] (at most
/// `n`), or 1 below [`MIN_PARALLEL_WORK`].
pub fn parts(n: usize, work: usize) -> usize {
    if work < MIN_PARALLEL_WORK {
        1
    } else {
        threads().min(n).max(1)
    }
}

/// `f` of each item, one item per thread, the results in the items' order (the items are usually
/// disjoint parts of buffers, from [`parts`]).
pub fn map<T, R, F>(items: Vec<T>, f: F) -> Vec<R>
where
    T: Send,
    R: Send,
    F: Fn(T) -> R + Sync + Send,
{
    #[cfg(feature = "threads")]
    {
        use rayon::prelude::*;
        items.into_par_iter().map(f).collect()
    }
    #[cfg(not(feature = "threads"))]
    {
        items.into_iter().map(f).collect()
    }
}

/// Runs `f` (a network's pass: [`crate::snn::Runner::run_clock`]) with the current pool's other
/// threads waiting for its kernels' parts by spinning instead of sleeping: each looks for a
/// pending part in a loop
/// (`rayon::yield_now`) until `f` returns. A part handed to a sleeping thread waits for the OS to
/// wake it (tens of microseconds in a VM, and once per part: a time-stepped frame has hundreds of
/// parts, many shorter than that), so without the spinning a second thread hardly shortened a
/// frame. The cost: while `f` runs, every thread of the pool is busy (CPU time about the threads
/// times the wall time). Outside a pool of several threads (or without the `threads` feature)
/// this is `f()`. For a pool that runs one such `f` at a time (the CLI's): a helper that does not
/// start within [`TEAM_START`] (its threads busy elsewhere) returns at once when it does.
pub fn team<R>(f: impl FnOnce() -> R) -> R {
    #[cfg(feature = "threads")]
    {
        use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
        let helpers = rayon::current_num_threads().saturating_sub(1);
        let Some(caller) = rayon::current_thread_index().filter(|_| helpers > 0) else {
            return f();
        };
        let (stop, late, started) = (
            AtomicBool::new(false),
            AtomicBool::new(false),
            AtomicUsize::new(0),
        );
        rayon::in_place_scope(|s| {
            for _ in 0..helpers {
                s.spawn(|_| {
                    // a helper must not spin in the caller's thread, nor in one that took it up
                    // while `f` ran (that thread may be inside a part that `f` waits for)
                    if late.load(Ordering::Acquire) || rayon::current_thread_index() == Some(caller)
                    {
                        return;
                    }
                    started.fetch_add(1, Ordering::AcqRel);
                    while !stop.load(Ordering::Acquire) {
                        if rayon::yield_now() != Some(rayon::Yield::Executed) {
                            std::hint::spin_loop();
                        }
                    }
                });
            }
            // the helpers off this thread's queue before `f` starts
            let t0 = std::time::Instant::now();
            while started.load(Ordering::Acquire) < helpers && t0.elapsed() < TEAM_START {
                std::hint::spin_loop();
            }
            late.store(true, Ordering::Release);
            // the helpers stop when `f` returns or unwinds (a panic then reaches the caller, not
            // a scope waiting for spinning helpers)
            struct Stop<'a>(&'a AtomicBool);
            impl Drop for Stop<'_> {
                fn drop(&mut self) {
                    self.0.store(true, Ordering::Release);
                }
            }
            let _stop = Stop(&stop);
            f()
        })
    }
    #[cfg(not(feature = "threads"))]
    {
        f()
    }
}

/// How long [`team`] waits for its helpers to start before `f` runs without those that have not.
pub const TEAM_START: std::time::Duration = std::time::Duration::from_millis(5);

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parts_cover_the_buffer_in_order() {
        let mut out = vec![0usize; 10 * 3];
        for_parts(&mut out, 3, usize::MAX, |first, part| {
            for (k, row) in part.chunks_exact_mut(3).enumerate() {
                row.fill(first + k);
            }
        });
        let rows: Vec<usize> = out.chunks_exact(3).map(|r| r[0]).collect();
        assert_eq!(rows, (0..10).collect::<Vec<_>>());
        let items = map((0..10).collect(), |i: usize| 2 * i);
        assert_eq!(items, (0..10).map(|i| 2 * i).collect::<Vec<_>>());
    }

    #[test]
    fn small_or_empty_work_stays_whole() {
        let mut out = vec![1u8; 8];
        let mut calls = std::sync::atomic::AtomicUsize::new(0);
        for_parts(&mut out, 2, 10, |first, part| {
            assert_eq!((first, part.len()), (0, 8));
            calls.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
        });
        assert_eq!(*calls.get_mut(), 1);
        for_parts(&mut [] as &mut [u8], 0, usize::MAX, |_, part| {
            assert!(part.is_empty())
        });
        assert_eq!(parts(0, usize::MAX), 1);
        assert_eq!(parts(10, 10), 1);
    }

    #[cfg(feature = "threads")]
    #[test]
    fn a_team_runs_its_parts_as_without_one_and_stops_its_helpers() {
        use std::sync::atomic::{AtomicUsize, Ordering};
        let work = |n: usize| {
            let mut out = vec![0usize; n];
            for_parts(&mut out, 1, usize::MAX, |first, part| {
                for (k, v) in part.iter_mut().enumerate() {
                    *v = (first + k) * 3;
                }
            });
            out
        };
        assert_eq!(team(|| work(7)), work(7)); // outside a pool: f itself
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(3)
            .build()
            .unwrap();
        let threads = pool.install(|| {
            (0..200)
                .map(|i| {
                    let seen = std::sync::Mutex::new(std::collections::HashSet::new());
                    let out = team(|| {
                        // nested parts, as a frame's kernels: every part done, in order
                        let mut out = vec![0usize; 64 + i];
                        for_parts(&mut out, 1, usize::MAX, |first, part| {
                            seen.lock().unwrap().insert(rayon::current_thread_index());
                            part.copy_from_slice(&work(first + part.len())[first..]);
                        });
                        out
                    });
                    assert_eq!(out, work(64 + i));
                    seen.into_inner().unwrap().len()
                })
                .max()
        });
        assert!(threads.unwrap_or(0) >= 2, "no part ran beside the caller");
        // the pool's other threads busy elsewhere: the team starts without them, and when they
        // take its helpers up they return at once
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(2)
            .build()
            .unwrap();
        let (release, done) = (AtomicUsize::new(0), AtomicUsize::new(0));
        pool.in_place_scope(|s| {
            s.spawn(|_| {
                while release.load(Ordering::Acquire) == 0 {
                    std::hint::spin_loop();
                }
            });
            pool.install(|| {
                let t0 = std::time::Instant::now();
                // wait until the blocker has been taken up by the other thread
                while t0.elapsed() < 10 * TEAM_START {
                    std::hint::spin_loop();
                }
                assert_eq!(team(|| work(9)), work(9));
                done.fetch_add(1, Ordering::AcqRel);
            });
            release.store(1, Ordering::Release);
        });
        assert_eq!(done.into_inner(), 1);
        // a panic inside the team reaches the caller (its helpers stop)
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(2)
            .build()
            .unwrap();
        let r = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
            pool.install(|| team(|| -> usize { panic!("a bug in a frame") }))
        }));
        assert!(r.is_err());
        assert_eq!(pool.install(|| team(|| work(3))), work(3));
    }

    #[cfg(feature = "threads")]
    #[test]
    fn a_pool_of_two_splits_in_two() {
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(2)
            .build()
            .unwrap();
        pool.install(|| {
            assert_eq!(
                (threads(), parts(9, usize::MAX), parts(1, usize::MAX)),
                (2, 2, 1)
            );
            let mut out = vec![0usize; 9];
            let firsts = std::sync::Mutex::new(Vec::new());
            for_parts(&mut out, 1, usize::MAX, |first, part| {
                firsts.lock().unwrap().push((first, part.len()))
            });
            let mut firsts = firsts.into_inner().unwrap();
            firsts.sort();
            assert_eq!(firsts, vec![(0, 5), (5, 4)]);
        });
    }
}
