//! The detector's training loop: (state, goal) pairs from the cache, the cVAE, Adam, validation
//! (including the distribution of the reconstruction error on held-out expert pairs, which says
//! where a threshold starts to fire), checkpoints, the metrics log and the plot. Deterministic
//! and resumable as the policies' loop is.

use std::path::{Path, PathBuf};
use std::time::Instant;

use candle_core::{DType, Device, Tensor};
use rand::SeedableRng as _;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution as _, StandardNormal};
use serde::{Deserialize, Serialize};

use super::adam::Adam;
use super::checkpoint::{
    DetectorCheckpointInfo, best_dir, checkpoint_dir, epoch_dir, load_detector, read_detector_info, save_checkpoint,
};
use super::detector_config::DetectorTrainConfig;
use super::on_rayon_worker::on_rayon_worker;
use super::plots::write_detector_plots;
use super::run_folder::{EpochRecord, RunStart, begin_epochs, epoch_bar, epoch_seed, start_run};
use super::trainer::{TrainProgress, prepare_cache};
use crate::data::{DatasetCache, GoalPairSampler, GoalPairs, split_by_episode};
use crate::model::{Cvae, DetectorConfig, DetectorStateConfig, Parameters, StateImage, detector_states};

/// One line of a detector run's `metrics.jsonl`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct DetectorEpochMetrics {
    /// 1-based.
    pub epoch: usize,
    /// Mean training loss.
    pub train_loss: f64,
    /// Its reconstruction part.
    pub train_reconstruction: f64,
    /// Its KL estimate (before weighting).
    pub train_kl: f64,
    /// Mean validation reconstruction error (the posterior's mean decoded, as at rollout).
    pub valid_reconstruction: Option<f64>,
    /// Median validation reconstruction error.
    pub valid_error_p50: Option<f64>,
    /// 99th percentile of the validation reconstruction error.
    pub valid_error_p99: Option<f64>,
    /// Mean validation error with each pair's latent encoded from another pair's goal: as low
    /// as `valid_reconstruction` when the latent carries nothing (see [`collapse_warning`]).
    /// Absent in runs logged before it was.
    #[serde(default)]
    pub valid_error_other_latent: Option<f64>,
    /// Training pairs per second.
    pub pairs_per_s: f64,
    /// Seconds since the run (or its resumption) started.
    pub elapsed_s: f64,
}

impl EpochRecord for DetectorEpochMetrics {
    fn epoch(&self) -> usize {
        self.epoch
    }
}

/// What a finished detector run reports.
#[derive(Clone, Debug, PartialEq)]
pub struct DetectorSummary {
    /// Every epoch.
    pub metrics: Vec<DetectorEpochMetrics>,
    /// The best checkpoint (lowest validation, or training, reconstruction error).
    pub best: Option<PathBuf>,
    /// Weights in the detector.
    pub parameters: usize,
}

/// The detector's shape for `config` over `cache`'s image keys.
pub fn detector_config(config: &DetectorTrainConfig, cache: &DatasetCache) -> anyhow::Result<DetectorConfig> {
    let mut images = Vec::new();
    for name in &config.data.images {
        let key = cache.key(name)?;
        let &[height, width, channels] = key.shape.as_slice() else {
            anyhow::bail!("key `{name}` (shape {:?}) is not a camera image", key.shape)
        };
        images.push(StateImage { name: name.clone(), height, width, channels });
    }
    let state = DetectorStateConfig { images, downsample: config.data.downsample };
    state.check().map_err(anyhow::Error::msg)?;
    Ok(DetectorConfig { state, horizon: config.data.horizon, network: config.model.clone() })
}

/// The state and goal tensors `[batch, dim]` of a batch of pairs.
pub fn pair_tensors(config: &DetectorConfig, pairs: &GoalPairs, device: &Device) -> anyhow::Result<(Tensor, Tensor)> {
    let n = pairs.states.batch;
    let states = detector_states(&config.state, n, |k| pairs.states.get(k), device)?;
    let goals = detector_states(&config.state, n, |k| pairs.goals.get(k), device)?;
    Ok((states, goals))
}

