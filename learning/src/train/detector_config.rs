//! `momart-learn train-detector --config FILE`: a TOML file naming a preset (`paper` or `cpu`)
//! and overriding any of its fields, unknown fields refused, as for the policies.

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use super::train_config::{CheckpointConfig, Preset, from_folder_of, over_preset};
use crate::model::DetectorNetworkConfig;

/// A detector training run.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DetectorTrainConfig {
    /// The preset the file starts from.
    pub preset: Preset,
    /// The dataset folder (its cache is built there when missing or stale).
    pub dataset: PathBuf,
    /// Where checkpoints, the metrics log and the plot go.
    pub out: PathBuf,
    /// Seeds the weights, the split, the batches and the latent samples.
    pub seed: u64,
    /// Fine-tune: start from this detector checkpoint's weights (a checkpoint folder or a run's
    /// folder, its best) instead of seeded ones.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub init: Option<PathBuf>,
    /// What is read.
    pub data: DetectorDataConfig,
    /// The network.
    pub model: DetectorNetworkConfig,
    /// The optimiser.
    pub optim: DetectorOptimConfig,
    /// Checkpoints.
    pub checkpoints: CheckpointConfig,
}

/// What detector training reads.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DetectorDataConfig {
    /// Camera keys whose images make the state.
    pub images: Vec<String>,
    /// Images are averaged over blocks of this size.
    pub downsample: usize,
    /// Steps from a state to its goal (H; the paper's detector sequence length, 10).
    pub horizon: usize,
    /// Pairs per batch.
    pub batch: usize,
    /// Every `valid_every`-th episode (of a seeded shuffle) is held out; 0: none.
    pub valid_every: usize,
    /// Validation batches per epoch.
    pub valid_batches: usize,
}

/// The optimiser and the length of training.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DetectorOptimConfig {
    /// Adam's learning rate.
    pub lr: f64,
    /// Epochs.
    pub epochs: usize,
    /// Gradient steps per epoch.
    pub steps_per_epoch: usize,
}

impl DetectorTrainConfig {
    /// A preset's values (dataset and out left for the file or the command line).
    pub fn preset(preset: Preset) -> Self {
        let paper = preset == Preset::Paper;
        let images = if paper { vec!["rgb", "rgb_wrist", "depth", "depth_wrist"] } else { vec!["rgb", "rgb_wrist"] };
        Self {
            preset,
            dataset: PathBuf::new(),
            out: PathBuf::new(),
            seed: 1,
            init: None,
            data: DetectorDataConfig {
                images: images.into_iter().map(str::to_owned).collect(),
                downsample: 3,
                horizon: 10,
                batch: 64,
                valid_every: 10,
                valid_batches: 10,
            },
            model: DetectorNetworkConfig {
                latent_dim: 16,
                prior_modes: 10,
                encoder: vec![300, 400],
                decoder: vec![300, 400],
                prior: vec![128, 128],
                kl_weight: 1e-5,
            },
            optim: DetectorOptimConfig {
                lr: 1e-3,
                epochs: if paper { 200 } else { 30 },
                steps_per_epoch: if paper { 500 } else { 200 },
            },
            checkpoints: CheckpointConfig { every: 10 },
        }
    }

    /// Reads a config file over its preset; a relative `dataset` or `out` is taken from the
    /// file's folder.
    pub fn load(path: &Path) -> anyhow::Result<Self> {
        let text = std::fs::read_to_string(path).map_err(|e| anyhow::anyhow!("cannot read {}: {e}", path.display()))?;
        let mut config = Self::parse(&text).map_err(|e| anyhow::anyhow!("{}: {e}", path.display()))?;
        from_folder_of(path, [&mut config.dataset, &mut config.out].into_iter().chain(config.init.as_mut()));
        Ok(config)
    }

    /// Parses a config's text.
    pub fn parse(text: &str) -> anyhow::Result<Self> {
        let config: Self = over_preset(text, Self::preset)?;
        config.check()?;
        Ok(config)
    }

    /// The config as TOML.
    pub fn to_toml(&self) -> anyhow::Result<String> {
        Ok(toml::to_string(self)?)
    }

    /// Refuses settings that cannot train.
    pub fn check(&self) -> anyhow::Result<()> {
        let (d, m) = (&self.data, &self.model);
        anyhow::ensure!(!d.images.is_empty(), "data.images is empty: the detector reconstructs camera images");
        anyhow::ensure!(d.downsample > 0, "data.downsample must be at least 1");
        anyhow::ensure!(d.horizon > 0, "data.horizon must be at least 1");
        anyhow::ensure!(d.batch > 0, "data.batch must be at least 1");
        anyhow::ensure!(
            m.latent_dim > 0 && m.prior_modes > 0,
            "model.latent_dim and model.prior_modes must be at least 1"
        );
        anyhow::ensure!(m.kl_weight >= 0.0 && m.kl_weight.is_finite(), "model.kl_weight must be a number >= 0");
        anyhow::ensure!(self.optim.lr > 0.0 && self.optim.lr.is_finite(), "optim.lr must be a positive number");
        anyhow::ensure!(self.optim.steps_per_epoch > 0, "optim.steps_per_epoch must be at least 1");
        anyhow::ensure!(self.checkpoints.every > 0, "checkpoints.every must be at least 1");
        Ok(())
    }
}
