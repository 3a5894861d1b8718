//! The training loop: the cache, the policy, Adam, epochs of windows, validation, rollouts,
//! checkpoints, the metrics log and the plots.
//!
//! Determinism: the weights come from the run's seed; epoch `e`'s windows and crops from (seed,
//! e). So a run resumed from the checkpoint of epoch `e` continues exactly as if it had not
//! stopped.

use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::Context as _;
use candle_core::{DType, Device, Tensor};
use rand::SeedableRng as _;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use super::adam::Adam;
use super::batch_prefetch::{prefetch, take_batch};
use super::checkpoint::{CheckpointInfo, TRAINED_WEIGHTS, best_dir, epoch_dir, load_policy, save_checkpoint};
use super::on_rayon_worker::on_rayon_worker;
use super::plots::write_plots;
use super::run_folder::{EpochRecord, RunStart, begin_epochs, epoch_bar, epoch_seed, start_run};
use super::train_config::TrainConfig;
use super::weight_average::WeightAverage;
use crate::data::{Batch, CacheSelection, DatasetCache, LABEL_KEYS, SequenceSampler, build_cache, split_by_episode};
use crate::eval::{RolloutSettings, default_jobs, evaluate, rollout_dir};
use crate::model::{
    Crop, GmmConfig, InputKind, ObservationEncoderConfig, ObservationInput, Parameters, Policy, PolicyConfig,
    observation_tensors,
};
use momart_sim::dataset::KeyType;

/// One line of `metrics.jsonl`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct EpochMetrics {
    /// 1-based.
    pub epoch: usize,
    /// Mean training loss (negative log-likelihood) over the epoch.
    pub train_loss: f64,
    /// Mean validation loss, when there is a validation split.
    pub valid_loss: Option<f64>,
    /// Training samples (steps of windows) per second of the epoch's training time.
    pub samples_per_s: f64,
    /// Seconds the training waited for its batches (prepared one step ahead, on a thread of
    /// their own).
    pub load_s: f64,
    /// Seconds spent in forward, backward and the update.
    pub step_s: f64,
    /// Seconds since the run (or its resumption) started.
    pub elapsed_s: f64,
    /// This epoch's evaluation: success rate, when one ran.
    pub success_rate: Option<f64>,
    /// Its mean rollout length.
    pub mean_steps: Option<f64>,
    /// Its mean policy time per step, milliseconds.
    pub policy_ms: Option<f64>,
}

impl EpochRecord for EpochMetrics {
    fn epoch(&self) -> usize {
        self.epoch
    }
}

/// What a finished run reports.
#[derive(Clone, Debug, PartialEq)]
pub struct TrainSummary {
    /// Every epoch, this run's and (when resumed) the earlier ones.
    pub metrics: Vec<EpochMetrics>,
    /// The best checkpoint.
    pub best: Option<PathBuf>,
    /// Weights in the policy.
    pub parameters: usize,
}

impl TrainSummary {
    /// The paper's statistic: the mean success rate of the three best evaluations.
    pub fn best_three_success(&self) -> Option<f64> {
        best_three_mean(self.metrics.iter().filter_map(|m| m.success_rate))
    }
}

/// The mean of the three largest values (of fewer if there are fewer); none for none.
pub fn best_three_mean(values: impl Iterator<Item = f64>) -> Option<f64> {
    let mut v: Vec<f64> = values.collect();
    v.sort_by(|a, b| b.total_cmp(a));
    v.truncate(3);
    (!v.is_empty()).then(|| v.iter().sum::<f64>() / v.len() as f64)
}

/// The cache of `dataset`: `dataset/train.cache`, built (again) when missing, stale or lacking
/// one of `keys`.
pub fn prepare_cache(dataset: &Path, keys: &[String], progress: &mut dyn FnMut(&str)) -> anyhow::Result<DatasetCache> {
    let path = dataset.join("train.cache");
    let mut keys: Vec<String> = keys.to_vec();
    if path.exists() {
        match DatasetCache::open(&path) {
            Ok(cache) => {
                let has = |k: &String| cache.header().keys.iter().any(|c| &c.name == k);
                if cache.is_current() && keys.iter().all(has) {
                    return Ok(cache);
                }
                // Keep what the old cache held, so that configs over the same data do not
                // rebuild in turn.
                keys.extend(
                    cache.header().keys.iter().map(|k| k.name.clone()).filter(|k| !LABEL_KEYS.contains(&k.as_str())),
                );
                keys.sort();
                keys.dedup();
            }
            Err(e) => progress(&format!("rebuilding the cache: {e}")),
        }
    }
    build_cache(dataset, &path, &CacheSelection { all: false, keys: Some(keys) }, progress)?;
    Ok(DatasetCache::open(&path)?)
}

