//! robomimic's GMM action head: a mixture of diagonal Gaussians whose means are `tanh`ed into
//! the action range, whose scales are `softplus` plus a minimum, weighted by softmax logits.
//! Training minimises the negative log-likelihood of the demonstrated action.

use candle_core::{D, Result, Tensor};
use candle_nn::{Linear, Module as _, VarBuilder, linear};

/// The head's sizes.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct GmmConfig {
    /// Mixture components (robomimic: 5).
    pub modes: usize,
    /// Action dimensions (10).
    pub action_dim: usize,
    /// Smallest standard deviation (robomimic: 0.01).
    pub min_std: f64,
    /// The standard deviation of every component at low-noise evaluation (robomimic: 1e-4).
    pub low_noise_std: f64,
}

impl Default for GmmConfig {
    fn default() -> Self {
        Self { modes: 5, action_dim: momart_sim::ACTION_DIM, min_std: 0.01, low_noise_std: 1e-4 }
    }
}

/// The three linear heads.
#[derive(Clone, Debug)]
pub struct GmmHead {
    config: GmmConfig,
    means: Linear,
    scales: Linear,
    logits: Linear,
}

/// A mixture, for a batch (and optionally time) of inputs: `means` and `scales` `[..., modes,
/// action_dim]`, `logits` `[..., modes]`.
#[derive(Clone, Debug)]
pub struct Gmm {
    /// Component means, in (-1, 1).
    pub means: Tensor,
    /// Component standard deviations.
    pub scales: Tensor,
    /// Unnormalised mixture weights.
    pub logits: Tensor,
}

/// `log(1 + exp(x))` without overflow.
pub fn softplus(x: &Tensor) -> Result<Tensor> {
    x.relu()? + (x.abs()?.neg()?.exp()? + 1.0)?.log()?
}

impl GmmHead {
    /// A head reading `in_dim` features; its weights are `means`, `scales`, `logits` under `vb`.
    pub fn new(in_dim: usize, config: GmmConfig, vb: VarBuilder<'_>) -> Result<Self> {
        let (m, a) = (config.modes, config.action_dim);
        Ok(Self {
            config,
            means: linear(in_dim, m * a, vb.pp("means"))?,
            scales: linear(in_dim, m * a, vb.pp("scales"))?,
            logits: linear(in_dim, m, vb.pp("logits"))?,
        })
    }

    /// The mixture for `features` `[..., in_dim]`.
    pub fn forward(&self, features: &Tensor) -> Result<Gmm> {
        let lead = features.dims()[..features.rank() - 1].to_vec();
        let (m, a) = (self.config.modes, self.config.action_dim);
        let shape = |last: &[usize]| [lead.as_slice(), last].concat();
        let means = self.means.forward(features)?.reshape(shape(&[m, a]))?;
        let scales = self.scales.forward(features)?.reshape(shape(&[m, a]))?;
        let logits = self.logits.forward(features)?;
        Gmm::from_raw(&means, &scales, &logits, self.config.min_std)
    }

    /// Its sizes.
    pub fn config(&self) -> GmmConfig {
        self.config
    }
}

impl Gmm {
    /// The mixture from raw head outputs: `tanh` means, `softplus + min_std` scales.
    pub fn from_raw(raw_means: &Tensor, raw_scales: &Tensor, logits: &Tensor, min_std: f64) -> Result<Self> {
        Ok(Self { means: raw_means.tanh()?, scales: (softplus(raw_scales)? + min_std)?, logits: logits.clone() })
    }

    /// The log-likelihood of `actions` `[..., action_dim]`, shape `[...]`.
    pub fn log_prob(&self, actions: &Tensor) -> Result<Tensor> {
        let x = actions.unsqueeze(D::Minus2)?;
        let z = x.broadcast_sub(&self.means)?.broadcast_div(&self.scales)?;
        let half_log_two_pi = 0.5 * (2.0 * std::f64::consts::PI).ln();
        let per_dim = ((z.sqr()? * -0.5)? - self.scales.log()?)?;
        let component = (per_dim.sum(D::Minus1)? - half_log_two_pi * self.means.dim(D::Minus1)? as f64)?;
        let log_weights = candle_nn::ops::log_softmax(&self.logits, D::Minus1)?;
        (log_weights + component)?.log_sum_exp(D::Minus1)
    }

    /// The mean negative log-likelihood of `actions` over every leading position: the loss.
    pub fn nll(&self, actions: &Tensor) -> Result<Tensor> {
        self.log_prob(actions)?.neg()?.mean_all()
    }

    /// The same mixture with every scale set to `std` (low-noise evaluation).
    pub fn with_scales(&self, std: f64) -> Result<Self> {
        Ok(Self { scales: (self.scales.ones_like()? * std)?, ..self.clone() })
    }
}
