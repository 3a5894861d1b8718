//! Training windows: every start step of every episode of a split, `T` steps long (robomimic's
//! convention: windows past an episode's end repeat its last step), drawn in a seeded order and
//! gathered into batches `[B, T, ...]`.

use rand::SeedableRng as _;
use rand::seq::SliceRandom as _;
use rand_chacha::ChaCha8Rng;

use super::cache::DatasetCache;
use super::step_order::{StepOrder, key_values};
use super::{DataError, DataResult};
use momart_sim::dataset::KeyValues;

/// Splits the cache's episodes into training and validation sets by episode (never by step, so
/// no validation window shares an episode with a training one): every `valid_every`-th episode of
/// a seeded shuffle is for validation. Returns (train, valid) episode indices, sorted.
pub fn split_by_episode(cache: &DatasetCache, valid_every: usize, seed: u64) -> (Vec<usize>, Vec<usize>) {
    let mut order: Vec<usize> = (0..cache.header().episodes.len()).collect();
    order.shuffle(&mut ChaCha8Rng::seed_from_u64(seed));
    let (mut train, mut valid) = (Vec::new(), Vec::new());
    for (i, e) in order.into_iter().enumerate() {
        if valid_every > 0 && i % valid_every == valid_every - 1 { valid.push(e) } else { train.push(e) }
    }
    train.sort_unstable();
    valid.sort_unstable();
    (train, valid)
}

/// A batch: per key, `[batch, seq_len, shape...]` values, row-major.
#[derive(Clone, Debug, PartialEq)]
pub struct Batch {
    /// Windows in the batch.
    pub batch: usize,
    /// Steps per window.
    pub seq_len: usize,
    /// `(key, shape of one step, values)`.
    pub keys: Vec<(String, Vec<usize>, KeyValues)>,
}

impl Batch {
    /// The values of `key`.
    pub fn get(&self, key: &str) -> Option<&KeyValues> {
        self.keys.iter().find(|(k, _, _)| k == key).map(|(_, _, v)| v)
    }
}

/// Draws windows of a split in a seeded order, epoch after epoch.
#[derive(Debug)]
pub struct SequenceSampler {
    order: StepOrder,
    seq_len: u64,
    keys: Vec<String>,
    scratch: Vec<u8>,
}

impl SequenceSampler {
    /// Windows of `seq_len` steps starting at every step of `episodes`, reading `keys`.
    pub fn new(cache: &DatasetCache, episodes: &[usize], keys: &[&str], seq_len: usize, seed: u64) -> DataResult<Self> {
        if seq_len == 0 {
            return Err(DataError::Usage("a sequence is at least 1 step long".into()));
        }
        for k in keys {
            cache.key(k)?;
        }
        Ok(Self {
            order: StepOrder::new(cache, episodes, seed)?,
            seq_len: seq_len as u64,
            keys: keys.iter().map(|k| (*k).to_owned()).collect(),
            scratch: Vec::new(),
        })
    }

    /// Starts the draw again from a fresh order seeded by `seed` ([`StepOrder::reseed`]).
    pub fn reseed(&mut self, seed: u64) {
        self.order.reseed(seed);
    }

    /// Windows per epoch.
    pub fn len(&self) -> usize {
        self.order.len()
    }

    /// Whether there are none (never: [`SequenceSampler::new`] refuses that).
    pub fn is_empty(&self) -> bool {
        self.order.is_empty()
    }

    /// The next `batch` windows (reshuffled at each epoch's end).
    pub fn next_batch(&mut self, cache: &DatasetCache, batch: usize) -> DataResult<Batch> {
        let picked = self.order.take(batch);
        let mut keys = Vec::with_capacity(self.keys.len());
        for name in &self.keys {
            let key = cache.key(name)?;
            self.scratch.clear();
            for &(episode, start) in &picked {
                cache.read_window(key, episode, start, self.seq_len, &mut self.scratch)?;
            }
            keys.push((name.clone(), key.shape.clone(), key_values(key.dtype, &self.scratch)));
        }
        Ok(Batch { batch, seq_len: self.seq_len as usize, keys })
    }
}