fn standard_normal(rng: &mut ChaCha8Rng, shape: (usize, usize), device: &Device) -> candle_core::Result<Tensor> {
    let values: Vec<f32> = (0..shape.0 * shape.1).map(|_| StandardNormal.sample(rng)).collect();
    Tensor::from_vec(values, shape, device)
}

/// The `q`-quantile (0..=1) of `values` (sorted here), by the nearest rank.
pub fn quantile(values: &mut [f64], q: f64) -> Option<f64> {
    if values.is_empty() {
        return None;
    }
    values.sort_by(f64::total_cmp);
    let rank = ((q * values.len() as f64).ceil() as usize).clamp(1, values.len());
    Some(values[rank - 1])
}

/// Trains a detector as `config` says; `resume` continues from the run's last checkpoint.
pub fn train_detector(
    config: &DetectorTrainConfig,
    resume: bool,
    progress: TrainProgress<'_, DetectorEpochMetrics>,
) -> anyhow::Result<DetectorSummary> {
    let TrainProgress { bar: show_bar, on_epoch, on_note } = progress;
    config.check()?;
    let out = &config.out;
    let saved = start_run(out, resume)?;
    let device = Device::Cpu;
    let cache = prepare_cache(&config.dataset, &config.data.images, &mut |m| on_note(m))?;
    let detector_config = detector_config(config, &cache)?;
    // On a resume the run's own checkpoints are read, not `init` (as for the policies).
    let resuming = resume && !saved.is_empty();
    let init = match config.init.as_ref().filter(|_| !resuming) {
        Some(path) => {
            let dir = checkpoint_dir(path);
            let info = read_detector_info(&dir)?;
            anyhow::ensure!(
                info.detector == detector_config,
                "{} is another detector than this config's (images or sizes differ): it cannot start this run",
                dir.display()
            );
            Some(dir)
        }
        None => None,
    };
    let params = Parameters::seeded(config.seed, DType::F32, &device);
    let detector = Cvae::new(&detector_config, params.var_builder())?;
    detector.start_posterior_narrow(&params)?;
    let mut adam = Adam::new(params.vars(), config.optim.lr)?;
    let config_toml = config.to_toml()?;

    let same_run = |dir: &Path| -> anyhow::Result<()> {
        let info = read_detector_info(dir)?;
        anyhow::ensure!(
            info.detector == detector_config,
            "{} was trained with another detector or data; resume with the config it was started with",
            dir.display()
        );
        let mut started = DetectorTrainConfig::parse(&info.train_config)?;
        started.optim.epochs = config.optim.epochs;
        // Paths not compared, as for the policies (`trainer.rs`).
        started.dataset.clone_from(&config.dataset);
        started.out.clone_from(&config.out);
        started.init.clone_from(&config.init);
        anyhow::ensure!(
            &started == config,
            "{} was trained with other settings (only optim.epochs may change on resume): it was\n{}",
            dir.display(),
            info.train_config
        );
        Ok(())
    };
    let epoch_of = |d: &Path| read_detector_info(d).ok().map(|i| i.epoch);
    let RunStart { first_epoch: start_epoch, mut metrics, mut log } = begin_epochs(
        out,
        &saved,
        resume,
        init.as_deref(),
        &params,
        &mut adam,
        &config_toml,
        same_run,
        epoch_of,
        &mut |m| on_note(m),
    )?;

    let (train_episodes, valid_episodes) = split_by_episode(&cache, config.data.valid_every, config.seed);
    let keys: Vec<&str> = config.data.images.iter().map(String::as_str).collect();
    let horizon = config.data.horizon;
    let mut train_pairs = GoalPairSampler::new(&cache, &train_episodes, &keys, horizon, config.seed)?;
    let mut valid_pairs = if valid_episodes.is_empty() {
        None
    } else {
        Some(GoalPairSampler::new(&cache, &valid_episodes, &keys, horizon, config.seed)?)
    };
    let mut best_error = metrics.iter().map(reconstruction_score).fold(f64::INFINITY, f64::min);
    let run_start = Instant::now();
    let (batch, latent) = (config.data.batch, detector_config.network.latent_dim);
    for epoch in start_epoch..=config.optim.epochs {
        train_pairs.reseed(epoch_seed(config.seed, epoch, 1));
        let mut noise_rng = ChaCha8Rng::seed_from_u64(epoch_seed(config.seed, epoch, 5));
        let bar = epoch_bar(show_bar, config.optim.steps_per_epoch, epoch, config.optim.epochs)?;
        let epoch_start = Instant::now();
        let (mut loss_sum, mut reconstruction_sum, mut kl_sum) = (0.0, 0.0, 0.0);
        // The steps on a worker of rayon's pool (`on_rayon_worker`'s why).
        on_rayon_worker(|| -> anyhow::Result<()> {
            for step in 0..config.optim.steps_per_epoch {
                let pairs = train_pairs.next_batch(&cache, batch)?;
                let (states, goals) = pair_tensors(&detector_config, &pairs, &device)?;
                let noise = standard_normal(&mut noise_rng, (batch, latent), &device)?;
                let loss = detector.loss(&states, &goals, &noise)?;
                adam.step(&loss.total.backward()?)?;
                let value = f64::from(loss.total.to_scalar::<f32>()?);
                anyhow::ensure!(
                    value.is_finite(),
                    "the loss is {value} at epoch {epoch}, step {step}: training diverged"
                );
                loss_sum += value;
                reconstruction_sum += f64::from(loss.reconstruction.to_scalar::<f32>()?);
                kl_sum += f64::from(loss.kl.to_scalar::<f32>()?);
                bar.inc(1);
                let done = (step + 1) as f64;
                bar.set_message(format!(
                    "reconstruction {:.4}, {:.0} pairs/s",
                    reconstruction_sum / done,
                    done * batch as f64 / epoch_start.elapsed().as_secs_f64()
                ));
            }
            Ok(())
        })?;
        bar.finish_and_clear();
        let train_s = epoch_start.elapsed().as_secs_f64();
        let steps = config.optim.steps_per_epoch as f64;
        let mut m = DetectorEpochMetrics {
            epoch,
            train_loss: loss_sum / steps,
            train_reconstruction: reconstruction_sum / steps,
            train_kl: kl_sum / steps,
            valid_reconstruction: None,
            valid_error_p50: None,
            valid_error_p99: None,
            valid_error_other_latent: None,
            pairs_per_s: steps * batch as f64 / train_s,
            elapsed_s: 0.0,
        };
        if let Some(sampler) = &mut valid_pairs {
            // The same validation pairs every epoch, so that epochs compare.
            sampler.reseed(epoch_seed(config.seed, 0, 3));
            let (mut errors, mut other_latent) = (Vec::new(), Vec::new());
            for _ in 0..config.data.valid_batches.max(1) {
                let pairs = sampler.next_batch(&cache, batch)?;
                let (states, goals) = pair_tensors(&detector_config, &pairs, &device)?;
                let signals = detector.signals(&states, &goals)?;
                errors.extend(signals.reconstruction.to_vec1::<f32>()?.into_iter().map(f64::from));
                if batch > 1 {
                    // The sampler's pairs are shuffled, so the next one's goal is another moment's.
                    let others = Tensor::cat(&[goals.narrow(0, 1, batch - 1)?, goals.narrow(0, 0, 1)?], 0)?;
                    let given = detector.reconstruction_given(&states, &goals, &others)?;
                    other_latent.extend(given.to_vec1::<f32>()?.into_iter().map(f64::from));
                }
            }
            m.valid_reconstruction = Some(mean(&errors));
            m.valid_error_other_latent = (!other_latent.is_empty()).then(|| mean(&other_latent));
            m.valid_error_p50 = quantile(&mut errors, 0.5);
            m.valid_error_p99 = quantile(&mut errors, 0.99);
        }
        m.elapsed_s = run_start.elapsed().as_secs_f64();
        log.append(&m)?;
        if let Some(warning) = collapse_warning(epoch, m.valid_reconstruction, m.valid_error_other_latent) {
            on_note(&warning);
        }
        let info = DetectorCheckpointInfo {
            epoch,
            task: cache.header().task.clone(),
            detector: detector_config.clone(),
            train_config: config_toml.clone(),
            valid_reconstruction: m.valid_reconstruction,
            valid_error_p99: m.valid_error_p99,
            valid_error_other_latent: m.valid_error_other_latent,
        };
        if epoch.is_multiple_of(config.checkpoints.every) || epoch == config.optim.epochs {
            save_checkpoint(&epoch_dir(out, epoch), &info, &params, None, &adam)?;
        }
        let error = reconstruction_score(&m);
        if error < best_error {
            best_error = error;
            save_checkpoint(&best_dir(out), &info, &params, None, &adam)?;
        }
        metrics.push(m.clone());
        write_detector_plots(out, &metrics)?;
        on_epoch(&m);
    }
    let best = best_dir(out);
    Ok(DetectorSummary { metrics, best: best.exists().then_some(best), parameters: params.count() })
}

