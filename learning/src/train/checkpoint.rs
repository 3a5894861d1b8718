//! Checkpoints: a folder per saved epoch with the weights (`model.safetensors`; with a weight
//! average, the average, and the trained weights in `trained.safetensors`), the optimiser's
//! moments (`optimizer.safetensors`) and `checkpoint.json` (the policy's shape, with the
//! normalisation it was trained with, the training config, the epoch and its figures). A
//! checkpoint is written under a temporary name and renamed, so a crash never leaves half of
//! one.

use std::path::{Path, PathBuf};

use candle_core::{DType, Device};
use serde::{Deserialize, Serialize};

use super::adam::Adam;
use crate::model::{Cvae, DetectorConfig, Parameters, Policy, PolicyConfig};

/// `checkpoint.json`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct CheckpointInfo {
    /// The epoch it ends.
    pub epoch: usize,
    /// Task of the training data.
    pub task: String,
    /// The network.
    pub policy: PolicyConfig,
    /// The training config, as TOML.
    pub train_config: String,
    /// Validation loss at this epoch, when there is a validation split.
    pub valid_loss: Option<f64>,
    /// Success rate of this epoch's evaluation, when one ran.
    pub success_rate: Option<f64>,
}

/// `checkpoint.json` of a detector.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct DetectorCheckpointInfo {
    /// The epoch it ends.
    pub epoch: usize,
    /// Task of the training data.
    pub task: String,
    /// The network.
    pub detector: DetectorConfig,
    /// The training config, as TOML.
    pub train_config: String,
    /// Mean reconstruction error on the validation pairs, when there is a validation split.
    pub valid_reconstruction: Option<f64>,
    /// Its 99th percentile over validation pairs: where a threshold starts to fire on expert data.
    pub valid_error_p99: Option<f64>,
    /// The validation error with each pair's latent encoded from another pair's goal (see
    /// `collapse_warning`); absent in checkpoints saved before it was measured.
    #[serde(default)]
    pub valid_error_other_latent: Option<f64>,
}

/// The folder of the checkpoint of `epoch` under a run's `out`.
pub fn epoch_dir(out: &Path, epoch: usize) -> PathBuf {
    out.join("checkpoints").join(format!("epoch-{epoch:04}"))
}

/// The folder of the best checkpoint.
pub fn best_dir(out: &Path) -> PathBuf {
    out.join("checkpoints").join("best")
}

/// The trained weights of a run that averages them (`model.safetensors` then holds the average):
/// what a resume continues from.
pub const TRAINED_WEIGHTS: &str = "trained.safetensors";

/// Writes a checkpoint folder at `dir`, replacing one that is there: `params` as the model and,
/// where they differ (a run that averages its weights), `trained` as the weights Adam steps.
pub fn save_checkpoint(
    dir: &Path,
    info: &impl Serialize,
    params: &Parameters,
    trained: Option<&Parameters>,
    adam: &Adam,
) -> anyhow::Result<()> {
    let name = dir.file_name().and_then(|n| n.to_str()).unwrap_or("checkpoint");
    let partial = dir.with_file_name(format!("{name}.partial"));
    if partial.exists() {
        std::fs::remove_dir_all(&partial)?;
    }
    std::fs::create_dir_all(&partial)?;
    params.save(&partial.join("model.safetensors"))?;
    if let Some(trained) = trained {
        trained.save(&partial.join(TRAINED_WEIGHTS))?;
    }
    adam.save(&partial.join("optimizer.safetensors"))?;
    std::fs::write(partial.join("checkpoint.json"), serde_json::to_vec_pretty(info)?)?;
    // The old folder moves aside before the new one takes its name, so a crash leaves one whole
    // checkpoint under one of the two names.
    let old = dir.with_file_name(format!("{name}.old"));
    if old.exists() {
        std::fs::remove_dir_all(&old)?;
    }
    if dir.exists() {
        std::fs::rename(dir, &old)?;
    }
    std::fs::rename(&partial, dir)?;
    if old.exists() {
        std::fs::remove_dir_all(&old)?;
    }
    Ok(())
}

/// The checkpoint's description.
pub fn read_checkpoint_info(dir: &Path) -> anyhow::Result<CheckpointInfo> {
    read_info(dir, "a policy's")
}

/// `dir/checkpoint.json` as `T` (`what` names the kind, for the error).
fn read_info<T: serde::de::DeserializeOwned>(dir: &Path, what: &str) -> anyhow::Result<T> {
    let path = dir.join("checkpoint.json");
    let text = std::fs::read(&path).map_err(|e| anyhow::anyhow!("{} is not a checkpoint: {e}", dir.display()))?;
    serde_json::from_slice(&text).map_err(|e| anyhow::anyhow!("{} is not {what} checkpoint: {e}", path.display()))
}

/// A policy with a checkpoint's weights, for evaluation.
pub fn load_policy(dir: &Path) -> anyhow::Result<(Policy, CheckpointInfo)> {
    let info = read_checkpoint_info(dir)?;
    let params = Parameters::seeded(0, DType::F32, &Device::Cpu);
    let policy = Policy::new(&info.policy, params.var_builder())?;
    params.load(&dir.join("model.safetensors"))?;
    Ok((policy, info))
}

/// A detector checkpoint's description.
pub fn read_detector_info(dir: &Path) -> anyhow::Result<DetectorCheckpointInfo> {
    read_info(dir, "a detector's")
}

/// A detector with a checkpoint's weights.
pub fn load_detector(dir: &Path) -> anyhow::Result<(Cvae, DetectorCheckpointInfo)> {
    let info = read_detector_info(dir)?;
    let params = Parameters::seeded(0, DType::F32, &Device::Cpu);
    let detector = Cvae::new(&info.detector, params.var_builder())?;
    params.load(&dir.join("model.safetensors"))?;
    Ok((detector, info))
}

/// A checkpoint folder as given, or a run folder's best checkpoint.
pub fn checkpoint_dir(path: &Path) -> PathBuf {
    if path.join("checkpoint.json").exists() { path.to_owned() } else { best_dir(path) }
}

/// The saved epochs of a run, in order.
pub fn saved_epochs(out: &Path) -> anyhow::Result<Vec<usize>> {
    let dir = out.join("checkpoints");
    if !dir.exists() {
        return Ok(Vec::new());
    }
    let mut epochs = Vec::new();
    for entry in std::fs::read_dir(&dir)? {
        let name = entry?.file_name();
        if let Some(epoch) = name.to_str().and_then(|n| n.strip_prefix("epoch-")).and_then(|n| n.parse().ok()) {
            epochs.push(epoch);
        }
    }
    epochs.sort_unstable();
    Ok(epochs)
}
