//! What a rollout watched by the detector records and keeps: the replay buffer of the last H + 1
//! detector states, the error signals of every step t > H (the detector scores the state at t
//! as a future of the state at t - H), and the interventions made.

use std::collections::VecDeque;

use candle_core::{IndexOp as _, Tensor};
use serde::{Deserialize, Serialize};

use super::intervention::{ErrorSignal, InterventionConfig, Verdict};
use crate::model::Cvae;

/// The detector watching a rollout, and whether it may intervene.
#[derive(Clone, Copy, Debug)]
pub struct DetectorWatch<'a> {
    /// The detector.
    pub detector: &'a Cvae,
    /// Intervene as Algorithm 1 says; none: only record the signals.
    pub intervene: Option<InterventionConfig>,
}

/// Every error signal at one step.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct StepSignals {
    /// The step t (observations seen so far minus one).
    pub step: u32,
    /// The detector's reconstruction error.
    pub reconstruction: f64,
    /// Its KL estimate.
    pub kl: f64,
    /// The mean of its encoder's variances.
    pub variance_mean: f64,
    /// The largest of them.
    pub variance_max: f64,
    /// The policy's negative log-likelihood of its action; none during a recover, when the
    /// policy does not act.
    pub policy_nll: Option<f64>,
}

impl StepSignals {
    /// The value of `signal`, if it has one at this step.
    pub fn value(&self, signal: ErrorSignal) -> Option<f64> {
        match signal {
            ErrorSignal::Reconstruction => Some(self.reconstruction),
            ErrorSignal::Kl => Some(self.kl),
            ErrorSignal::VarianceMean => Some(self.variance_mean),
            ErrorSignal::VarianceMax => Some(self.variance_max),
            ErrorSignal::PolicyNll => self.policy_nll,
        }
    }
}

/// An intervention of Algorithm 1.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Intervention {
    /// The step it was decided at.
    pub step: u32,
    /// Recover or terminate.
    pub verdict: Verdict,
    /// The error value that decided it.
    pub value: f64,
}

/// The replay buffer: the last `horizon + 1` detector states.
#[derive(Debug)]
pub struct StateHistory {
    horizon: usize,
    states: VecDeque<Tensor>,
    seen: usize,
}

impl StateHistory {
    /// An empty buffer for a detector looking `horizon` steps back.
    pub fn new(horizon: usize) -> Self {
        Self { horizon, states: VecDeque::with_capacity(horizon + 2), seen: 0 }
    }

    /// Adds the state `[1, dim]` of step t and, when t > H, scores it against the state of
    /// t - H: the detector's signals (the policy's left for the caller).
    pub fn push(&mut self, detector: &Cvae, state: Tensor) -> candle_core::Result<Option<StepSignals>> {
        let step = self.seen as u32;
        self.seen += 1;
        self.states.push_back(state);
        if self.states.len() > self.horizon + 1 {
            self.states.pop_front();
        }
        if self.seen <= self.horizon + 1 {
            return Ok(None);
        }
        let s = detector.signals(&self.states[0], &self.states[self.horizon])?;
        let one = |t: &Tensor| -> candle_core::Result<f64> { Ok(f64::from(t.i(0)?.to_scalar::<f32>()?)) };
        Ok(Some(StepSignals {
            step,
            reconstruction: one(&s.reconstruction)?,
            kl: one(&s.kl)?,
            variance_mean: one(&s.variance_mean)?,
            variance_max: one(&s.variance_max)?,
            policy_nll: None,
        }))
    }
}
