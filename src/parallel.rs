//! The thread pool every parallel kernel runs on.
//!
//! One pool, sized by `SHRS_NUM_THREADS` when set and by the number of cores otherwise,
//! and resizable at run time with [`set_num_threads`]. Kernels call [`install`] so the
//! pool's size bounds both rayon loops and faer's blocked linear algebra.
//!
//! The pool belongs to the process that built it: a child made by `fork()` inherits the
//! pool's bookkeeping but none of its threads, so work handed to it would wait forever.
//! Each use therefore checks the process id and builds a fresh pool of the same size in a
//! child. When the system refuses that many threads (`ulimit -u`, cgroup pids limits) the
//! pool falls back to fewer, and [`ready`] says so, so the bindings can warn once.

use std::sync::{Arc, Mutex, OnceLock, RwLock};

use crate::error::{Result, ShrsError};

/// The most threads `SHRS_NUM_THREADS` and [`set_num_threads`] accept: far beyond any
/// useful count, and small enough that a typo cannot ask the kernel for 10⁵ stacks.
pub const MAX_THREADS: usize = 4096;

struct Pool {
    pool: Arc<rayon::ThreadPool>,
    /// The size asked for (0: one per core), kept so a forked child asks for the same.
    requested: usize,
    /// The process the pool's threads live in.
    pid: u32,
}

fn slot() -> &'static RwLock<Option<Pool>> {
    static POOL: OnceLock<RwLock<Option<Pool>>> = OnceLock::new();
    POOL.get_or_init(|| RwLock::new(None))
}

/// A fallback notice not yet shown to the user.
fn notice() -> &'static Mutex<Option<String>> {
    static NOTICE: OnceLock<Mutex<Option<String>>> = OnceLock::new();
    NOTICE.get_or_init(|| Mutex::new(None))
}

fn build(threads: usize) -> std::result::Result<rayon::ThreadPool, rayon::ThreadPoolBuildError> {
    rayon::ThreadPoolBuilder::new().num_threads(threads).thread_name(|i| format!("shrs-{i}")).build()
}

/// Parse a `SHRS_NUM_THREADS` value: a whole number from 0 (one per core) to [`MAX_THREADS`].
pub fn parse_threads(text: &str) -> Result<usize> {
    let refuse = |why: &str| {
        ShrsError::param(
            "SHRS_NUM_THREADS",
            format!("{text:?} {why}; set it to a whole number of threads from 1 to {MAX_THREADS}, or 0 (or unset it) for one per core"),
        )
    };
    let trimmed = text.trim();
    if trimmed.is_empty() || !trimmed.bytes().all(|b| b.is_ascii_digit()) {
        return Err(refuse("is not a whole number of threads"));
    }
    match trimmed.parse::<usize>() {
        Ok(threads) if threads <= MAX_THREADS => Ok(threads),
        _ => Err(refuse("is more threads than shrs starts")),
    }
}

/// The pool size `SHRS_NUM_THREADS` asks for (0 when unset), refusing a value it cannot mean.
pub fn requested_from_environment() -> Result<usize> {
    match std::env::var("SHRS_NUM_THREADS") {
        Ok(text) => parse_threads(&text),
        Err(std::env::VarError::NotPresent) => Ok(0),
        Err(std::env::VarError::NotUnicode(_)) => {
            Err(ShrsError::param("SHRS_NUM_THREADS", "is not valid text; set it to a whole number of threads, or unset it"))
        }
    }
}