/// The policy's shape for `config` over `cache`'s keys, with the normalisation of its index.
pub fn policy_config(config: &TrainConfig, cache: &DatasetCache) -> anyhow::Result<PolicyConfig> {
    let header = cache.header();
    let mut inputs = Vec::new();
    for name in &config.data.observations {
        let key = cache.key(name)?;
        let stats = |name: &str| -> anyhow::Result<(Vec<f32>, Vec<f32>)> {
            let s =
                header.stats.get(name).ok_or_else(|| anyhow::anyhow!("the cache has no statistics for `{name}`"))?;
            Ok((s.mean.iter().map(|&x| x as f32).collect(), s.std.iter().map(|&x| x as f32).collect()))
        };
        let kind = match (key.dtype, key.shape.as_slice()) {
            (_, &[height, width, channels]) => InputKind::Image { height, width, channels },
            (KeyType::F32, &[rays]) if name == "scan" => {
                let (mean, std) = stats(name)?;
                InputKind::Scan { rays, mean, std }
            }
            (KeyType::F32, &[_]) => {
                let (mean, std) = stats(name)?;
                InputKind::LowDim { mean, std }
            }
            (dtype, shape) => {
                anyhow::bail!("key `{name}` ({dtype:?}, shape {shape:?}) is not an observation a policy reads")
            }
        };
        inputs.push(ObservationInput { name: name.clone(), kind });
    }
    let action_dim = cache.key("actions")?.shape.iter().product();
    let m = &config.model;
    Ok(PolicyConfig {
        observations: ObservationEncoderConfig {
            inputs,
            trunk: m.trunk,
            keypoints: m.keypoints,
            image_features: m.image_features,
            scan_features: m.scan_features,
            crop: m.crop,
        },
        core: config.core(),
        actor: m.actor.clone(),
        gmm: GmmConfig { modes: m.gmm_modes, action_dim, min_std: m.gmm_min_std, low_noise_std: m.gmm_low_noise_std },
        binary_actions: m.binary_actions,
    })
}

/// The tensors of a batch.
pub struct BatchTensors {
    /// The policy's inputs, `batch * seq_len` samples.
    pub inputs: Vec<Tensor>,
    /// The action labels, `[batch, seq_len, action_dim]`.
    pub actions: Tensor,
    /// Where some step of the batch is not taught (a demonstrator's shown mistake), each step's
    /// loss weight `[batch, seq_len]`: 0 for those, the rest equal and summing to one. `None`
    /// when every step is taught: the plain mean, as before such steps existed.
    pub weights: Option<Tensor>,
}

/// The keys a policy's training windows read: the labels, whether each is taught, the
/// observations.
pub fn sampled_keys(config: &TrainConfig) -> Vec<&str> {
    let mut keys = vec!["actions", "taught"];
    keys.extend(config.data.observations.iter().map(String::as_str));
    keys
}

/// The batch's tensors (the sampler reads `actions`, `taught` and the observation keys).
pub fn batch_tensors(
    config: &PolicyConfig,
    batch: &Batch,
    crop: Crop<'_>,
    device: &Device,
) -> anyhow::Result<BatchTensors> {
    let n = batch.batch * batch.seq_len;
    let inputs = observation_tensors(&config.observations, n, |k| batch.get(k), crop, device)?;
    let Some(momart_sim::dataset::KeyValues::F32(actions)) = batch.get("actions") else {
        anyhow::bail!("the batch has no actions")
    };
    let actions = Tensor::from_slice(actions, (batch.batch, batch.seq_len, config.gmm.action_dim), device)?;
    let weights = match batch.get("taught") {
        Some(momart_sim::dataset::KeyValues::F32(taught)) if taught.contains(&0.0) => {
            // A batch with no taught step (windows inside a mistake) teaches nothing: weights 0.
            let count = taught.iter().filter(|t| **t != 0.0).count().max(1) as f32;
            let weights: Vec<f32> = taught.iter().map(|t| if *t == 0.0 { 0.0 } else { 1.0 / count }).collect();
            Some(Tensor::from_vec(weights, (batch.batch, batch.seq_len), device)?)
        }
        _ => None,
    };
    Ok(BatchTensors { inputs, actions, weights })
}

