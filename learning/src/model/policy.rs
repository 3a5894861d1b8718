//! The policies: observation encoder → core (none for BC, a 2-layer LSTM for BC-RNN, tiers for
//! BC-TieredRNN) → actor MLP → GMM action head. Trained on windows from the zero state; rolled
//! out step by step with the recurrent state carried and reset every horizon.

use candle_core::{D, IndexOp as _, Result, Tensor};
use candle_nn::VarBuilder;
use rand::Rng as _;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution as _, StandardNormal};

use super::gmm::{Gmm, GmmConfig, GmmHead};
use super::mlp::Mlp;
use super::observation_encoder::{ObservationEncoder, ObservationEncoderConfig};
use super::recurrent::{LstmStates, StackedLstm};
use super::tiered_rnn::{TieredRnn, TieredRnnConfig, TieredState};

/// What sits between the encoder and the actor.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(tag = "kind", rename_all = "kebab-case")]
pub enum CoreConfig {
    /// Nothing: BC, one step at a time.
    Mlp,
    /// BC-RNN: stacked LSTMs.
    Rnn {
        /// Units per layer (paper: 1200).
        hidden: usize,
        /// Layers (2).
        layers: usize,
        /// Rollout steps between resets of the state (50).
        horizon: usize,
    },
    /// BC-TieredRNN.
    TieredRnn(TieredRnnConfig),
}

/// A whole policy's shape.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct PolicyConfig {
    /// Observation keys and their encoders.
    pub observations: ObservationEncoderConfig,
    /// The core.
    pub core: CoreConfig,
    /// Actor MLP widths (paper: 300, 400).
    pub actor: Vec<usize>,
    /// The action head.
    pub gmm: GmmConfig,
}

#[derive(Clone, Debug)]
enum Core {
    Mlp,
    Rnn { lstm: StackedLstm, horizon: usize },
    Tiered(TieredRnn),
}

/// A policy's recurrent state during a rollout.
#[derive(Clone, Debug)]
pub enum PolicyState {
    /// BC has none.
    Stateless,
    /// BC-RNN's LSTM states and the steps since their reset.
    Rnn {
        /// Per layer.
        states: LstmStates,
        /// Steps since the last reset.
        steps: usize,
    },
    /// BC-TieredRNN's tiers.
    Tiered(TieredState),
}

/// The network.
#[derive(Clone, Debug)]
pub struct Policy {
    config: PolicyConfig,
    encoder: ObservationEncoder,
    core: Core,
    actor: Mlp,
    head: GmmHead,
}

impl Policy {
    /// A policy with weights under `vb` (`encoder`, `core`, `actor`, `gmm`).
    pub fn new(config: &PolicyConfig, vb: VarBuilder<'_>) -> Result<Self> {
        let encoder = ObservationEncoder::new(&config.observations, vb.pp("encoder"))?;
        let features = encoder.out_dim();
        let (core, core_dim) = match &config.core {
            CoreConfig::Mlp => (Core::Mlp, features),
            &CoreConfig::Rnn { hidden, layers, horizon } => {
                let lstm = StackedLstm::new(features, hidden, layers, vb.pp("core"))?;
                (Core::Rnn { lstm, horizon }, hidden)
            }
            CoreConfig::TieredRnn(tiers) => {
                let tiered = TieredRnn::new(features, tiers, vb.pp("core"))?;
                let out = tiered.out_dim();
                (Core::Tiered(tiered), out)
            }
        };
        let actor = Mlp::new(core_dim, &config.actor, vb.pp("actor"))?;
        let head = GmmHead::new(actor.out_dim(), config.gmm, vb.pp("gmm"))?;
        Ok(Self { config: config.clone(), encoder, core, actor, head })
    }

    /// Its shape.
    pub fn config(&self) -> &PolicyConfig {
        &self.config
    }