fn mean(values: &[f64]) -> f64 {
    values.iter().sum::<f64>() / values.len() as f64
}

/// Below this fraction of the error it saves, the latent counts as carrying nothing of the goal:
/// measured 27% and 32% for two working cpu-preset detectors, 26% for the integration test's
/// small one, 0% for a cpu-preset detector whose posterior had collapsed (docs/error-detection.md).
const COLLAPSED_LATENT_GAIN: f64 = 0.05;

/// A warning when an epoch's validation errors, with each pair's own latent (`own`) and with
/// another pair's (`other`), say the posterior has collapsed onto the prior: the goal decoded
/// from its own latent is no closer, so the decoder ignores `z` and the detector's error is that
/// of predicting the future from the present, which the motion alone drives up. `None` when
/// either was not measured (no validation split, a checkpoint saved before the measure).
pub fn collapse_warning(epoch: usize, own: Option<f64>, other: Option<f64>) -> Option<String> {
    let (own, other) = (own?, other?);
    let gain = 1.0 - own / other;
    (gain < COLLAPSED_LATENT_GAIN).then(|| {
        format!(
            "warning: epoch {epoch}: the detector's latent carries almost nothing of the goal (validation \
             error {own:.5} with each pair's own latent, {other:.5} with another pair's): its posterior has \
             collapsed onto the prior, and its error measures motion rather than implausibility. Train with \
             another seed, or use a checkpoint of an earlier epoch (docs/error-detection.md)."
        )
    })
}

