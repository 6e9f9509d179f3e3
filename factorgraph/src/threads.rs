//! How many threads the library uses, and the one way it splits work among them.
//!
//! Work over the factors of a graph (linearisation, error evaluation) is cut into chunks of
//! [`CHUNK`] factors; each chunk is processed in factor order, and chunk results are combined
//! in chunk order. The chunks do not depend on the thread count, so neither do the results: one
//! thread and many give the same bits.

#[cfg(not(feature = "parallel"))]
use crate::FactorGraphError;
use crate::Result;
use std::cell::Cell;
use std::sync::atomic::{AtomicUsize, Ordering};

/// Factors per chunk of work.
pub(crate) const CHUNK: usize = 1024;

static THREADS: AtomicUsize = AtomicUsize::new(1);

thread_local! {
    /// Set within [`on_this_thread`]: this thread's factor work stays on it.
    static ALONE: Cell<bool> = const { Cell::new(false) };
}

#[cfg(feature = "parallel")]
static POOL: std::sync::Mutex<Option<std::sync::Arc<rayon::ThreadPool>>> = std::sync::Mutex::new(None);

/// Sets how many threads the library uses for linearising and evaluating the factors of a graph:
/// the results are the same whatever the count. 1, the default, is sequential; more needs the
/// `parallel` feature (rayon). The factorisations (faer's dense QR and the sparse Cholesky of
/// [`crate::sparse::SparseNormalEquations`]) always run on one thread: faer's parallel kernels
/// do not give the same bits from run to run.
///
/// # Errors
/// [`crate::FactorGraphError::InvalidParameter`] for no threads, for more than one thread
/// without the `parallel` feature, or if the thread pool cannot be made.
pub fn set_threads(threads: usize) -> Result<()> {
    if threads == 0 {
        return Err(crate::FactorGraphError::InvalidParameter("the thread count must be at least 1".into()));
    }
    if threads == 1 {
        THREADS.store(1, Ordering::Relaxed);
        return Ok(());
    }
    #[cfg(feature = "parallel")]
    {
        let pool = rayon::ThreadPoolBuilder::new().num_threads(threads).build().map_err(|e| {
            crate::FactorGraphError::InvalidParameter(format!("cannot start {threads} threads: {e}"))
        })?;
        *POOL.lock().unwrap_or_else(std::sync::PoisonError::into_inner) = Some(std::sync::Arc::new(pool));
        THREADS.store(threads, Ordering::Relaxed);
        Ok(())
    }
    #[cfg(not(feature = "parallel"))]
    {
        Err(FactorGraphError::InvalidParameter(format!(
            "{threads} threads asked for, but factorgraph was built without the `parallel` feature"
        )))
    }
}

/// The thread count [`set_threads`] set (1 unless it was called).
pub fn threads() -> usize {
    THREADS.load(Ordering::Relaxed)
}

/// `work()`, with the factor work it does (linearisation, error evaluation) on the calling
/// thread alone, whatever [`set_threads`] said. For callers that already run independent jobs
/// side by side on every core: each job then runs as it would on a machine of its own, and
/// does not wait on the pool that the others keep busy. The results are the same bits.
pub fn on_this_thread<R>(work: impl FnOnce() -> R) -> R {
    /// Puts the flag back as it was, also when `work` panics.
    struct Restore(bool);
    impl Drop for Restore {
        fn drop(&mut self) {
            ALONE.set(self.0);
        }
    }
    let _restore = Restore(ALONE.replace(true));
    work()
}

/// `work` on each chunk of `items` with the matching chunk of `slots` (which must be as long),
/// on the library's threads; the results in chunk order.
pub(crate) fn for_chunks<T, S, R>(
    items: &[T],
    slots: &mut [S],
    work: impl Fn(&[T], &mut [S]) -> R + Sync,
) -> Vec<R>
where
    T: Sync,
    S: Send,
    R: Send,
{
    debug_assert_eq!(items.len(), slots.len());
    #[cfg(feature = "parallel")]
    if threads() > 1 && items.len() > CHUNK && !ALONE.get() {
        let pool = POOL.lock().unwrap_or_else(std::sync::PoisonError::into_inner).clone();
        if let Some(pool) = pool {
            use rayon::prelude::*;
            return pool.install(|| {
                items.par_chunks(CHUNK).zip(slots.par_chunks_mut(CHUNK)).map(|(i, s)| work(i, s)).collect()
            });
        }
    }
    items.chunks(CHUNK).zip(slots.chunks_mut(CHUNK)).map(|(i, s)| work(i, s)).collect()
}

/// `work` on each of `parts` (one per chunk of [`CHUNK`] items, made by the caller), on the
/// library's threads; the results in order.
pub(crate) fn map_parts<P: Send, R: Send>(parts: Vec<P>, work: impl Fn(P) -> R + Sync + Send) -> Vec<R> {
    #[cfg(feature = "parallel")]
    if threads() > 1 && parts.len() > 1 && !ALONE.get() {
        let pool = POOL.lock().unwrap_or_else(std::sync::PoisonError::into_inner).clone();
        if let Some(pool) = pool {
            use rayon::prelude::*;
            return pool.install(|| parts.into_par_iter().map(work).collect());
        }
    }
    parts.into_iter().map(work).collect()
}

/// `work` on each chunk of `items`, on the library's threads; the results in chunk order.
pub(crate) fn map_chunks<T: Sync, R: Send>(items: &[T], work: impl Fn(&[T]) -> R + Sync) -> Vec<R> {
    let mut none = vec![(); items.len()];
    for_chunks(items, &mut none, |i, _| work(i))
}
