//! `momart-learn train --config FILE`: a TOML file naming a preset (`paper` or `cpu`) and
//! overriding any of its fields. Unknown fields are refused, so a typo is an error, not a
//! silently ignored setting.

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use crate::eval::ModeChoice;
use crate::model::{BinaryActions, CoreConfig, ImageTrunk, TierConfig, TieredRnnConfig};
use momart_sim::Layout;

/// Which policy.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Algorithm {
    /// An MLP on the current step.
    Bc,
    /// A 2-layer LSTM.
    BcRnn,
    /// The paper's tiers.
    BcTieredRnn,
}

/// A whole training run.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TrainConfig {
    /// The preset the file starts from.
    pub preset: Preset,
    /// The dataset folder (its cache, `train.cache`, is built there when missing or stale).
    pub dataset: PathBuf,
    /// Where checkpoints, the metrics log and plots go.
    pub out: PathBuf,
    /// Which policy.
    pub algorithm: Algorithm,
    /// Seeds the weights, the split, the batches, the crops and the evaluation's sampling.
    pub seed: u64,
    /// Fine-tune: start from this checkpoint's weights (a checkpoint folder or a run's folder,
    /// its best), keeping the normalisation it was trained with, instead of seeded ones.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub init: Option<PathBuf>,
    /// What is read.
    pub data: DataConfig,
    /// The network.
    pub model: ModelConfig,
    /// The optimiser.
    pub optim: OptimConfig,
    /// Checkpoints.
    pub checkpoints: CheckpointConfig,
    /// Rollouts during training.
    pub eval: EvalConfig,
}

/// A named starting point.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "kebab-case")]
pub enum Preset {
    /// The paper's hyperparameters (appendix table): ResNet-18 on RGB-D of both cameras, 50-step
    /// windows, LSTM 1200 or tiers of 1000 and 400. For a GPU.
    Paper,
    /// Sized to train in hours on a laptop CPU: the light trunk on both RGB cameras, the scan
    /// and proprioception; 10-step windows (and state resets); LSTM 400 or tiers of 300 and 100
    /// with periods 1 and 5.
    Cpu,
}

/// What training reads.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DataConfig {
    /// Observation keys the policy sees.
    pub observations: Vec<String>,
    /// Steps per training window.
    pub seq_len: usize,
    /// Windows per batch.
    pub batch: usize,
    /// Every `valid_every`-th episode (of a seeded shuffle) is held out for validation; 0: none.
    pub valid_every: usize,
    /// Validation batches per epoch.
    pub valid_batches: usize,
}

/// The network's sizes.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ModelConfig {
    /// Image trunk.
    pub trunk: ImageTrunk,
    /// Spatial-softmax keypoints per image.
    pub keypoints: usize,
    /// Features per image.
    pub image_features: usize,
    /// Features of the scan.
    pub scan_features: usize,
    /// Random crop (height, width) at train time, centre crop at evaluation; absent: none.
    pub crop: Option<(usize, usize)>,
    /// BC-RNN: LSTM units per layer.
    pub rnn_hidden: usize,
    /// BC-RNN: layers.
    pub rnn_layers: usize,
    /// Rollout steps between resets of the recurrent state.
    pub rnn_horizon: usize,
    /// BC-TieredRNN: the tiers, fastest first.
    pub tiers: Vec<TierConfig>,
    /// BC-TieredRNN: width of z.
    pub tier_z_dim: usize,
    /// Actor MLP widths.
    pub actor: Vec<usize>,
    /// GMM components.
    pub gmm_modes: usize,
    /// Smallest GMM scale.
    pub gmm_min_std: f64,
    /// The scale of every component at low-noise evaluation.
    pub gmm_low_noise_std: f64,
    /// `grasp` and `reset`: `in-mixture` (robomimic) or `bernoulli` (logits of their own,
    /// drawn from at every rollout step; docs/learning.md). A config file without the field
    /// reads as `in-mixture`, the only choice before there was one.
    #[serde(default)]
    pub binary_actions: BinaryActions,
}

