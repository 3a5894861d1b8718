//! Training: the configs and their presets, Adam, checkpoints, the policies' and the detector's
//! loops, the metrics log and plots.

mod adam;
mod batch_prefetch;
mod checkpoint;
mod detector_config;
mod detector_trainer;
mod on_rayon_worker;
mod plots;
mod run_folder;
mod train_config;
mod trainer;
mod weight_average;

pub use adam::Adam;
pub use batch_prefetch::{prefetch, take_batch};
pub use checkpoint::{
    CheckpointInfo, DetectorCheckpointInfo, TRAINED_WEIGHTS, best_dir, checkpoint_dir, epoch_dir, load_detector,
    load_policy, read_checkpoint_info, read_detector_info, save_checkpoint, saved_epochs,
};
pub use detector_config::{DetectorDataConfig, DetectorOptimConfig, DetectorTrainConfig};
pub use detector_trainer::{
    DetectorEpochMetrics, DetectorSummary, collapse_warning, detector_config, open_detector, pair_tensors, quantile,
    train_detector,
};
pub use on_rayon_worker::on_rayon_worker;
pub use plots::{write_plots, write_signal_plot};
pub use run_folder::epoch_seed;
pub use train_config::{
    Algorithm, CheckpointConfig, DataConfig, EvalConfig, ModelConfig, OptimConfig, Preset, TrainConfig, absolute_path,
};
pub use trainer::{
    BatchTensors, EpochMetrics, TrainProgress, TrainSummary, batch_tensors, best_three_mean, open_checkpoint,
    policy_config, prepare_cache, sampled_keys, train,
};
pub use weight_average::WeightAverage;