/// Build a pool of `requested` threads, or of as many as the system allows: halving the
/// count until the threads start. Returns the pool and, after a fallback, what happened.
fn build_or_fewer(requested: usize) -> Result<(rayon::ThreadPool, Option<String>)> {
    let wanted = if requested == 0 { std::thread::available_parallelism().map_or(1, |n| n.get()) } else { requested };
    let mut threads = wanted;
    let mut refused: Option<String> = None;
    loop {
        match build(threads) {
            Ok(pool) if threads == wanted => return Ok((pool, None)),
            Ok(pool) => {
                let why = refused.unwrap_or_default();
                let note = format!(
                    "shrs could not start {wanted} worker threads ({why}: a process, thread or memory limit such as ulimit -u), so it runs {threads}; set SHRS_NUM_THREADS={threads} or lower to silence this"
                );
                return Ok((pool, Some(note)));
            }
            Err(error) if threads > 1 => {
                refused.get_or_insert(error.to_string());
                // The failed attempt's threads are told to exit, but hold their stacks and
                // their place in the process count until they have; let them go first.
                std::thread::sleep(std::time::Duration::from_millis(50));
                threads /= 2;
            }
            Err(error) => {
                return Err(ShrsError::param(
                    "SHRS_NUM_THREADS",
                    format!(
                        "shrs could not start even one worker thread ({error}); the process has hit a limit on threads or memory (ulimit -u or -v, or the container's pids limit): raise the limit, or run fewer processes at once"
                    ),
                ))
            }
        }
    }
}

/// Make sure this process has a working pool, building it on first use and again in a
/// child after `fork()`. Returns a notice when the pool has fewer threads than asked for
/// (once per fallback). Refuses an unparsable `SHRS_NUM_THREADS`, also once the pool runs,
/// so a typo is reported rather than ignored.
pub fn ready() -> Result<Option<String>> {
    requested_from_environment()?;
    ensure()?;
    Ok(take_notice())
}

/// [`ready`] without the notice and, once the pool runs in this process, without reading
/// the environment: the check every [`install`] makes.
fn ensure() -> Result<()> {
    let pid = std::process::id();
    if slot().read().unwrap_or_else(|p| p.into_inner()).as_ref().is_some_and(|pool| pool.pid == pid) {
        return Ok(());
    }
    let mut guard = slot().write().unwrap_or_else(|p| p.into_inner());
    let size = match guard.take() {
        Some(pool) if pool.pid == pid => {
            *guard = Some(pool);
            return Ok(());
        }
        Some(inherited) => {
            // The parent's threads do not exist here; dropping the pool would signal them
            // and wait on locks they may have held at the fork, so it is leaked instead.
            let size = inherited.requested;
            std::mem::forget(inherited);
            size
        }
        None => requested_from_environment()?,
    };
    let (pool, note) = build_or_fewer(size)?;
    *guard = Some(Pool { pool: Arc::new(pool), requested: size, pid });
    if note.is_some() {
        *notice().lock().unwrap_or_else(|p| p.into_inner()) = note;
    }
    Ok(())
}

fn take_notice() -> Option<String> {
    notice().lock().unwrap_or_else(|p| p.into_inner()).take()
}

/// Use `threads` worker threads from now on (0 means one per core).
pub fn set_num_threads(threads: usize) -> Result<()> {
    if threads > MAX_THREADS {
        return Err(ShrsError::param("num_threads", format!("{threads} is more than the {MAX_THREADS} threads shrs starts")));
    }
    let pool =
        build(threads).map_err(|e| ShrsError::param("num_threads", format!("could not start {threads} threads ({e}); ask for fewer")))?;
    let mut guard = slot().write().unwrap_or_else(|p| p.into_inner());
    if let Some(inherited) = guard.take().filter(|pool| pool.pid != std::process::id()) {
        std::mem::forget(inherited);
    }
    *guard = Some(Pool { pool: Arc::new(pool), requested: threads, pid: std::process::id() });
    Ok(())
}

/// The number of worker threads in use.
pub fn num_threads() -> usize {
    current().current_num_threads()
}

fn current() -> Arc<rayon::ThreadPool> {
    if let Err(error) = ensure() {
        // The bindings call `ready` before any work and report this as a typed error;
        // only a direct Rust caller can get here with an unusable environment.
        panic!("{error}");
    }
    slot().read().unwrap_or_else(|p| p.into_inner()).as_ref().map(|pool| pool.pool.clone()).expect("ready() left a pool")
}

