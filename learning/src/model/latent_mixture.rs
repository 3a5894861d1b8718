//! Densities of the detector's latent space: the encoder's diagonal Gaussian, the learned
//! mixture-of-Gaussians prior, and the KL term between them. A mixture prior has no closed-form
//! KL, so it is estimated at the same reparameterised sample that is decoded (robomimic's
//! estimate): log q(z) - log p(z). Log-variances are clamped to robomimic's [-8, 30] first.

use candle_core::{D, Result, Tensor};

/// Log-variances are clamped into this range before densities are taken.
pub const LOGVAR_RANGE: (f64, f64) = (-8.0, 30.0);

/// A diagonal Gaussian per sample: `mean` and `logvar` `[n, latent]`.
#[derive(Clone, Debug)]
pub struct DiagonalGaussian {
    /// Means.
    pub mean: Tensor,
    /// Log-variances (unclamped, as the network gives them).
    pub logvar: Tensor,
}

/// A mixture of diagonal Gaussians per sample: `means`, `logvars` `[n, modes, latent]`,
/// `logits` `[n, modes]`.
#[derive(Clone, Debug)]
pub struct GaussianMixture {
    /// Component means.
    pub means: Tensor,
    /// Component log-variances.
    pub logvars: Tensor,
    /// Unnormalised weights.
    pub logits: Tensor,
}

/// log N(z; mean, exp(logvar)) summed over the last dimension.
fn log_density(z: &Tensor, mean: &Tensor, logvar: &Tensor) -> Result<Tensor> {
    let logvar = logvar.clamp(LOGVAR_RANGE.0, LOGVAR_RANGE.1)?;
    let log_two_pi = (2.0 * std::f64::consts::PI).ln();
    let squared = (z.broadcast_sub(mean)?.sqr()? / logvar.exp()?)?;
    ((squared + logvar)? + log_two_pi)?.sum(D::Minus1)? * -0.5
}

impl DiagonalGaussian {
    /// log q(z) for `z` `[n, latent]`: `[n]`.
    pub fn log_density(&self, z: &Tensor) -> Result<Tensor> {
        log_density(z, &self.mean, &self.logvar)
    }

    /// The reparameterised sample mean + sigma * `noise` (`noise` standard normal, `[n, latent]`).
    pub fn sample(&self, noise: &Tensor) -> Result<Tensor> {
        let std = (self.logvar.clamp(LOGVAR_RANGE.0, LOGVAR_RANGE.1)? * 0.5)?.exp()?;
        &self.mean + (std * noise)?
    }

    /// The variances, clamped as the densities take them.
    pub fn variance(&self) -> Result<Tensor> {
        self.logvar.clamp(LOGVAR_RANGE.0, LOGVAR_RANGE.1)?.exp()
    }
}

impl GaussianMixture {
    /// log p(z) = logsumexp_k (log w_k + log N(z; mean_k, var_k)) for `z` `[n, latent]`: `[n]`.
    pub fn log_density(&self, z: &Tensor) -> Result<Tensor> {
        let components = log_density(&z.unsqueeze(1)?, &self.means, &self.logvars)?;
        let log_weights = candle_nn::ops::log_softmax(&self.logits, D::Minus1)?;
        (log_weights + components)?.log_sum_exp(D::Minus1)
    }
}

/// The per-sample KL estimate log q(z) - log p(z) at `z`: `[n]`.
pub fn kl_estimate(posterior: &DiagonalGaussian, prior: &GaussianMixture, z: &Tensor) -> Result<Tensor> {
    posterior.log_density(z)? - prior.log_density(z)?
}
