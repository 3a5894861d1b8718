//! The paper's counterfactual evaluation of a detector (section 5.2). The Env is deterministic,
//! so each seed is rolled out without the detector and, when the detector fires, again with it:
//! up to its first firing the two rollouts are the same. A detection is a true positive when the
//! rollout without the detector fails, a false positive when it succeeds; a rollout in which it
//! never fires is a false negative when it fails, a true negative when it succeeds.

use serde::{Deserialize, Serialize};

use super::intervention::{ErrorSignal, InterventionConfig};
use super::rollout::{RolloutOutcome, RolloutSettings, for_each_seed, rollout, seed_sampling};
use super::supervised_rollout::{DetectorWatch, StepSignals};
use crate::model::{Cvae, Policy};

/// One seed's two rollouts.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct SeedOutcome {
    /// The episode's seed.
    pub seed: u64,
    /// Whether the rollout without the detector succeeded.
    pub success_without: bool,
    /// The first step at which the detector fired, if it did.
    pub first_detection: Option<u32>,
    /// Whether the rollout with the detector succeeded (the same as without when it never fired).
    pub success_with: bool,
}

/// True and false positives and negatives.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct DetectionCounts {
    /// Fired, and the rollout without the detector failed.
    pub true_positives: usize,
    /// Fired, and the rollout without the detector succeeded.
    pub false_positives: usize,
    /// Never fired, and the rollout succeeded.
    pub true_negatives: usize,
    /// Never fired, and the rollout failed.
    pub false_negatives: usize,
}

impl DetectionCounts {
    /// Counts over (fired, succeeded without the detector) pairs.
    pub fn tally(outcomes: impl IntoIterator<Item = (bool, bool)>) -> Self {
        let mut c = Self::default();
        for (fired, success) in outcomes {
            match (fired, success) {
                (true, false) => c.true_positives += 1,
                (true, true) => c.false_positives += 1,
                (false, true) => c.true_negatives += 1,
                (false, false) => c.false_negatives += 1,
            }
        }
        c
    }

    /// tp / (tp + fp); none when the detector never fired.
    pub fn precision(&self) -> Option<f64> {
        let fired = self.true_positives + self.false_positives;
        (fired > 0).then(|| self.true_positives as f64 / fired as f64)
    }

    /// tp / (tp + fn); none when no rollout failed.
    pub fn recall(&self) -> Option<f64> {
        let failed = self.true_positives + self.false_negatives;
        (failed > 0).then(|| self.true_positives as f64 / failed as f64)
    }
}

/// The first step at which `signal` exceeds `config`'s threshold in a rollout's recorded signals.
pub fn first_firing(signals: &[StepSignals], signal: ErrorSignal, config: &InterventionConfig) -> Option<u32> {
    signals.iter().find(|s| s.value(signal).is_some_and(|v| config.is_error(v))).map(|s| s.step)
}

/// The paper's Table 2 row for one task: success without and with detection, precision, recall.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct DetectionReport {
    /// The signal and its settings.
    pub intervention: InterventionConfig,
    /// Rollouts.
    pub seeds: usize,
    /// Success rate without the detector.
    pub success_without: f64,
    /// Success rate with it.
    pub success_with: f64,
    /// The counts.
    pub counts: DetectionCounts,
}

impl DetectionReport {
    /// The row for `outcomes`.
    pub fn new(intervention: InterventionConfig, outcomes: &[SeedOutcome]) -> Self {
        let n = outcomes.len().max(1) as f64;
        Self {
            intervention,
            seeds: outcomes.len(),
            success_without: outcomes.iter().filter(|o| o.success_without).count() as f64 / n,
            success_with: outcomes.iter().filter(|o| o.success_with).count() as f64 / n,
            counts: DetectionCounts::tally(outcomes.iter().map(|o| (o.first_detection.is_some(), o.success_without))),
        }
    }
}

