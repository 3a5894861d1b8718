//! Evaluation: policies rolled out in the simulator.

mod rollout;

pub use rollout::{Evaluation, RolloutOutcome, RolloutSettings, default_jobs, env_for, evaluate, rollout, rollout_dir};
