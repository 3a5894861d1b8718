//! The seeded order in which training draws the steps of a split, shared by the policies'
//! windows and the detector's pairs: every step of every episode once per epoch, reshuffled at
//! each epoch's end; reseeding starts a fresh order whatever was drawn before.

use rand::SeedableRng as _;
use rand::seq::SliceRandom as _;
use rand_chacha::ChaCha8Rng;

use super::cache::DatasetCache;
use super::{DataError, DataResult};
use momart_sim::dataset::{KeyType, KeyValues};

/// (episode, step) pairs in a seeded order.
#[derive(Debug)]
pub struct StepOrder {
    steps: Vec<(usize, u64)>,
    rng: ChaCha8Rng,
    next: usize,
}

impl StepOrder {
    /// Every step of `episodes` of `cache`, shuffled by `seed`.
    pub fn new(cache: &DatasetCache, episodes: &[usize], seed: u64) -> DataResult<Self> {
        let mut steps = Vec::new();
        for &e in episodes {
            let n = cache
                .header()
                .episodes
                .get(e)
                .ok_or_else(|| DataError::Usage(format!("no episode {e} in the cache")))?
                .steps;
            steps.extend((0..n).map(|s| (e, s)));
        }
        if steps.is_empty() {
            return Err(DataError::Usage("the split has no steps".into()));
        }
        let mut order = Self { steps, rng: ChaCha8Rng::seed_from_u64(seed), next: 0 };
        order.steps.shuffle(&mut order.rng);
        Ok(order)
    }

    /// Starts again from a fresh order seeded by `seed`: a training epoch seeded from (run
    /// seed, epoch) is the same epoch in a resumed run.
    pub fn reseed(&mut self, seed: u64) {
        self.steps.sort_unstable();
        self.rng = ChaCha8Rng::seed_from_u64(seed);
        self.steps.shuffle(&mut self.rng);
        self.next = 0;
    }

    /// Steps per epoch.
    pub fn len(&self) -> usize {
        self.steps.len()
    }

    /// Whether there are none (never: [`StepOrder::new`] refuses that).
    pub fn is_empty(&self) -> bool {
        self.steps.is_empty()
    }

    /// The next `n` steps.
    pub fn take(&mut self, n: usize) -> Vec<(usize, u64)> {
        let mut picked = Vec::with_capacity(n);
        for _ in 0..n {
            if self.next == self.steps.len() {
                self.steps.shuffle(&mut self.rng);
                self.next = 0;
            }
            picked.push(self.steps[self.next]);
            self.next += 1;
        }
        picked
    }
}

/// Raw cache bytes of a key as values.
pub fn key_values(dtype: KeyType, bytes: &[u8]) -> KeyValues {
    match dtype {
        KeyType::U8 => KeyValues::U8(bytes.to_vec()),
        KeyType::F32 => {
            KeyValues::F32(bytes.chunks_exact(4).map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]])).collect())
        }
    }
}