/// The appendix's comparison: precision and recall of each signal at its threshold, from the
/// signals recorded in the rollouts without the detector (`(signals, success)` per seed).
pub fn compare_signals(
    rollouts: &[(&[StepSignals], bool)],
    settings: &[InterventionConfig],
) -> Vec<(InterventionConfig, DetectionCounts)> {
    settings
        .iter()
        .map(|config| {
            let counts = DetectionCounts::tally(
                rollouts
                    .iter()
                    .map(|(signals, success)| (first_firing(signals, config.signal, config).is_some(), *success)),
            );
            (*config, counts)
        })
        .collect()
}

/// A detector's evaluation over seeds: both rollouts of each, the Table 2 row, and the
/// appendix's comparison of signals.
#[derive(Clone, Debug)]
pub struct DetectionEvaluation {
    /// Per seed, in order: the rollout without the detector (its signals recorded) and, when
    /// the detector fired, the rollout with it.
    pub rollouts: Vec<(RolloutOutcome, Option<RolloutOutcome>)>,
    /// Per seed, the outcome the report counts.
    pub seeds: Vec<SeedOutcome>,
    /// The row for the intervening signal.
    pub report: DetectionReport,
    /// Precision and recall of every compared signal at its threshold.
    pub comparison: Vec<(InterventionConfig, DetectionCounts)>,
}

/// Rolls each seed out without the detector (recording every signal) and, where `intervention`'s
/// signal fires, again with the detector intervening; `compare` are the settings of the
/// appendix's comparison. Record folders, when recording, are `without-detector/` and
/// `with-detector/` under the settings' one.
#[allow(clippy::too_many_arguments)]
pub fn evaluate_detection(
    policy: &Policy,
    detector: &Cvae,
    settings: &RolloutSettings,
    intervention: InterventionConfig,
    compare: &[InterventionConfig],
    first_seed: u64,
    episodes: usize,
    sample_seed: u64,
    jobs: usize,
    progress: &(dyn Fn(&SeedOutcome) + Sync),
) -> anyhow::Result<DetectionEvaluation> {
    let in_folder =
        |name: &str| RolloutSettings { record: settings.record.as_ref().map(|d| d.join(name)), ..settings.clone() };
    let (without_settings, with_settings) = (in_folder("without-detector"), in_folder("with-detector"));
    let results = for_each_seed(policy, Some(detector), settings, first_seed, episodes, jobs, &|env, seed| {
        let sampling = seed_sampling(sample_seed, seed);
        let watch = DetectorWatch { detector, intervene: None };
        let without = rollout(policy, env, seed, sampling, &without_settings, Some(watch))?;
        let fired = first_firing(&without.signals, intervention.signal, &intervention);
        let with = match fired {
            Some(step) => {
                let watch = DetectorWatch { detector, intervene: Some(intervention) };
                let with = rollout(policy, env, seed, sampling, &with_settings, Some(watch))?;
                let first = with.interventions.first().map(|i| i.step);
                anyhow::ensure!(
                    first == Some(step),
                    "seed {seed}: the detector fired at step {step} without intervening but at {first:?} when \
                     intervening: the two rollouts diverged before it, so the counterfactual is not exact"
                );
                Some(with)
            }
            None => None,
        };
        let outcome = SeedOutcome {
            seed,
            success_without: without.success,
            first_detection: fired,
            success_with: with.as_ref().map_or(without.success, |w| w.success),
        };
        progress(&outcome);
        Ok(((without, with), outcome))
    })?;
    let (rollouts, seeds): (Vec<_>, Vec<_>) = results.into_iter().unzip();
    let report = DetectionReport::new(intervention, &seeds);
    let recorded: Vec<(&[StepSignals], bool)> =
        rollouts.iter().map(|(w, _)| (w.signals.as_slice(), w.success)).collect();
    let comparison = compare_signals(&recorded, compare);
    Ok(DetectionEvaluation { rollouts, seeds, report, comparison })
}
