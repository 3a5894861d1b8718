//! The detector run over recorded episodes (experts', teleoperators', recorded rollouts): at
//! every step t > H the state of t scored as a future of the state of t - H, exactly as a
//! rollout scores it, so that a threshold can be chosen from data before any rollout.

use candle_core::Device;
use serde::{Deserialize, Serialize};

use super::counterfactual::DetectionCounts;
use super::intervention::ErrorSignal;
use super::supervised_rollout::StepSignals;
use crate::data::{Batch, DatasetCache};
use crate::model::{Cvae, detector_states};

/// One episode's detector signals (the policy's are absent: no policy acted).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct EpisodeScore {
    /// The episode's file.
    pub file: String,
    /// Whether it succeeded.
    pub success: bool,
    /// The signals of every step t > H.
    pub signals: Vec<StepSignals>,
}

impl EpisodeScore {
    /// `(t, value)` of `signal` at every scored step.
    pub fn values(&self, signal: ErrorSignal) -> Vec<(u32, f64)> {
        self.signals.iter().filter_map(|s| Some((s.step, s.value(signal)?))).collect()
    }

    /// The mean of `signal`.
    pub fn mean(&self, signal: ErrorSignal) -> f64 {
        let v = self.values(signal);
        v.iter().map(|e| e.1).sum::<f64>() / v.len().max(1) as f64
    }

    /// The largest value of `signal`.
    pub fn max(&self, signal: ErrorSignal) -> f64 {
        self.values(signal).iter().map(|e| e.1).fold(f64::NEG_INFINITY, f64::max)
    }

    /// The first step at which `signal` is above `threshold`.
    pub fn first_above(&self, signal: ErrorSignal, threshold: f64) -> Option<u32> {
        self.values(signal).into_iter().find(|e| e.1.is_nan() || e.1 > threshold).map(|e| e.0)
    }
}

/// The paper's counts for `signal` at `threshold` over recorded rollouts of a policy: a rollout
/// recorded without the detector is the counterfactual's run without it, and the same as the run
/// with it up to the first firing, so these are the counts `eval --detector` reports for those
/// seeds (a detection is true when the episode failed).
pub fn detection_counts(scores: &[EpisodeScore], signal: ErrorSignal, threshold: f64) -> DetectionCounts {
    DetectionCounts::tally(scores.iter().map(|s| (s.first_above(signal, threshold).is_some(), s.success)))
}

/// How well a rollout's largest `signal` tells its failure, threshold-free: the area under the
/// ROC curve of that largest value as a predictor of failure, the probability that a failed
/// rollout's is above a successful one's (ties count half; 0.5 is chance). `None` unless both
/// outcomes occur and the signal was recorded. It says whether any psi can give both precision
/// and recall.
pub fn failure_auroc(scores: &[EpisodeScore], signal: ErrorSignal) -> Option<f64> {
    if scores.iter().all(|s| s.values(signal).is_empty()) {
        return None;
    }
    let largest =
        |success: bool| -> Vec<f64> { scores.iter().filter(|s| s.success == success).map(|s| s.max(signal)).collect() };
    let (failed, succeeded) = (largest(false), largest(true));
    if failed.is_empty() || succeeded.is_empty() {
        return None;
    }
    let wins: f64 = failed
        .iter()
        .flat_map(|f| {
            succeeded.iter().map(move |s| {
                if f > s {
                    1.0
                } else if f == s {
                    0.5
                } else {
                    0.0
                }
            })
        })
        .sum();
    Some(wins / (failed.len() * succeeded.len()) as f64)
}

/// Scores every episode of `cache` (which holds the detector's image keys), `batch` pairs at a
/// time.
pub fn score_episodes(detector: &Cvae, cache: &DatasetCache, batch: usize) -> anyhow::Result<Vec<EpisodeScore>> {
    let config = detector.config();
    let horizon = config.horizon as u64;
    let keys: Vec<_> = config.state.images.iter().map(|i| cache.key(&i.name).cloned()).collect::<Result<_, _>>()?;
    let mut scores = Vec::new();
    for (e, episode) in cache.header().episodes.iter().enumerate() {
        let mut signals = Vec::new();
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
            let s = detector.signals(&states, &goals)?;
            let column = |t: &candle_core::Tensor| -> candle_core::Result<Vec<f64>> {
                Ok(t.to_vec1::<f32>()?.into_iter().map(f64::from).collect())
            };
            let (r, kl, mean, max) =
                (column(&s.reconstruction)?, column(&s.kl)?, column(&s.variance_mean)?, column(&s.variance_max)?);
            for (i, &t) in chunk.iter().enumerate() {
                signals.push(StepSignals {
                    step: t as u32,
                    reconstruction: r[i],
                    kl: kl[i],
                    variance_mean: mean[i],
                    variance_max: max[i],
                    policy_nll: None,
                });
            }
        }
        scores.push(EpisodeScore { file: episode.file.clone(), success: episode.success, signals });
    }
    Ok(scores)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn episode(success: bool, errors: &[f64]) -> EpisodeScore {
        let signals = errors
            .iter()
            .enumerate()
            .map(|(t, &e)| StepSignals {
                step: t as u32 + 11,
                reconstruction: e,
                kl: 0.0,
                variance_mean: 0.0,
                variance_max: 0.0,
                policy_nll: None,
            })
            .collect();
        EpisodeScore { file: format!("{success}-{errors:?}"), success, signals }
    }

    #[test]
    fn auroc_is_the_share_of_failure_success_pairs_ordered_by_the_largest_error() {
        let r = ErrorSignal::Reconstruction;
        // Failures peak at 0.09 and 0.05, successes at 0.04 and 0.06: of the four pairs the
        // failure is above in three (0.09 > both, 0.05 > 0.04).
        let scores = [
            episode(false, &[0.01, 0.09]),
            episode(false, &[0.05]),
            episode(true, &[0.04]),
            episode(true, &[0.06, 0.0]),
        ];
        assert_eq!(failure_auroc(&scores, r), Some(0.75));
        // Separated, reversed and tied.
        assert_eq!(failure_auroc(&[episode(false, &[0.2]), episode(true, &[0.1])], r), Some(1.0));
        assert_eq!(failure_auroc(&[episode(false, &[0.1]), episode(true, &[0.2])], r), Some(0.0));
        assert_eq!(failure_auroc(&[episode(false, &[0.1]), episode(true, &[0.1])], r), Some(0.5));
        // One outcome only, or a signal not recorded: nothing to tell apart.
        assert_eq!(failure_auroc(&[episode(true, &[0.1]), episode(true, &[0.2])], r), None);
        assert_eq!(failure_auroc(&scores, ErrorSignal::PolicyNll), None);
    }
}
