//! The paper's error detector (section 4.3, appendix A.2): a conditional VAE over detector
//! states. The encoder E(s_g, s) gives a diagonal Gaussian over a latent z; the decoder D(z, s)
//! reconstructs the goal state s_g, the state `horizon` steps after s; the prior over z is a
//! mixture of Gaussians whose components an MLP computes from s. Loss: reconstruction MSE + KL
//! weight x the KL estimate.
//!
//! At rollout it looks backwards: s is the state `horizon` steps ago, s_g the current one, and
//! the reconstruction error says how plausible the present is as a future of that past. Scoring
//! decodes the posterior's mean (no sample), so a rollout's signal is deterministic.

use candle_core::{D, Result, Tensor};
use candle_nn::{Linear, Module as _, VarBuilder, linear};

use super::detector_state::DetectorStateConfig;
use super::latent_mixture::{DiagonalGaussian, GaussianMixture, kl_estimate};
use super::mlp::Mlp;
use super::parameters::Parameters;

/// The log-variance of the posterior in fresh weights (sigma 0.05). Why: started at the default
/// (about 0, sigma 1) the sample's noise drowned the latent's mean, the decoder learnt to ignore
/// z, and the KL fell to zero within 8 epochs: the posterior carried nothing about the goal, and
/// the "reconstruction" was a prediction of the future from the present (docs/error-detection.md).
pub const INITIAL_POSTERIOR_LOGVAR: f32 = -6.0;

/// The detector's shape.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct DetectorConfig {
    /// What a state is.
    pub state: DetectorStateConfig,
    /// Steps between a state and its goal (H).
    pub horizon: usize,
    /// The network's sizes.
    pub network: DetectorNetworkConfig,
}

/// The sizes of the detector's networks (the paper's appendix table); also the `[model]` table
/// of a detector training config.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DetectorNetworkConfig {
    /// Width of z (paper: 16).
    pub latent_dim: usize,
    /// Components of the prior (paper: 10).
    pub prior_modes: usize,
    /// Encoder MLP widths (paper: 300, 400).
    pub encoder: Vec<usize>,
    /// Decoder MLP widths (paper: 300, 400).
    pub decoder: Vec<usize>,
    /// Prior MLP widths (paper: 128, 128).
    pub prior: Vec<usize>,
    /// Weight of the KL term in the loss (paper: 1e-5).
    pub kl_weight: f64,
}

/// The loss of a batch and its parts (scalars).
#[derive(Clone, Debug)]
pub struct CvaeLoss {
    /// reconstruction + kl_weight * kl: what is minimised.
    pub total: Tensor,
    /// Mean squared error of the reconstructed goal.
    pub reconstruction: Tensor,
    /// Mean KL estimate.
    pub kl: Tensor,
}

/// The error signals of a batch of (state, goal) pairs, each `[n]`: the paper's reconstruction
/// error and the appendix's alternatives.
#[derive(Clone, Debug)]
pub struct DetectorSignals {
    /// Mean squared error of the goal decoded from the posterior's mean.
    pub reconstruction: Tensor,
    /// The KL estimate at the posterior's mean.
    pub kl: Tensor,
    /// Mean of the encoder's variances.
    pub variance_mean: Tensor,
    /// Largest of the encoder's variances.
    pub variance_max: Tensor,
}

/// The network.
#[derive(Clone, Debug)]
pub struct Cvae {
    config: DetectorConfig,
    encoder: Mlp,
    encoder_out: Linear,
    decoder: Mlp,
    decoder_out: Linear,
    prior: Mlp,
    prior_out: Linear,
}

impl Cvae {
    /// A detector with weights under `vb` (`encoder`, `decoder`, `prior` and their `*_out`).
    pub fn new(config: &DetectorConfig, vb: VarBuilder<'_>) -> Result<Self> {
        config.state.check().map_err(candle_core::Error::msg)?;
        let n = &config.network;
        let (dim, latent, modes) = (config.state.dim(), n.latent_dim, n.prior_modes);
        let encoder = Mlp::new(2 * dim, &n.encoder, vb.pp("encoder"))?;
        let encoder_out = linear(encoder.out_dim(), 2 * latent, vb.pp("encoder_out"))?;
        let decoder = Mlp::new(latent + dim, &n.decoder, vb.pp("decoder"))?;
        let decoder_out = linear(decoder.out_dim(), dim, vb.pp("decoder_out"))?;
        let prior = Mlp::new(dim, &n.prior, vb.pp("prior"))?;
        let prior_out = linear(prior.out_dim(), modes * (2 * latent + 1), vb.pp("prior_out"))?;
        Ok(Self { config: config.clone(), encoder, encoder_out, decoder, decoder_out, prior, prior_out })
    }

