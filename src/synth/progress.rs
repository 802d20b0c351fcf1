//! Progress within a parallel loop: the loop counts what it finishes, and the calling thread
//! reports the count as it grows, so that a caller hears of each sequence rather than of each
//! shard.

use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
use std::time::Duration;

/// How often the count is looked at while the work runs.
const POLL: Duration = Duration::from_millis(100);

/// Runs `work`, which adds to the counter it is given as it finishes items, on a thread of its
/// own, and calls `report(count)` on this thread each time the count has grown. Outside a
/// rayon pool only: from inside one (where this thread may be the pool's only worker) `work`
/// runs here and `report` hears only its final count.
pub(crate) fn counting<T: Send>(
    work: impl FnOnce(&AtomicUsize) -> T + Send,
    report: &mut dyn FnMut(usize),
) -> T {
    let finished = AtomicUsize::new(0);
    if rayon::current_thread_index().is_some() {
        let out = work(&finished);
        report(finished.load(Ordering::Relaxed));
        return out;
    }
    let (caller, ended) = (std::thread::current(), AtomicBool::new(false));
    std::thread::scope(|scope| {
        let worker = scope.spawn(|| {
            // Set on the way out, panicking or not, so that the loop below ends.
            struct End<'a>(&'a AtomicBool, &'a std::thread::Thread);
            impl Drop for End<'_> {
                fn drop(&mut self) {
                    self.0.store(true, Ordering::Release);
                    self.1.unpark();
                }
            }
            let _end = End(&ended, &caller);
            work(&finished)
        });
        let mut reported = 0;
        loop {
            let done = ended.load(Ordering::Acquire);
            let count = finished.load(Ordering::Relaxed);
            if count != reported {
                report(count);
                reported = count;
            }
            if done {
                break;
            }
            std::thread::park_timeout(POLL);
        }
        worker.join().unwrap_or_else(|panic| std::panic::resume_unwind(panic))
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use rayon::prelude::*;

    #[test]
    fn the_count_is_reported_as_it_grows_and_ends_at_the_total() {
        let mut seen = Vec::new();
        let sum: usize = counting(
            |finished| {
                (0..40usize)
                    .into_par_iter()
                    .map(|i| {
                        std::thread::sleep(Duration::from_millis(5));
                        finished.fetch_add(1, Ordering::Relaxed);
                        i
                    })
                    .sum()
            },
            &mut |n| seen.push(n),
        );
        assert_eq!(sum, (0..40usize).sum::<usize>());
        assert_eq!(seen.last(), Some(&40));
        assert!(seen.windows(2).all(|w| w[0] < w[1]), "{seen:?}");
    }

    #[test]
    fn a_panic_in_the_work_reaches_the_caller() {
        let caught = std::panic::catch_unwind(|| counting(|_| -> usize { panic!("boom") }, &mut |_| {}));
        assert!(caught.is_err());
    }
}
