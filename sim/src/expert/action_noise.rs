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

use crate::error::{SimError, SimResult};

/// Entries perturbed: `v_lin, v_ang` and the six arm deltas; never grasp or reset.
const PERTURBED: usize = 8;

/// How much noise, and how slowly it changes.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct ActionNoise {
    /// Standard deviation of each perturbed entry, in action units (the entries span [-1, 1]).
    pub sigma: f32,
    /// Correlation of the noise from one step to the next, in [0, 1): 0 is independent per
    /// step; 0.8 keeps a perturbation for about 5 steps (a quarter second), long enough to move
    /// the robot off its path.
    pub correlation: f32,
}

impl ActionNoise {
    /// Validated noise settings.
    pub fn new(sigma: f32, correlation: f32) -> SimResult<Self> {
        if !(0.0..=1.0).contains(&sigma) {
            return Err(SimError::InvalidSetting(format!(
                "action noise sigma {sigma} is outside [0, 1] (action entries span [-1, 1])"
            )));
        }
        if !(0.0..1.0).contains(&correlation) {
            return Err(SimError::InvalidSetting(format!("action noise correlation {correlation} is outside [0, 1)")));
        }
        Ok(Self { sigma, correlation })
    }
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

    /// Adds this step's noise to `raw`.
    pub(crate) fn perturb(&mut self, raw: &mut [f32; 10]) {
        let ActionNoise { sigma, correlation: rho } = self.noise;
        let innovation = sigma * (1.0 - rho * rho).sqrt();
        for (value, entry) in self.value.iter_mut().zip(raw.iter_mut()) {
            let normal: f32 = StandardNormal.sample(&mut self.rng);
            *value = rho * *value + innovation * normal;
            *entry += *value;
        }
    }
}