    /// Sets the posterior's log-variance bias in `params`, the fresh weights this detector was
    /// built from, to [`INITIAL_POSTERIOR_LOGVAR`]; its mean's bias stays as drawn. A run that
    /// resumes or starts from a checkpoint loads over it.
    pub fn start_posterior_narrow(&self, params: &Parameters) -> Result<()> {
        let latent = self.config.network.latent_dim;
        let Some((_, bias)) = params.vars().into_iter().find(|(name, _)| name == "encoder_out.bias") else {
            candle_core::bail!("the detector's weights have no encoder_out.bias")
        };
        let logvar = Tensor::full(INITIAL_POSTERIOR_LOGVAR, latent, bias.device())?.to_dtype(bias.dtype())?;
        bias.set(&Tensor::cat(&[&bias.as_tensor().narrow(0, 0, latent)?, &logvar], 0)?)
    }

    /// Its shape.
    pub fn config(&self) -> &DetectorConfig {
        &self.config
    }

    /// The posterior q(z | s_g, s) for `goal` and `state` `[n, dim]`.
    pub fn posterior(&self, goal: &Tensor, state: &Tensor) -> Result<DiagonalGaussian> {
        let out = self.encoder_out.forward(&self.encoder.forward(&Tensor::cat(&[goal, state], 1)?)?)?;
        let latent = self.config.network.latent_dim;
        Ok(DiagonalGaussian { mean: out.narrow(1, 0, latent)?, logvar: out.narrow(1, latent, latent)? })
    }

    /// The prior p(z | s).
    pub fn prior(&self, state: &Tensor) -> Result<GaussianMixture> {
        let n = state.dim(0)?;
        let (latent, modes) = (self.config.network.latent_dim, self.config.network.prior_modes);
        let out = self.prior_out.forward(&self.prior.forward(state)?)?;
        let params = modes * latent;
        Ok(GaussianMixture {
            means: out.narrow(1, 0, params)?.reshape((n, modes, latent))?,
            logvars: out.narrow(1, params, params)?.reshape((n, modes, latent))?,
            logits: out.narrow(1, 2 * params, modes)?,
        })
    }

    /// The goal decoded from `z` given `state`, in (0, 1). Not the state plus a decoded change:
    /// that residual form learnt to copy the state, and copying scores a perturbed episode's
    /// states as well as expert ones (on the test's exercise episodes 0.018 against 0.015; the
    /// goal decoded whole: 0.05 against 0.023).
    pub fn decode(&self, z: &Tensor, state: &Tensor) -> Result<Tensor> {
        let raw = self.decoder_out.forward(&self.decoder.forward(&Tensor::cat(&[z, state], 1)?)?)?;
        // candle_nn's sigmoid: built from exp and recip, its gradient is 0 x inf = NaN where a
        // pixel's logit is very negative.
        candle_nn::ops::sigmoid(&raw)
    }

    /// The training loss for `state`, `goal` `[n, dim]`; `noise` `[n, latent]` standard normal
    /// draws for the reparameterised sample.
    pub fn loss(&self, state: &Tensor, goal: &Tensor, noise: &Tensor) -> Result<CvaeLoss> {
        let posterior = self.posterior(goal, state)?;
        let z = posterior.sample(noise)?;
        let reconstruction = (self.decode(&z, state)? - goal)?.sqr()?.mean_all()?;
        let kl = kl_estimate(&posterior, &self.prior(state)?, &z)?.mean_all()?;
        let total = (&reconstruction + (&kl * self.config.network.kl_weight)?)?;
        Ok(CvaeLoss { total, reconstruction, kl })
    }

    /// Per pair, the error of `goal` decoded from the posterior's mean when the encoder is shown
    /// `shown` in its place. Shown another pair's goal, it is what the detector would score if
    /// its decoder ignored the latent: the same as with the pair's own goal once the posterior
    /// has collapsed onto the prior (docs/error-detection.md).
    pub fn reconstruction_given(&self, state: &Tensor, goal: &Tensor, shown: &Tensor) -> Result<Tensor> {
        let z = self.posterior(shown, state)?.mean;
        (self.decode(&z, state)? - goal)?.sqr()?.mean(D::Minus1)
    }

    /// The error signals for `goal` as a future of `state`.
    pub fn signals(&self, state: &Tensor, goal: &Tensor) -> Result<DetectorSignals> {
        let posterior = self.posterior(goal, state)?;
        let z = &posterior.mean;
        let reconstruction = (self.decode(z, state)? - goal)?.sqr()?.mean(D::Minus1)?;
        let kl = kl_estimate(&posterior, &self.prior(state)?, z)?;
        let variance = posterior.variance()?;
        Ok(DetectorSignals {
            reconstruction,
            kl,
            variance_mean: variance.mean(D::Minus1)?,
            variance_max: variance.max(D::Minus1)?,
        })
    }
}
