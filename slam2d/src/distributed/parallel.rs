//! Independent robots' work side by side: their condensations do not depend on each other, so
//! they run on several threads and come back in robot order, the same whatever the thread count.

use crate::error::Result;
use std::sync::atomic::{AtomicUsize, Ordering};

/// `work(i)` for every `i` in `0..count`, on at most `threads` threads, in index order. Each item
/// is computed by one call on one thread, so the results do not depend on `threads`; the error
/// returned is that of the first failing index. With more than one thread, each item's factor
/// work stays on its thread ([`factorgraph::on_this_thread`]): a robot's condensation then takes
/// about the time it would on a machine of its own, which is what its reported seconds mean.
///
/// # Errors
/// The first (by index) error of `work`.
pub(super) fn each<T: Send>(
    count: usize,
    threads: usize,
    work: impl Fn(usize) -> Result<T> + Sync,
) -> Result<Vec<T>> {
    let threads = threads.clamp(1, count.max(1));
    if threads == 1 {
        return (0..count).map(work).collect();
    }
    let next = AtomicUsize::new(0);
    let mut done: Vec<(usize, Result<T>)> = std::thread::scope(|scope| {
        let workers: Vec<_> = (0..threads)
            .map(|_| {
                scope.spawn(|| {
                    let mut mine = Vec::new();
                    loop {
                        let i = next.fetch_add(1, Ordering::Relaxed);
                        if i >= count {
                            break mine;
                        }
                        mine.push((i, factorgraph::on_this_thread(|| work(i))));
                    }
                })
            })
            .collect();
        // A worker that panicked takes the process down, as the same work would on one thread.
        workers.into_iter().flat_map(|w| w.join().unwrap_or_else(|p| std::panic::resume_unwind(p))).collect()
    });
    done.sort_by_key(|(i, _)| *i);
    done.into_iter().map(|(_, r)| r).collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::error::Slam2dError;

    #[test]
    fn results_come_back_in_order_whatever_the_thread_count() {
        for threads in [1, 2, 3, 8] {
            let squares = each(10, threads, |i| Ok(i * i)).unwrap();
            assert_eq!(squares, (0..10).map(|i| i * i).collect::<Vec<_>>(), "{threads} threads");
        }
        let failing = each(6, 2, |i| {
            if i % 2 == 1 { Err(Slam2dError::InvalidParameter(format!("item {i}"))) } else { Ok(i) }
        });
        assert!(matches!(failing, Err(Slam2dError::InvalidParameter(m)) if m == "item 1"));
        assert!(each(0, 4, Ok).unwrap().is_empty());
    }
}
