//! The thread pool every parallel kernel runs on.
//!
//! One pool, sized by `SHRS_NUM_THREADS` when set and by the number of cores otherwise,
//! and resizable at run time with [`set_num_threads`]. Kernels call [`install`] so the
//! pool's size bounds both rayon loops and faer's blocked linear algebra.

use std::sync::{Arc, OnceLock, RwLock};

use crate::error::{Result, ShrsError};

fn slot() -> &'static RwLock<Arc<rayon::ThreadPool>> {
    static POOL: OnceLock<RwLock<Arc<rayon::ThreadPool>>> = OnceLock::new();
    POOL.get_or_init(|| {
        let threads = std::env::var("SHRS_NUM_THREADS").ok().and_then(|v| v.trim().parse::<usize>().ok()).unwrap_or(0);
        RwLock::new(Arc::new(build(threads).expect("the default thread pool must build")))
    })
}

fn build(threads: usize) -> std::result::Result<rayon::ThreadPool, rayon::ThreadPoolBuildError> {
    rayon::ThreadPoolBuilder::new().num_threads(threads).thread_name(|i| format!("shrs-{i}")).build()
}

/// Use `threads` worker threads from now on (0 means one per core).
pub fn set_num_threads(threads: usize) -> Result<()> {
    let pool = build(threads).map_err(|e| ShrsError::param("num_threads", e.to_string()))?;
    *slot().write().unwrap_or_else(|p| p.into_inner()) = Arc::new(pool);
    Ok(())
}

/// The number of worker threads in use.
pub fn num_threads() -> usize {
    current().current_num_threads()
}

fn current() -> Arc<rayon::ThreadPool> {
    slot().read().unwrap_or_else(|p| p.into_inner()).clone()
}

/// Run `op` inside the shrs pool.
pub fn install<R: Send>(op: impl FnOnce() -> R + Send) -> R {
    let pool = current();
    pool.install(op)
}

/// faer's parallelism setting matching the pool `op` runs in.
pub(crate) fn faer_par() -> faer::Par {
    let threads = rayon::current_num_threads();
    if threads <= 1 {
        faer::Par::Seq
    } else {
        faer::Par::rayon(threads)
    }
}

/// Items per task in the per-vertex and per-face passes: large enough that splitting
/// costs nothing measurable, small enough that both cores get work on a mesh of a few
/// thousand vertices.
pub(crate) const PER_TASK: usize = 4096;

/// The index of the first item of `items` that satisfies `bad`, searched in parallel.
///
/// Parallel over whole chunks, each scanned by a plain loop: rayon's item-by-item
/// `position_first` costs several times a serial scan on these one-comparison tests.
pub(crate) fn first_index<T: Sync>(items: &[T], bad: impl Fn(&T) -> bool + Sync) -> Option<usize> {
    use rayon::prelude::*;
    let (chunk, within) = install(|| {
        items.par_chunks(PER_TASK).enumerate().find_map_first(|(chunk, part)| part.iter().position(&bad).map(|within| (chunk, within)))
    })?;
    Some(chunk * PER_TASK + within)
}

/// A pointer to a slice that several threads write at provably disjoint indices.
pub(crate) struct SharedSlice<T>(pub(crate) *mut T);

// SAFETY: only used where each index is written by one thread (see the callers).
unsafe impl<T: Send> Sync for SharedSlice<T> {}

impl<T> SharedSlice<T> {
    /// # Safety
    /// `index` is in bounds and no other thread reads or writes it concurrently.
    pub(crate) unsafe fn write(&self, index: usize, value: T) {
        unsafe { self.0.add(index).write(value) }
    }
}

/// The first half of a parallel stable counting sort: `items` in contiguous parts of
/// `part_len`, each counting its own buckets, and for each part where its run of each
/// bucket starts in the sorted output (bucket by bucket, earlier parts first).
///
/// The caller scatters each part's items to `starts[part][bucket]`, incrementing it:
/// every output index is then written exactly once, and the order within a bucket is
/// the input order. Call inside [`install`].
pub(crate) fn bucket_starts<T: Sync>(items: &[T], part_len: usize, buckets: usize, bucket: impl Fn(&T) -> usize + Sync) -> Vec<Vec<usize>> {
    use rayon::prelude::*;
    let mut starts: Vec<Vec<usize>> = items
        .par_chunks(part_len.max(1))
        .map(|part| {
            let mut counts = vec![0usize; buckets];
            part.iter().for_each(|item| counts[bucket(item)] += 1);
            counts
        })
        .collect();
    let mut next = 0;
    for b in 0..buckets {
        for part in starts.iter_mut() {
            let count = part[b];
            part[b] = next;
            next += count;
        }
    }
    starts
}
