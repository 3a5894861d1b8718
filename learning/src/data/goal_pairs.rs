//! The detector's training pairs: a step of an episode and its goal, the step `horizon` later
//! (past the episode's end, its last step, as windows are padded), drawn in a seeded order.

use super::DataResult;
use super::cache::DatasetCache;
use super::sequences::Batch;
use super::step_order::{StepOrder, key_values};

/// A batch of pairs: the states and their goals, each a one-step [`Batch`].
#[derive(Clone, Debug, PartialEq)]
pub struct GoalPairs {
    /// The steps.
    pub states: Batch,
    /// The steps `horizon` after them.
    pub goals: Batch,
}

/// Draws (step, goal) pairs of a split.
#[derive(Debug)]
pub struct GoalPairSampler {
    order: StepOrder,
    horizon: u64,
    keys: Vec<String>,
}

impl GoalPairSampler {
    /// Pairs at every step of `episodes`, `horizon` steps apart, reading `keys`.
    pub fn new(cache: &DatasetCache, episodes: &[usize], keys: &[&str], horizon: usize, seed: u64) -> DataResult<Self> {
        for k in keys {
            cache.key(k)?;
        }
        Ok(Self {
            order: StepOrder::new(cache, episodes, seed)?,
            horizon: horizon as u64,
            keys: keys.iter().map(|k| (*k).to_owned()).collect(),
        })
    }

    /// Starts the draw again from a fresh order seeded by `seed` ([`StepOrder::reseed`]).
    pub fn reseed(&mut self, seed: u64) {
        self.order.reseed(seed);
    }

    /// Pairs per epoch.
    pub fn len(&self) -> usize {
        self.order.len()
    }

    /// Whether there are none (never: [`GoalPairSampler::new`] refuses that).
    pub fn is_empty(&self) -> bool {
        self.order.is_empty()
    }

    /// The next `batch` pairs (reshuffled at each epoch's end).
    pub fn next_batch(&mut self, cache: &DatasetCache, batch: usize) -> DataResult<GoalPairs> {
        let picked = self.order.take(batch);
        let read = |offset: u64| -> DataResult<Batch> {
            let mut keys = Vec::with_capacity(self.keys.len());
            let mut bytes = Vec::new();
            for name in &self.keys {
                let key = cache.key(name)?;
                bytes.clear();
                for &(episode, step) in &picked {
                    let last = cache.header().episodes[episode].steps - 1;
                    cache.read_window(key, episode, (step + offset).min(last), 1, &mut bytes)?;
                }
                keys.push((name.clone(), key.shape.clone(), key_values(key.dtype, &bytes)));
            }
            Ok(Batch { batch, seq_len: 1, keys })
        };
        Ok(GoalPairs { states: read(0)?, goals: read(self.horizon)? })
    }
}
