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