/// The optimiser and the length of training.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct OptimConfig {
    /// Adam's learning rate.
    pub lr: f64,
    /// Epochs.
    pub epochs: usize,
    /// Gradient steps per epoch (robomimic's `epoch_every_n_steps`).
    pub steps_per_epoch: usize,
    /// Decay of an exponential moving average of the weights, which evaluation, validation and
    /// the saved model then use (0: none, robomimic's way; 0.999 averages over about a thousand
    /// steps).
    #[serde(default)]
    pub ema_decay: f64,
    /// Epochs after which the learning rate is multiplied by `lr_decay_factor` (robomimic's
    /// `learning_rate.epoch_schedule`; empty: a constant rate, robomimic's default).
    #[serde(default)]
    pub lr_decay_epochs: Vec<usize>,
    /// What each of `lr_decay_epochs` multiplies the learning rate by (robomimic's
    /// `learning_rate.decay_factor`).
    #[serde(default = "default_lr_decay_factor")]
    pub lr_decay_factor: f64,
}

fn default_lr_decay_factor() -> f64 {
    0.1
}

impl OptimConfig {
    /// The learning rate of `epoch` (from 1): `lr` times `lr_decay_factor` for every decay
    /// epoch already passed, as PyTorch's `MultiStepLR` stepped after each epoch gives it.
    pub fn lr_at(&self, epoch: usize) -> f64 {
        let passed = self.lr_decay_epochs.iter().filter(|&&e| e < epoch).count();
        self.lr * self.lr_decay_factor.powi(passed as i32)
    }
}

/// When checkpoints are written.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CheckpointConfig {
    /// Every this many epochs (and the last); the best by validation loss, or by success once
    /// evaluations run, is kept as `best` too.
    pub every: usize,
}

/// Rollouts in the env during training.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct EvalConfig {
    /// Every this many epochs; 0: never.
    pub every: usize,
    /// Rollouts per evaluation (paper: 30).
    pub episodes: usize,
    /// Seed of the first rollout's episode (the next ones count up); keep them apart from the
    /// training data's seeds.
    pub first_seed: u64,
    /// Kitchen layout.
    pub layout: Layout,
    /// Step limit per rollout; 0: the task's own horizon.
    pub horizon: u32,
    /// Rollouts run at once; 0: one per core.
    pub jobs: usize,
    /// Record every rollout as an episode under `out/rollouts/`.
    pub record: bool,
    /// Which mixture component the rollouts act with (`sampled`, robomimic's, or `most-likely`).
    #[serde(default)]
    pub mode: ModeChoice,
    /// Consecutive draws that must ask for a change of the gripper command (1: every draw).
    #[serde(default = "one_draw")]
    pub grasp_confirm: u32,
    /// A binary action entry is never drawn at a sign less likely than this (0: at every
    /// probability); see [`crate::model::truncated`].
    #[serde(default = "default_binary_cutoff")]
    pub binary_cutoff: f32,
}

fn default_binary_cutoff() -> f32 {
    crate::model::DEFAULT_BINARY_CUTOFF
}

fn one_draw() -> u32 {
    1
}

