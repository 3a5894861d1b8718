//! Execution noise for the expert (DART, Laskey et al. 2017): its base and arm commands are
//! perturbed by temporally correlated Gaussian noise before they are applied. Episodes record
//! the applied action (replay needs it) and the intended one, which is the training label.
//!
//! A noise-free expert visits only its own path, so a policy cloned from it has never seen the
//! states its own small errors lead to, and drifts away. With the noise the demonstrations step
//! just off the path and show the expert correcting from there. Labelling with the applied
//! action instead would teach the noise too: it is as large as the expert's slow arm motions,
//! and being correlated from step to step it can be predicted from a recurrent policy's
//! history, which then carries on the perturbation instead of correcting it.

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};
use serde::{Deserialize, Serialize};

use crate::action::RESET_ENTRY;
use crate::error::{SimError, SimResult};

/// Entries perturbed: `v_lin, v_ang` and the six arm deltas; never grasp or reset.
const PERTURBED: usize = 8;

/// How much noise, and how slowly it changes: the arm's level, and the base's where it differs.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct ActionNoise {
    /// The arm's level, and the base's unless `base` is set (serialised as this struct's own
    /// `sigma` and `correlation`).
    #[serde(flatten)]
    pub arm: NoiseLevel,
    /// The base's own level (`v_lin`, `v_ang`), where it differs from the arm's. A learner's
    /// errors in driving (a turn at half the rate, set off early) are far larger than in its arm
    /// motions, and DART's noise should be about as large as the learner's errors.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub base: Option<NoiseLevel>,
}

/// One noise level: an AR(1) process's stationary standard deviation and step-to-step
/// correlation.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct NoiseLevel {
    /// Standard deviation of each perturbed entry, in action units (the entries span [-1, 1]).
    pub sigma: f32,
    /// Correlation of the noise from one step to the next, in [0, 1): 0 is independent per
    /// step; 0.8 keeps a perturbation for about 5 steps (a quarter second), long enough to move
    /// the robot off its path.
    pub correlation: f32,
}

impl ActionNoise {
    /// Validated noise settings, the same for the base and the arm.
    pub fn new(sigma: f32, correlation: f32) -> SimResult<Self> {
        Ok(Self { arm: NoiseLevel::checked("action noise", sigma, correlation)?, base: None })
    }

    /// The same settings with the base's own noise level.
    pub fn with_base(self, sigma: f32, correlation: f32) -> SimResult<Self> {
        Ok(Self { base: Some(NoiseLevel::checked("base noise", sigma, correlation)?), ..self })
    }

    /// The base's level: its own, else the arm's.
    pub fn base_level(&self) -> NoiseLevel {
        self.base.unwrap_or(self.arm)
    }
}

impl NoiseLevel {
    fn checked(what: &str, sigma: f32, correlation: f32) -> SimResult<Self> {
        check_level(what, sigma, correlation)?;
        Ok(Self { sigma, correlation })
    }
}

fn check_level(what: &str, sigma: f32, correlation: f32) -> SimResult<()> {
    if !(0.0..=1.0).contains(&sigma) {
        return Err(SimError::InvalidSetting(format!(
            "{what} sigma {sigma} is outside [0, 1] (action entries span [-1, 1])"
        )));
    }
    if !(0.0..1.0).contains(&correlation) {
        return Err(SimError::InvalidSetting(format!("{what} correlation {correlation} is outside [0, 1)")));
    }
    Ok(())
}

/// The noise of one episode: an AR(1) process per perturbed entry, with stationary standard
/// deviation `sigma`, seeded by the episode's seed.
pub(crate) struct NoiseProcess {
    noise: ActionNoise,
    rng: ChaCha8Rng,
    value: [f32; PERTURBED],
}

impl NoiseProcess {
    pub(crate) fn new(noise: ActionNoise, seed: u64) -> Self {
        Self { noise, rng: ChaCha8Rng::seed_from_u64(seed ^ 0x0da2_7e5e_ed00), value: [0.0; PERTURBED] }
    }

    /// Adds this step's noise to `raw`: to the base while it drives forward or back, to the arm
    /// while it reaches (a delta commanded, no reset). A base turning in place or standing, and an
    /// arm held or being reset, are left alone: noise on a command let go of would move the robot
    /// where the demonstrator meant it to stay (the arm drifted through every drive and reaches
    /// then stalled), and a reset overrides the deltas anyway.
    pub(crate) fn perturb(&mut self, raw: &mut [f32; 10]) {
        let base = self.noise.base_level();
        let driving = raw[0] != 0.0;
        let reaching = raw[2..8].iter().any(|v| *v != 0.0) && raw[RESET_ENTRY] <= 0.0;
        for (index, (value, entry)) in self.value.iter_mut().zip(raw.iter_mut()).enumerate() {
            let (sigma, rho, moving) = if index < 2 {
                (base.sigma, base.correlation, driving)
            } else {
                (self.noise.arm.sigma, self.noise.arm.correlation, reaching)
            };
            let normal: f32 = StandardNormal.sample(&mut self.rng);
            *value = rho * *value + sigma * (1.0 - rho * rho).sqrt() * normal;
            if moving {
                *entry += *value;
            }
        }
    }
}