/// How a run reports as it goes (`M`: its epochs' metrics).
pub struct TrainProgress<'a, M = EpochMetrics> {
    /// Show a progress bar (loss and throughput) per epoch.
    pub bar: bool,
    /// Told each finished epoch.
    pub on_epoch: &'a mut dyn FnMut(&M),
    /// Told what is happening outside epochs (caching, evaluating).
    pub on_note: &'a mut dyn FnMut(&str),
}

/// Trains as `config` says. With `resume`, continues from the run's last checkpoint; without,
/// refuses an `out` that already holds one.
pub fn train(config: &TrainConfig, resume: bool, progress: TrainProgress<'_>) -> anyhow::Result<TrainSummary> {
    let TrainProgress { bar: show_bar, on_epoch, on_note } = progress;
    config.check()?;
    let out = &config.out;
    let saved = start_run(out, resume)?;
    let device = Device::Cpu;
    let cache = prepare_cache(&config.dataset, &config.data.observations, &mut |m| on_note(m))?;
    let mut policy_config = policy_config(config, &cache)?;
    // The normalisation of this config's data, for the resume's check that the data is the same.
    let data_normalisation = policy_config.clone();
    // The weights start from a checkpoint: on a resume the run's own last one (`init` is not read
    // again: it may have moved, or an older run's config spell it from another folder), else
    // `init`'s. Its network, with the normalisation the weights were trained to see, is the one
    // to train.
    let resumed = if resume { saved.last().map(|&last| epoch_dir(out, last)) } else { None };
    let init = if resumed.is_none() { config.init.as_deref().map(super::checkpoint::checkpoint_dir) } else { None };
    if let Some(dir) = resumed.as_ref().or(init.as_ref()) {
        let info = super::checkpoint::read_checkpoint_info(dir)?;
        anyhow::ensure!(
            same_network(&info.policy, &policy_config),
            "{} is another network than this config's (keys, sizes or algorithm differ): it cannot {}",
            dir.display(),
            if resumed.is_some() { "be resumed with this config" } else { "start this run" }
        );
        policy_config = info.policy;
    }
    let params = Parameters::seeded(config.seed, DType::F32, &device);
    let policy = Policy::new(&policy_config, params.var_builder())?;
    let mut adam = Adam::new(params.vars(), config.optim.lr)?;
    // With a weight average, a second copy of the network holds it.
    let averaged = if config.optim.ema_decay > 0.0 {
        let params = Parameters::seeded(config.seed, DType::F32, &device);
        let policy = Policy::new(&policy_config, params.var_builder())?;
        Some((params, policy))
    } else {
        None
    };
    let config_toml = config.to_toml()?;

    let same_run = |dir: &Path| -> anyhow::Result<()> {
        // The network was checked against the config where the checkpoint was first read.
        let info = super::checkpoint::read_checkpoint_info(dir)?;
        // Only the length of training and the evaluations may change on resume: anything else
        // would make the continued run another run. The paths are not compared: the same folder
        // can be spelt another way (runs started before paths were made absolute), and a resume
        // reads the run's own checkpoints, not `init`.
        let mut started = TrainConfig::parse(&info.train_config)?;
        // A run started afresh normalised by its dataset's statistics: other statistics on resume
        // mean other data. (A fine-tuned run's came from its init, which a resume does not read.)
        anyhow::ensure!(
            started.init.is_some() || info.policy == data_normalisation,
            "{} was trained on other data (its inputs' normalisation differs); resume with the dataset it was \
             started with",
            dir.display()
        );
        started.optim.epochs = config.optim.epochs;
        started.eval = config.eval.clone();
        started.dataset.clone_from(&config.dataset);
        started.out.clone_from(&config.out);
        started.init.clone_from(&config.init);
        // Recurrent settings the algorithm does not read (a BC-RNN's tiers) may differ: a preset's
        // can change after the run started (the cpu preset's tiers did in session 25).
        if started.algorithm == config.algorithm && started.core() == config.core() {
            let (used, model) = (&config.model, &mut started.model);
            (model.rnn_hidden, model.rnn_layers, model.rnn_horizon) =
                (used.rnn_hidden, used.rnn_layers, used.rnn_horizon);
            (model.tiers, model.tier_z_dim) = (used.tiers.clone(), used.tier_z_dim);
        }
        anyhow::ensure!(
            &started == config,
            "{} was trained with other settings (only optim.epochs and eval may change on resume): it was\n{}",
            dir.display(),
            info.train_config
        );
        Ok(())
    };
    let epoch_of = |d: &Path| super::checkpoint::read_checkpoint_info(d).ok().map(|b| b.epoch);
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

    let average = match &averaged {
        Some((average_params, _)) => {
            let average = WeightAverage::new(&params, average_params, config.optim.ema_decay)?;
            if start_epoch > 1 {
                // Resumed: the model loaded is the saved average, which `new` copied into the
                // average; Adam continues the trained weights saved beside it.
                let dir = epoch_dir(out, start_epoch - 1);
                params
                    .load(&dir.join(TRAINED_WEIGHTS))
                    .with_context(|| format!("{} has no trained weights beside its average", dir.display()))?;
            }
            Some(average)
        }
        None => None,
    };
    // What is validated, evaluated and saved as the model.
    let (model, model_params, trained) = match &averaged {
        Some((p, policy)) => (policy, p, Some(&params)),
        None => (&policy, &params, None),
    };

    let (train_episodes, valid_episodes) = split_by_episode(&cache, config.data.valid_every, config.seed);
    let keys = sampled_keys(config);
    let mut train_sampler = SequenceSampler::new(&cache, &train_episodes, &keys, config.data.seq_len, config.seed)?;
    let mut valid_sampler = if valid_episodes.is_empty() {
        None
    } else {
        Some(SequenceSampler::new(&cache, &valid_episodes, &keys, config.data.seq_len, config.seed)?)
    };
    let settings = RolloutSettings {
        task: cache.header().task.clone(),
        layout: config.eval.layout,
        horizon: config.eval.horizon,
        record: None,
        policy_name: out.display().to_string(),
        mode: config.eval.mode,
        grasp_confirm: config.eval.grasp_confirm,
        binary_cutoff: config.eval.binary_cutoff,
    };
    let jobs = if config.eval.jobs == 0 { default_jobs() } else { config.eval.jobs };
    let mut best_score = metrics.iter().filter_map(score).fold(None, |best: Option<(f64, f64)>, s| match best {
        Some(b) if b >= s => Some(b),
        _ => Some(s),
    });
    let run_start = Instant::now();
    let samples_per_step = config.data.batch * config.data.seq_len;
    for epoch in start_epoch..=config.optim.epochs {
        train_sampler.reseed(epoch_seed(config.seed, epoch, 1));
        let mut crop_rng = ChaCha8Rng::seed_from_u64(epoch_seed(config.seed, epoch, 2));
        adam.set_lr(config.optim.lr_at(epoch));
        let bar = epoch_bar(show_bar, config.optim.steps_per_epoch, epoch, config.optim.epochs)?;
        let (mut load_s, mut step_s, mut loss_sum) = (0.0, 0.0, 0.0);
        on_rayon_worker(|| {
            std::thread::scope(|scope| -> anyhow::Result<()> {
                let batches = prefetch(scope, config.optim.steps_per_epoch, || {
                    let batch = train_sampler.next_batch(&cache, config.data.batch)?;
                    batch_tensors(&policy_config, &batch, Crop::Random(&mut crop_rng), &device)
                });
                for step in 0..config.optim.steps_per_epoch {
                    let t0 = Instant::now();
                    let b = take_batch(&batches)?;
                    let t1 = Instant::now();
                    let loss = policy.loss(&b.inputs, &b.actions, b.weights.as_ref(), true)?;
                    let grads = loss.backward()?;
                    adam.step(&grads)?;
                    if let Some(average) = &average {
                        average.update(adam.steps())?;
                    }
                    let value = f64::from(loss.to_scalar::<f32>()?);
                    anyhow::ensure!(
                        value.is_finite(),
                        "the loss is {value} at epoch {epoch}, step {step}: training diverged"
                    );
                    loss_sum += value;
                    load_s += (t1 - t0).as_secs_f64();
                    step_s += t1.elapsed().as_secs_f64();
                    bar.inc(1);
                    let done = (step + 1) as f64;
                    bar.set_message(format!(
                        "loss {:.3}, {:.0} samples/s",
                        loss_sum / done,
                        done * samples_per_step as f64 / (load_s + step_s)
                    ));
                }
                Ok(())
            })
        })?;
        bar.finish_and_clear();
        let valid_loss = match &mut valid_sampler {
            Some(sampler) => {
                // The same validation windows every epoch, so that epochs compare.
                sampler.reseed(epoch_seed(config.seed, 0, 3));
                let mut sum = 0.0;
                for _ in 0..config.data.valid_batches.max(1) {
                    let batch = sampler.next_batch(&cache, config.data.batch)?;
                    let b = batch_tensors(&policy_config, &batch, Crop::Centre, &device)?;
                    sum += f64::from(model.loss(&b.inputs, &b.actions, b.weights.as_ref(), false)?.to_scalar::<f32>()?);
                }
                Some(sum / config.data.valid_batches.max(1) as f64)
            }
            None => None,
        };
        let mut m = EpochMetrics {
            epoch,
            train_loss: loss_sum / config.optim.steps_per_epoch as f64,
            valid_loss,
            samples_per_s: (config.optim.steps_per_epoch * samples_per_step) as f64 / (load_s + step_s),
            load_s,
            step_s,
            elapsed_s: run_start.elapsed().as_secs_f64(),
            success_rate: None,
            mean_steps: None,
            policy_ms: None,
        };
        let last = epoch == config.optim.epochs;
        if config.eval.every > 0 && config.eval.episodes > 0 && (epoch.is_multiple_of(config.eval.every) || last) {
            on_note(&format!("epoch {epoch}: {} rollouts on {jobs} threads", config.eval.episodes));
            let settings = RolloutSettings {
                record: config.eval.record.then(|| rollout_dir(out, Some(epoch))),
                ..settings.clone()
            };
            let seed = epoch_seed(config.seed, epoch, 4);
            // A failed evaluation is reported, not allowed to end the run and lose its training.
            match evaluate(model, &settings, config.eval.first_seed, config.eval.episodes, seed, jobs, &|_| {}) {
                Ok(evaluation) => {
                    m.success_rate = Some(evaluation.success_rate());
                    m.mean_steps = Some(evaluation.mean_steps());
                    m.policy_ms = Some(evaluation.policy_ms());
                }
                Err(e) => on_note(&format!("epoch {epoch}: the evaluation failed, training goes on: {e:#}")),
            }
            m.elapsed_s = run_start.elapsed().as_secs_f64();
        }
        log.append(&m)?;
        let info = CheckpointInfo {
            epoch,
            task: cache.header().task.clone(),
            policy: policy_config.clone(),
            train_config: config_toml.clone(),
            valid_loss: m.valid_loss,
            success_rate: m.success_rate,
        };
        if epoch.is_multiple_of(config.checkpoints.every) || last {
            save_checkpoint(&epoch_dir(out, epoch), &info, model_params, trained, &adam)?;
        }
        if let Some(s) = score(&m)
            && best_score.is_none_or(|b| s > b)
        {
            best_score = Some(s);
            save_checkpoint(&best_dir(out), &info, model_params, trained, &adam)?;
        }
        metrics.push(m.clone());
        write_plots(out, &metrics)?;
        on_epoch(&m);
    }
    let best = best_dir(out);
    Ok(TrainSummary { metrics, best: best.exists().then_some(best), parameters: params.count() })
}