impl TrainConfig {
    /// A preset's values (dataset and out left for the file or the command line).
    pub fn preset(preset: Preset) -> Self {
        let paper = preset == Preset::Paper;
        let observations = if paper {
            vec!["rgb", "rgb_wrist", "depth", "depth_wrist", "scan", "proprio"]
        } else {
            vec!["rgb", "rgb_wrist", "scan", "proprio"]
        };
        Self {
            preset,
            dataset: PathBuf::new(),
            out: PathBuf::new(),
            algorithm: Algorithm::BcRnn,
            seed: 1,
            init: None,
            data: DataConfig {
                observations: observations.into_iter().map(str::to_owned).collect(),
                seq_len: if paper { 50 } else { 10 },
                batch: if paper { 16 } else { 8 },
                valid_every: 10,
                valid_batches: 10,
            },
            model: ModelConfig {
                trunk: if paper { ImageTrunk::Resnet18 } else { ImageTrunk::Light },
                keypoints: 32,
                image_features: 64,
                scan_features: 64,
                crop: Some((84, 112)),
                rnn_hidden: if paper { 1200 } else { 400 },
                rnn_layers: 2,
                // The state is reset as often as training windows start from zero: further, it
                // would run into states training never produced.
                rnn_horizon: if paper { 50 } else { 10 },
                tiers: if paper {
                    TieredRnnConfig::paper().tiers
                } else {
                    // Within the 10-step windows, as the LSTM's reset is. Two layers a tier: on
                    // Table Setup from Dishwasher they doubled one layer's success (docs/learning.md,
                    // session 24), and one layer of 300 / 100 never passed 13%.
                    vec![
                        TierConfig { hidden: 400, layers: 2, period: 1, horizon: 10 },
                        TierConfig { hidden: 100, layers: 2, period: 5, horizon: 2 },
                    ]
                },
                tier_z_dim: 32,
                actor: vec![300, 400],
                gmm_modes: 5,
                gmm_min_std: 0.01,
                gmm_low_noise_std: 1e-4,
                // robomimic's mixture for the paper; heads of their own on the CPU, where they
                // doubled the success of two training seeds (docs/learning.md, session 20).
                binary_actions: if paper { BinaryActions::InMixture } else { BinaryActions::Bernoulli },
            },
            optim: OptimConfig {
                lr: 1e-4,
                epochs: if paper { 600 } else { 100 },
                steps_per_epoch: if paper { 500 } else { 200 },
                ema_decay: 0.0,
                lr_decay_epochs: Vec::new(),
                lr_decay_factor: default_lr_decay_factor(),
            },
            checkpoints: CheckpointConfig { every: if paper { 50 } else { 10 } },
            eval: EvalConfig {
                every: if paper { 50 } else { 20 },
                episodes: if paper { 30 } else { 10 },
                first_seed: 0,
                layout: Layout::Standard,
                horizon: 0,
                jobs: 0,
                record: true,
                mode: ModeChoice::Sampled,
                grasp_confirm: 1,
                binary_cutoff: crate::model::DEFAULT_BINARY_CUTOFF,
            },
        }
    }

    /// Reads a config file: its `preset` (default `cpu`), then its fields over the preset's. A
    /// relative `dataset` or `out` is taken from the file's folder.
    pub fn load(path: &Path) -> anyhow::Result<Self> {
        let text = std::fs::read_to_string(path).map_err(|e| anyhow::anyhow!("cannot read {}: {e}", path.display()))?;
        let mut config = Self::parse(&text).map_err(|e| anyhow::anyhow!("{}: {e}", path.display()))?;
        from_folder_of(path, [&mut config.dataset, &mut config.out].into_iter().chain(config.init.as_mut()));
        Ok(config)
    }

    /// Parses a config's text (see [`TrainConfig::load`]).
    pub fn parse(text: &str) -> anyhow::Result<Self> {
        let config: Self = over_preset(text, Self::preset)?;
        config.check()?;
        Ok(config)
    }

    /// The config as TOML (what a checkpoint stores beside its weights).
    pub fn to_toml(&self) -> anyhow::Result<String> {
        Ok(toml::to_string(self)?)
    }

    /// Refuses settings that cannot train.
    pub fn check(&self) -> anyhow::Result<()> {
        let d = &self.data;
        anyhow::ensure!(!d.observations.is_empty(), "data.observations is empty: a policy needs at least one key");
        anyhow::ensure!(d.seq_len > 0 && d.batch > 0, "data.seq_len and data.batch must be at least 1");
        anyhow::ensure!(self.optim.lr > 0.0 && self.optim.lr.is_finite(), "optim.lr must be a positive number");
        anyhow::ensure!(self.optim.steps_per_epoch > 0, "optim.steps_per_epoch must be at least 1");
        anyhow::ensure!(
            (0.0..1.0).contains(&self.optim.ema_decay),
            "optim.ema_decay must be in [0, 1) (0: no average), not {}",
            self.optim.ema_decay
        );
        anyhow::ensure!(
            self.optim.lr_decay_factor > 0.0 && self.optim.lr_decay_factor <= 1.0,
            "optim.lr_decay_factor must be in (0, 1], not {}",
            self.optim.lr_decay_factor
        );
        anyhow::ensure!(
            self.optim.lr_decay_epochs.windows(2).all(|w| w[0] < w[1]) && !self.optim.lr_decay_epochs.contains(&0),
            "optim.lr_decay_epochs must be epochs from 1, in increasing order, not {:?}",
            self.optim.lr_decay_epochs
        );
        anyhow::ensure!(self.checkpoints.every > 0, "checkpoints.every must be at least 1");
        crate::eval::check_binary_cutoff(self.eval.binary_cutoff)
            .map_err(|e| anyhow::anyhow!("eval.binary_cutoff: {e}"))?;
        anyhow::ensure!(self.model.gmm_modes > 0, "model.gmm_modes must be at least 1");
        // A recurrent state run past the window length meets states training never produced.
        let seq = d.seq_len;
        match self.algorithm {
            Algorithm::Bc => {}
            Algorithm::BcRnn => anyhow::ensure!(
                self.model.rnn_horizon > 0 && self.model.rnn_horizon <= seq,
                "model.rnn_horizon ({}) must be between 1 and data.seq_len ({seq})",
                self.model.rnn_horizon
            ),
            Algorithm::BcTieredRnn => {
                anyhow::ensure!(!self.model.tiers.is_empty(), "model.tiers is empty");
                for (i, t) in self.model.tiers.iter().enumerate() {
                    anyhow::ensure!(
                        t.horizon > 0 && t.period * t.horizon <= seq,
                        "tier {i}: period x horizon ({} x {}) must be between 1 and data.seq_len ({seq})",
                        t.period,
                        t.horizon
                    );
                    anyhow::ensure!(t.layers > 0, "tier {i}: layers must be at least 1");
                }
            }
        }
        Ok(())
    }

