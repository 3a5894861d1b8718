//! The detector run over recorded episodes (experts', teleoperators', recorded rollouts): at
//! every step t > H the state of t scored as a future of the state of t - H, exactly as a
//! rollout scores it, so that a threshold can be chosen from data before any rollout.

use candle_core::Device;
use serde::{Deserialize, Serialize};

use crate::data::{Batch, DatasetCache};
use crate::model::{Cvae, detector_states};

/// One episode's reconstruction errors.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct EpisodeScore {
    /// The episode's file.
    pub file: String,
    /// Whether it succeeded.
    pub success: bool,
    /// `(t, error)` for every t > H.
    pub errors: Vec<(u32, f64)>,
}

impl EpisodeScore {
    /// The mean error.
    pub fn mean(&self) -> f64 {
        self.errors.iter().map(|e| e.1).sum::<f64>() / self.errors.len().max(1) as f64
    }

    /// The largest error.
    pub fn max(&self) -> f64 {
        self.errors.iter().map(|e| e.1).fold(0.0, f64::max)
    }

    /// The first step whose error is above `threshold`.
    pub fn first_above(&self, threshold: f64) -> Option<u32> {
        self.errors.iter().find(|e| e.1.is_nan() || e.1 > threshold).map(|e| e.0)
    }
}

/// Scores every episode of `cache` (which holds the detector's image keys), `batch` pairs at a
/// time.
pub fn score_episodes(detector: &Cvae, cache: &DatasetCache, batch: usize) -> anyhow::Result<Vec<EpisodeScore>> {
    let config = detector.config();
    let horizon = config.horizon as u64;
    let keys: Vec<_> = config.state.images.iter().map(|i| cache.key(&i.name).cloned()).collect::<Result<_, _>>()?;
    let mut scores = Vec::new();
    for (e, episode) in cache.header().episodes.iter().enumerate() {
        let mut errors = Vec::new();
        let steps: Vec<u64> = (horizon + 1..episode.steps).collect();
        for chunk in steps.chunks(batch.max(1)) {
            let read = |offset: u64| -> anyhow::Result<Batch> {
                let mut values = Vec::new();
                for key in &keys {
                    let mut bytes = Vec::new();
                    for &t in chunk {
                        cache.read_window(key, e, t - offset, 1, &mut bytes)?;
                    }
                    values.push((key.name.clone(), key.shape.clone(), crate::data::key_values(key.dtype, &bytes)));
                }
                Ok(Batch { batch: chunk.len(), seq_len: 1, keys: values })
            };
            let (past, now) = (read(horizon)?, read(0)?);
            let n = chunk.len();
            let states = detector_states(&config.state, n, |k| past.get(k), &Device::Cpu)?;
            let goals = detector_states(&config.state, n, |k| now.get(k), &Device::Cpu)?;
            let reconstruction = detector.signals(&states, &goals)?.reconstruction.to_vec1::<f32>()?;
            errors.extend(chunk.iter().zip(reconstruction).map(|(&t, r)| (t as u32, f64::from(r))));
        }
        scores.push(EpisodeScore { file: episode.file.clone(), success: episode.success, errors });
    }
    Ok(scores)
}