/// What the best checkpoint minimises: the validation reconstruction error, else the training one.
fn reconstruction_score(m: &DetectorEpochMetrics) -> f64 {
    m.valid_reconstruction.unwrap_or(m.train_reconstruction)
}

/// Loads the detector of a checkpoint folder or of a detector run's best checkpoint.
pub fn open_detector(path: &Path) -> anyhow::Result<(Cvae, DetectorCheckpointInfo)> {
    load_detector(&checkpoint_dir(path))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_latent_no_better_than_another_pairs_is_reported_as_collapsed() {
        // Session 25's two detectors: collapsed (0.0231 both) and working (0.0156 against 0.0211).
        let warning = collapse_warning(8, Some(0.0231), Some(0.0231)).expect("a collapsed posterior");
        assert!(warning.contains("epoch 8") && warning.contains("collapsed onto the prior"), "{warning}");
        assert!(warning.contains("0.02310 with each pair's own latent"), "{warning}");
        assert_eq!(collapse_warning(8, Some(0.0156), Some(0.0211)), None);
        // Runs without validation, or checkpoints saved before the measure, say nothing.
        assert_eq!(collapse_warning(8, Some(0.0231), None), None);
        assert_eq!(collapse_warning(8, None, None), None);
    }

    #[test]
    fn metrics_logged_before_the_other_latent_error_still_read() {
        let old = r#"{"epoch":1,"train_loss":0.02,"train_reconstruction":0.02,"train_kl":50.0,"valid_reconstruction":0.015,"valid_error_p50":0.01,"valid_error_p99":0.03,"pairs_per_s":300.0,"elapsed_s":70.0}"#;
        let m: DetectorEpochMetrics = serde_json::from_str(old).expect("an old line");
        assert_eq!(m.valid_error_other_latent, None);
        assert_eq!(m.valid_reconstruction, Some(0.015));
    }
}