    /// The core this config's algorithm asks for.
    pub fn core(&self) -> CoreConfig {
        let m = &self.model;
        match self.algorithm {
            Algorithm::Bc => CoreConfig::Mlp,
            Algorithm::BcRnn => CoreConfig::Rnn { hidden: m.rnn_hidden, layers: m.rnn_layers, horizon: m.rnn_horizon },
            Algorithm::BcTieredRnn => {
                CoreConfig::TieredRnn(TieredRnnConfig { tiers: m.tiers.clone(), z_dim: m.tier_z_dim })
            }
        }
    }
}

/// A config file's text over the preset it names (`preset`, default `cpu`).
pub(super) fn over_preset<T: Serialize + serde::de::DeserializeOwned>(
    text: &str,
    preset: impl Fn(Preset) -> T,
) -> anyhow::Result<T> {
    let file: toml::Table = toml::from_str(text)?;
    let named = match file.get("preset") {
        Some(v) => Preset::deserialize(v.clone())?,
        None => Preset::Cpu,
    };
    let mut merged = toml::Table::try_from(preset(named))?;
    merge(&mut merged, file);
    Ok(toml::Value::Table(merged).try_into()?)
}

/// Relative `paths` (not empty ones) taken from the folder of the config file at `file`, made
/// absolute: a run stores its config, and a path still relative to where the command ran would
/// point elsewhere when that stored config is read from the run's folder (`--resume`).
pub(super) fn from_folder_of<'a>(file: &Path, paths: impl IntoIterator<Item = &'a mut PathBuf>) {
    let base = file.parent().filter(|p| !p.as_os_str().is_empty()).unwrap_or(Path::new("."));
    for p in paths {
        if p.is_relative() && !p.as_os_str().is_empty() {
            *p = absolute_path(&base.join(&*p));
        }
    }
}

/// `path` from the current folder, absolute, its `..` steps taken lexically as cargo takes its
/// manifests' paths (through a symbolic link, `link/..` is the link's folder, not its target's
/// parent). A command line's `--out` or `--dataset` is stored so, as a config's paths are.
pub fn absolute_path(path: &Path) -> PathBuf {
    lexically_normal(&std::path::absolute(path).unwrap_or_else(|_| path.to_path_buf()))
}

/// `path` without `.` steps and with each `..` taking off the step before it.
fn lexically_normal(path: &Path) -> PathBuf {
    use std::path::Component;
    let mut out = PathBuf::new();
    for part in path.components() {
        match part {
            Component::CurDir => {}
            Component::ParentDir if matches!(out.components().next_back(), Some(Component::Normal(_))) => {
                out.pop();
            }
            other => out.push(other),
        }
    }
    out
}

/// `over`'s fields replace `base`'s; tables merge recursively.
fn merge(base: &mut toml::Table, over: toml::Table) {
    for (key, value) in over {
        match (base.get_mut(&key), value) {
            (Some(toml::Value::Table(b)), toml::Value::Table(o)) => merge(b, o),
            (_, value) => {
                base.insert(key, value);
            }
        }
    }
}