/// Whether two policies have the same network, whatever their inputs' normalisation.
fn same_network(a: &PolicyConfig, b: &PolicyConfig) -> bool {
    let mut a = a.clone();
    if a.observations.inputs.len() != b.observations.inputs.len() {
        return false;
    }
    for (x, y) in a.observations.inputs.iter_mut().zip(&b.observations.inputs) {
        match (&mut x.kind, &y.kind) {
            (InputKind::Scan { mean, std, .. }, InputKind::Scan { mean: m, std: s, .. })
            | (InputKind::LowDim { mean, std }, InputKind::LowDim { mean: m, std: s })
                if mean.len() == m.len() =>
            {
                mean.clone_from(m);
                std.clone_from(s);
            }
            _ => {}
        }
    }
    &a == b
}

/// How good an epoch is, for the best checkpoint: its success rate when evaluated (ties broken
/// by the lower validation loss); otherwise only by validation loss (or training loss). Epochs
/// with an evaluation outrank those without.
fn score(m: &EpochMetrics) -> Option<(f64, f64)> {
    let loss = m.valid_loss.unwrap_or(m.train_loss);
    match m.success_rate {
        Some(rate) => Some((1.0 + rate, -loss)),
        None => Some((0.0, -loss)),
    }
}

/// Loads the policy of a checkpoint folder or of a run's best checkpoint.
pub fn open_checkpoint(path: &Path) -> anyhow::Result<(Policy, CheckpointInfo)> {
    load_policy(&super::checkpoint::checkpoint_dir(path))
}
