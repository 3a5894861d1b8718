//! Algorithm 1 of the paper as a state machine over error values: the first error asks for
//! `recover`, a recover that leaves the error above the threshold (or does not reach the arm's
//! default pose) and the K-th error of a rollout ask for `terminate`. The rollout loop feeds it,
//! so its control flow is tested without a simulator.

use serde::{Deserialize, Serialize};

/// Which number is compared with the threshold: the paper's reconstruction error, or one of the
/// appendix's alternatives.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "kebab-case")]
pub enum ErrorSignal {
    /// The detector's reconstruction error of the current state as a future of the past one.
    Reconstruction,
    /// The detector's KL estimate.
    Kl,
    /// The mean of the detector encoder's variances.
    VarianceMean,
    /// The largest of the detector encoder's variances.
    VarianceMax,
    /// The negative log-likelihood of the policy's action under its own mixture.
    PolicyNll,
}

impl ErrorSignal {
    /// Every signal, in the appendix table's order.
    pub const ALL: [Self; 5] = [Self::Reconstruction, Self::Kl, Self::VarianceMean, Self::VarianceMax, Self::PolicyNll];

    /// Its name on the command line and in files.
    pub fn name(self) -> &'static str {
        match self {
            Self::Reconstruction => "reconstruction",
            Self::Kl => "kl",
            Self::VarianceMean => "variance-mean",
            Self::VarianceMax => "variance-max",
            Self::PolicyNll => "policy-nll",
        }
    }

    /// The paper's threshold for it (section 5 and appendix A.5). They were tuned for the
    /// paper's networks: ours need their own, which the signal plots help choose.
    pub fn paper_threshold(self) -> f64 {
        match self {
            Self::Reconstruction => 0.05,
            Self::Kl => 35.0,
            Self::VarianceMean => 0.0011,
            Self::VarianceMax => 0.0017,
            Self::PolicyNll => 17.0,
        }
    }
}

/// The intervention settings.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct InterventionConfig {
    /// The signal compared.
    pub signal: ErrorSignal,
    /// Above this the state is an error (psi).
    pub threshold: f64,
    /// The K-th error of a rollout terminates it (K = 1: the first does).
    pub max_errors: usize,
    /// Steps a recover may take to bring the arm to its default pose before it counts as failed.
    pub recover_steps: u32,
}

impl InterventionConfig {
    /// The paper's settings for `signal`: its threshold, K = 2 (one recover, then terminate),
    /// 100 steps (5 s) to reset the arm.
    pub fn paper(signal: ErrorSignal) -> Self {
        Self { signal, threshold: signal.paper_threshold(), max_errors: 2, recover_steps: 100 }
    }

    /// Whether `value` counts as an error (a value that is not a number does).
    pub fn is_error(&self, value: f64) -> bool {
        value.is_nan() || value > self.threshold
    }
}

/// What the rollout does next.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Verdict {
    /// Go on with the policy.
    Continue,
    /// Reset the arm to its default pose, then check again.
    Recover,
    /// End the rollout.
    Terminate,
}

/// Algorithm 1's bookkeeping over one rollout.
#[derive(Clone, Debug)]
pub struct Supervisor {
    config: InterventionConfig,
    errors: usize,
}

impl Supervisor {
    /// A fresh rollout's.
    pub fn new(config: InterventionConfig) -> Self {
        Self { config, errors: 0 }
    }

    /// Its settings.
    pub fn config(&self) -> &InterventionConfig {
        &self.config
    }

    /// Errors counted so far.
    pub fn errors(&self) -> usize {
        self.errors
    }

    /// The verdict on a step's error value.
    pub fn check(&mut self, value: f64) -> Verdict {
        if !self.config.is_error(value) {
            return Verdict::Continue;
        }
        self.errors += 1;
        if self.errors >= self.config.max_errors { Verdict::Terminate } else { Verdict::Recover }
    }

    /// The verdict after a recover: `reached_default` says whether the arm got to its default
    /// pose, `value` is the error checked again afterwards.
    pub fn after_recover(&self, reached_default: bool, value: f64) -> Verdict {
        if reached_default && !self.config.is_error(value) { Verdict::Continue } else { Verdict::Terminate }
    }
}
