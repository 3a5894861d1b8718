//! Evaluation: policies rolled out in the simulator, optionally watched by the error detector,
//! and the paper's counterfactual evaluation of detectors.

mod counterfactual;
mod episode_scores;
mod grasp_debounce;
mod intervention;
mod open_loop;
mod rollout;
mod supervised_rollout;

pub use counterfactual::{
    DetectionCounts, DetectionEvaluation, DetectionReport, SeedOutcome, compare_signals, evaluate_detection,
    first_firing,
};
pub use episode_scores::{EpisodeScore, detection_counts, failure_auroc, score_episodes};
pub use grasp_debounce::GraspDebounce;
pub use intervention::{ErrorSignal, InterventionConfig, Supervisor, Verdict};
pub use open_loop::{OpenLoopScore, WORST_STEPS, score_open_loop};
pub use rollout::{
    Evaluation, ModeChoice, RolloutOutcome, RolloutSettings, check_binary_cutoff, default_jobs, env_for, evaluate,
    for_each_seed, rollout, rollout_dir, seed_sampling,
};
pub use supervised_rollout::{DetectorWatch, Intervention, StateHistory, StepSignals};