    /// The action mixture over windows: `inputs` hold `batch * steps` samples (window-major),
    /// the mixture is `[batch, steps, ...]`.
    pub fn window_gmm(&self, inputs: &[Tensor], batch: usize, steps: usize, train: bool) -> Result<Gmm> {
        let features = self.encoder.forward(inputs, train)?;
        let features = features.reshape((batch, steps, features.dim(D::Minus1)?))?;
        let core = match &self.core {
            Core::Mlp => features,
            Core::Rnn { lstm, .. } => lstm.forward_window(&features)?,
            Core::Tiered(tiered) => tiered.forward_seq(&features)?,
        };
        self.head.forward(&self.actor.forward(&core)?)
    }

    /// The training loss: the mean negative log-likelihood of `actions` `[batch, steps,
    /// action_dim]` over every step of every window.
    pub fn loss(&self, inputs: &[Tensor], actions: &Tensor, train: bool) -> Result<Tensor> {
        let (batch, steps, _) = actions.dims3()?;
        self.window_gmm(inputs, batch, steps, train)?.nll(actions)
    }

    /// The state a rollout starts from.
    pub fn start(&self) -> Result<PolicyState> {
        Ok(match &self.core {
            Core::Mlp => PolicyState::Stateless,
            Core::Rnn { lstm, .. } => PolicyState::Rnn { states: lstm.zero_state(1)?, steps: 0 },
            Core::Tiered(tiered) => PolicyState::Tiered(tiered.zero_state(1)?),
        })
    }

    /// The action mixture for one step (`inputs` of one sample), advancing `state`.
    pub fn step_gmm(&self, inputs: &[Tensor], state: &mut PolicyState) -> Result<Gmm> {
        let features = self.encoder.forward(inputs, false)?;
        let core = match (&self.core, state) {
            (Core::Mlp, PolicyState::Stateless) => features,
            (Core::Rnn { lstm, horizon }, PolicyState::Rnn { states, steps }) => {
                if *steps == *horizon {
                    *states = lstm.zero_state(1)?;
                    *steps = 0;
                }
                let (out, next) = lstm.step(&features, states)?;
                *states = next;
                *steps += 1;
                out
            }
            (Core::Tiered(tiered), PolicyState::Tiered(s)) => tiered.step(&features, s, true)?,
            _ => candle_core::bail!("the rollout state is not this policy's"),
        };
        self.head.forward(&self.actor.forward(&core)?)
    }

    /// One rollout step: an action drawn from the low-noise mixture (robomimic's evaluation: the
    /// mode sampled from the weights, every scale set to the low-noise one).
    pub fn act(&self, inputs: &[Tensor], state: &mut PolicyState, rng: &mut ChaCha8Rng) -> Result<Vec<f32>> {
        let gmm = self.step_gmm(inputs, state)?;
        sample_low_noise(&gmm, self.config.gmm.low_noise_std, rng)
    }
}

/// The heaviest component of the first mixture of `gmm` (`[1, modes, action_dim]`), the first
/// of equals.
pub fn most_likely_component(gmm: &Gmm) -> Result<usize> {
    let logits: Vec<f32> = gmm.logits.i(0)?.to_vec1()?;
    Ok(logits.iter().enumerate().fold(0, |best, (k, l)| if *l > logits[best] { k } else { best }))
}

/// The mean of the heaviest component of the first mixture of `gmm`.
pub fn most_likely_mode(gmm: &Gmm) -> Result<Vec<f32>> {
    gmm.means.i((0, most_likely_component(gmm)?))?.to_vec1()
}

/// One draw from the first mixture of `gmm` (`[1, modes, action_dim]`) with every scale `std`.
pub fn sample_low_noise(gmm: &Gmm, std: f64, rng: &mut ChaCha8Rng) -> Result<Vec<f32>> {
    let weights: Vec<f64> =
        candle_nn::ops::softmax(&gmm.logits.i(0)?.to_dtype(candle_core::DType::F64)?, D::Minus1)?.to_vec1()?;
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
    let means: Vec<f64> = gmm.means.i((0, mode))?.to_dtype(candle_core::DType::F64)?.to_vec1()?;
    Ok(means
        .into_iter()
        .map(|m| {
            let noise: f64 = StandardNormal.sample(rng);
            (m + std * noise) as f32
        })
        .collect())
}
