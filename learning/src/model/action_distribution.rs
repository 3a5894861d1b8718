//! The policy's distribution over one action: robomimic's GMM over every entry, or the GMM over
//! the continuous entries with the two binary ones (`grasp`, `reset`) as independent Bernoulli
//! variables read from their own logits.
//!
//! Why the second: in a mixture over all ten entries each component carries its own `grasp`,
//! so a light component that fits the arm's motion but opens the gripper is drawn now and then,
//! and over the hundreds of steps of a carry a weight of a percent drops the bowl. A Bernoulli
//! head learns the gripper's probability for itself, from the whole state rather than from
//! whichever component fits the arm, and is drawn from it (or, for the most likely action, at
//! its mode).

use candle_core::{D, DType, IndexOp as _, Result, Tensor};
use rand::Rng as _;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution as _, StandardNormal};

use super::gmm::{Gmm, softplus};

/// Trailing action entries that are binary commands read by their sign: `grasp` and `reset`.
pub const BINARY_ENTRIES: usize = momart_sim::ACTION_DIM - momart_sim::GRASP_ENTRY;
const _: () = assert!(momart_sim::RESET_ENTRY == momart_sim::GRASP_ENTRY + 1 && BINARY_ENTRIES == 2);

/// The default cutoff of [`truncated`] in [`ActionDistribution::sample_low_noise`]. Measured on
/// Table Setup from Dishwasher (`docs/learning.md`, session 21): against no cutoff, more
/// successes at 20 of 30 checkpoints, fewer at 5.
pub const DEFAULT_BINARY_CUTOFF: f32 = 0.01;

/// How the binary entries are modelled.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum BinaryActions {
    /// In the mixture, as every other entry (robomimic).
    #[default]
    InMixture,
    /// Bernoulli variables of their own: drawn from at every sampled step, at their mode for
    /// the most likely action.
    Bernoulli,
}

/// A distribution over actions for a batch (and optionally time) of inputs.
#[derive(Clone, Debug)]
pub struct ActionDistribution {
    /// The mixture: over every entry, or over all but the binary ones.
    pub gmm: Gmm,
    /// With [`BinaryActions::Bernoulli`]: the binary entries' logits `[..., BINARY_ENTRIES]`
    /// (the log-odds of the entry being > 0).
    pub binary_logits: Option<Tensor>,
}

impl ActionDistribution {
    /// The log-likelihood of `actions` `[..., action_dim]`, shape `[...]`. A binary entry counts
    /// as its sign.
    pub fn log_prob(&self, actions: &Tensor) -> Result<Tensor> {
        let Some(logits) = &self.binary_logits else { return self.gmm.log_prob(actions) };
        let continuous = actions.dim(D::Minus1)? - BINARY_ENTRIES;
        let binary = actions.narrow(D::Minus1, continuous, BINARY_ENTRIES)?;
        // log sigmoid(s * l) = -softplus(-s * l), s = +1 for a positive entry, -1 otherwise.
        let sign = ((binary.gt(0.0)?.to_dtype(logits.dtype())? * 2.0)? - 1.0)?;
        let binary_log_prob = softplus(&(sign * logits)?.neg()?)?.neg()?.sum(D::Minus1)?;
        self.gmm.log_prob(&actions.narrow(D::Minus1, 0, continuous)?)? + binary_log_prob
    }

    /// The negative log-likelihood of `actions`, the loss: its mean over every leading position,
    /// or with `weights` (of the leading shape, summing to one) their weighted sum.
    pub fn nll(&self, actions: &Tensor, weights: Option<&Tensor>) -> Result<Tensor> {
        let nll = self.log_prob(actions)?.neg()?;
        match weights {
            None => nll.mean_all(),
            Some(w) => (&nll * w.to_dtype(nll.dtype())?)?.sum_all(),
        }
    }

    /// The heaviest component of the first mixture, the first of equals.
    pub fn most_likely_component(&self) -> Result<usize> {
        let logits: Vec<f32> = self.gmm.logits.i(0)?.to_dtype(DType::F32)?.to_vec1()?;
        Ok(logits.iter().enumerate().fold(0, |best, (k, l)| if *l > logits[best] { k } else { best }))
    }

    /// The first action's mode: the heaviest component's mean, and each binary entry's more
    /// likely sign (±1).
    pub fn most_likely(&self) -> Result<Vec<f32>> {
        let mut action = self.gmm.means.i((0, self.most_likely_component()?))?.to_dtype(DType::F32)?.to_vec1()?;
        self.push_binary_modes(&mut action)?;
        Ok(action)
    }

    /// One low-noise draw for the first action (robomimic's evaluation: the component sampled
    /// from the weights, every scale `std`); binary entries of their own drawn from their
    /// probabilities, a sign less likely than `binary_cutoff` never (see [`truncated`]).
    pub fn sample_low_noise(&self, std: f64, binary_cutoff: f32, rng: &mut ChaCha8Rng) -> Result<Vec<f32>> {
        let weights: Vec<f64> =
            candle_nn::ops::softmax(&self.gmm.logits.i(0)?.to_dtype(DType::F64)?, D::Minus1)?.to_vec1()?;
        let u: f64 = rng.random();
        let mut mode = weights.len() - 1;
        let mut acc = 0.0;
        for (k, w) in weights.iter().enumerate() {
            acc += w;
            if u < acc {
                mode = k;
                break;
            }
        }
        let means: Vec<f64> = self.gmm.means.i((0, mode))?.to_dtype(DType::F64)?.to_vec1()?;
        let mut action: Vec<f32> = means
            .into_iter()
            .map(|m| {
                let noise: f64 = StandardNormal.sample(rng);
                (m + std * noise) as f32
            })
            .collect();
        if let Some(p) = self.binary_probabilities()? {
            action
                .extend(p.iter().map(|&p| if rng.random::<f32>() < truncated(p, binary_cutoff) { 1.0 } else { -1.0 }));
        }
        Ok(action)
    }

    /// The first action's probability of each binary entry being > 0, if they have their own.
    pub fn binary_probabilities(&self) -> Result<Option<Vec<f32>>> {
        let Some(logits) = &self.binary_logits else { return Ok(None) };
        Ok(Some(candle_nn::ops::sigmoid(&logits.i(0)?)?.to_dtype(DType::F32)?.to_vec1()?))
    }

    fn push_binary_modes(&self, action: &mut Vec<f32>) -> Result<()> {
        if let Some(logits) = &self.binary_logits {
            let logits: Vec<f32> = logits.i(0)?.to_dtype(DType::F32)?.to_vec1()?;
            action.extend(logits.iter().map(|&l| if l > 0.0 { 1.0 } else { -1.0 }));
        }
        Ok(())
    }
}

/// A binary entry's probability of being > 0 with either sign's tail below `cutoff` cut off:
/// truncation sampling's epsilon (Hewitt et al., 2022). Why: the network smooths a little
/// probability onto the gripper opening everywhere (about 1% a step while it lifts the bowl),
/// which over a carry's hundreds of steps drops the bowl, while every release it was taught
/// rises well above that (measured in `docs/learning.md`). The mode (a cutoff of 0.5) is too
/// much: a release whose moment the state does not pin down is spread over steps at well under
/// one half each, and never happens.
pub fn truncated(p: f32, cutoff: f32) -> f32 {
    if p < cutoff {
        0.0
    } else if 1.0 - p < cutoff {
        1.0
    } else {
        p
    }
}
