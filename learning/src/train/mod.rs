//! Training: the config and its presets, Adam, checkpoints, the loop, the metrics log and plots.

mod adam;
mod checkpoint;
mod loss_plot;
mod train_config;
mod trainer;

pub use adam::Adam;
pub use checkpoint::{
    CheckpointInfo, best_dir, epoch_dir, load_policy, read_checkpoint_info, save_checkpoint, saved_epochs,
};
pub use loss_plot::write_plots;
pub use train_config::{
    Algorithm, CheckpointConfig, DataConfig, EvalConfig, ModelConfig, OptimConfig, Preset, TrainConfig,
};
pub use trainer::{
    EpochMetrics, TrainProgress, TrainSummary, batch_tensors, best_three_mean, open_checkpoint, policy_config,
    prepare_cache, train,
};
