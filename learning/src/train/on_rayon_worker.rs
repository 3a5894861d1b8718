//! The training steps run on one of rayon's worker threads.
//!
//! Why: a step starts hundreds of parallel loops (every convolution, the LSTM, the spatial
//! softmax, Adam, candle's products). Started from a thread outside rayon's pool, each loop is
//! injected into the pool: a sleeping worker is woken, and the caller sleeps until the loop ends
//! and is woken in turn. Started on a worker, the caller runs a share of the loop itself and
//! only the other workers are woken. The cpu preset's `bench-train` switched threads about
//! 25 000 times in 20 steps from outside the pool and about 5 000 times from within it, and its
//! steps were about a tenth faster (docs/learning.md, "Speed, measured", session 33).

/// Runs `f` on a worker of rayon's global pool (the calling thread waits for it), so that the
/// parallel loops it starts begin inside the pool. A thread `f` spawns is outside the pool
/// again: rollouts and the batch loader run as before.
pub fn on_rayon_worker<R: Send>(f: impl FnOnce() -> R + Send) -> R {
    // `rayon::scope` from outside the pool runs its closure on a worker of the global pool
    // (as `ThreadPool::scope` is `install` + `scope`); nothing is spawned into the scope.
    rayon::scope(|_| f())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_closure_runs_on_a_worker_of_the_global_pool_and_returns_its_value() {
        assert_eq!(rayon::current_thread_index(), None, "the test starts outside the pool");
        let (index, value) = on_rayon_worker(|| (rayon::current_thread_index(), 41 + 1));
        assert!(index.is_some_and(|i| i < rayon::current_num_threads()), "ran on {index:?}");
        assert_eq!(value, 42);
    }
}
