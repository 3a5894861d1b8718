//! Training batches prepared one step ahead, on a thread of their own.
//!
//! Why: reading a batch's windows and cropping its images (15 ms of a 300 ms step for the cpu
//! preset's two cameras) runs on one core, and while it ran inline the training step's second
//! core sat idle. Prepared on a scoped thread, in the same order from the same random streams,
//! the batches are the ones the inline loop made: the same seed still gives the same run.

use std::sync::mpsc::{Receiver, sync_channel};
use std::thread::Scope;

/// Batches ready before they are asked for: at most one beyond the one being trained on.
const READY: usize = 1;

/// Starts `count` calls of `produce` on a thread of `scope`, each result sent as soon as the one
/// before it was taken. The first error is the last thing sent; dropping the receiver stops the
/// thread after its current batch.
pub fn prefetch<'scope, T: Send + 'scope>(
    scope: &'scope Scope<'scope, '_>,
    count: usize,
    mut produce: impl FnMut() -> anyhow::Result<T> + Send + 'scope,
) -> Receiver<anyhow::Result<T>> {
    let (sender, receiver) = sync_channel(READY);
    scope.spawn(move || {
        for _ in 0..count {
            let batch = produce();
            let failed = batch.is_err();
            if sender.send(batch).is_err() || failed {
                break;
            }
        }
    });
    receiver
}

/// The next batch, or why there is none.
pub fn take_batch<T>(batches: &Receiver<anyhow::Result<T>>) -> anyhow::Result<T> {
    batches.recv().map_err(|_| anyhow::anyhow!("the batch loader stopped early (it panicked)"))?
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn batches_arrive_in_order_and_an_error_ends_them() {
        let mut made = 0;
        let got: Vec<anyhow::Result<usize>> = std::thread::scope(|scope| {
            let batches = prefetch(scope, 10, || {
                made += 1;
                if made == 4 { anyhow::bail!("batch {made} failed") } else { Ok(made) }
            });
            (0..5).map(|_| take_batch(&batches)).collect()
        });
        assert_eq!(got[..3].iter().map(|b| *b.as_ref().expect("a batch")).collect::<Vec<_>>(), [1, 2, 3]);
        assert_eq!(got[3].as_ref().expect_err("the failure").to_string(), "batch 4 failed");
        assert!(got[4].as_ref().expect_err("nothing after it").to_string().contains("stopped early"));
    }

    #[test]
    fn a_consumer_that_stops_early_lets_the_thread_end() {
        // Were the thread left blocked on a full channel, the scope would never return.
        let taken = std::thread::scope(|scope| {
            let batches = prefetch(scope, 1_000_000, || Ok(7));
            take_batch(&batches).expect("one batch")
        });
        assert_eq!(taken, 7);
    }
}