/// Run `op` inside the shrs pool.
pub fn install<R: Send>(op: impl FnOnce() -> R + Send) -> R {
    let pool = current();
    pool.install(op)
}

/// How many parts faer splits its parallel kernels into, whatever the pool's size.
///
/// faer's GEMM and the factorisations built on it pick their blocking from the thread
/// count they are given, so `Par::rayon(pool size)` rounded differently on 1, 2 and 7
/// threads (measured: 1e-14 relative on the normal equations, 1e-12 on a 3,000-point
/// kernel form). A fixed count fixes the blocking; the pool then only decides which
/// thread runs each part. 8 keeps a 2-core machine within a few percent of
/// `Par::rayon(2)` (`docs/benchmarks.md`, *Deterministic reductions*).
pub(crate) const FAER_PARTS: usize = 8;

/// faer's parallelism setting: always [`FAER_PARTS`] parts, run on the pool `op` runs in.
pub(crate) fn faer_par() -> faer::Par {
    faer::Par::rayon(FAER_PARTS)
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

/// The elementwise sum of the vectors `partial(0)`, …, `partial(count − 1)`, each `len`
/// long: the partials are computed in parallel and added in index order, so the sum has
/// the same bits for any thread count and schedule. The caller splits its work into
/// `count` pieces by the input's size alone. Only a few partials are held at once (at
/// most 16, and about 64 MiB of them), which bounds memory without changing the bits:
/// the running total takes them one by one in order either way. Call inside [`install`].
pub(crate) fn ordered_sum(count: usize, len: usize, partial: impl Fn(usize) -> Vec<f64> + Sync) -> Vec<f64> {
    use rayon::prelude::*;
    let round = ((64 << 20) / (8 * len.max(1))).clamp(2, 16);
    let mut total = vec![0.0; len];
    for first in (0..count).step_by(round) {
        let parts: Vec<Vec<f64>> = (first..(first + round).min(count)).into_par_iter().map(&partial).collect();
        total.par_chunks_mut(PER_TASK).enumerate().for_each(|(block, out)| {
            let (at, len) = (block * PER_TASK, out.len());
            for part in &parts {
                out.iter_mut().zip(&part[at..at + len]).for_each(|(x, y)| *x += y);
            }
        });
    }
    total
}

/// A hook polled between blocks of long computations; returning `true` stops the work
/// with [`crate::ShrsError::Interrupted`].
pub type Interrupt<'a> = &'a (dyn Fn() -> bool + Sync);

/// An [`Interrupt`] that never fires.
pub fn never() -> bool {
    false
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn thread_counts_parse_strictly() {
        assert_eq!(parse_threads("4"), Ok(4));
        assert_eq!(parse_threads(" 2 "), Ok(2));
        assert_eq!(parse_threads("0"), Ok(0));
        assert_eq!(parse_threads("4096"), Ok(MAX_THREADS));
        for bad in ["abc", "-3", "", " ", "2.5", "1e2", "+4", "4097", "100000", "99999999999999999999999"] {
            match parse_threads(bad) {
                Err(ShrsError::InvalidParameter { name: "SHRS_NUM_THREADS", reason }) => {
                    assert!(reason.contains("0 (or unset it) for one per core"), "{bad:?}: {reason}")
                }
                other => panic!("{bad:?} gave {other:?}"),
            }
        }
    }

    #[test]
    fn a_pool_from_another_process_is_replaced_not_used() {
        // What a forked child sees: a pool recorded under its parent's pid.
        set_num_threads(2).unwrap();
        {
            let mut guard = slot().write().unwrap();
            guard.as_mut().unwrap().pid = std::process::id().wrapping_add(1);
        }
        ensure().unwrap();
        let guard = slot().read().unwrap();
        let pool = guard.as_ref().unwrap();
        assert_eq!(pool.pid, std::process::id());
        assert_eq!((pool.requested, pool.pool.current_num_threads()), (2, 2));
        drop(guard);
        assert_eq!(install(|| rayon::current_num_threads()), 2);
    }
}
