//! The policies: observation encoder → core (none for BC, a 2-layer LSTM for BC-RNN, tiers for
//! BC-TieredRNN) → actor MLP → GMM action head (and, optionally, Bernoulli heads for the binary
//! entries). Trained on windows from the zero state; rolled out step by step with the recurrent
//! state carried and reset every horizon.

use candle_core::{D, Result, Tensor};
use candle_nn::{Linear, Module as _, VarBuilder, linear};
use rand_chacha::ChaCha8Rng;

use super::action_distribution::{ActionDistribution, BINARY_ENTRIES, BinaryActions};
use super::gmm::{GmmConfig, GmmHead};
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
    /// The action head; its `action_dim` is the whole action's.
    pub gmm: GmmConfig,
    /// How `grasp` and `reset` are modelled (absent in configs older than the choice: in the
    /// mixture).
    #[serde(default)]
    pub binary_actions: BinaryActions,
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
    binary: Option<Linear>,
}

impl Policy {
    /// A policy with weights under `vb` (`encoder`, `core`, `actor`, `gmm`, and `binary` with
    /// Bernoulli binary entries).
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
        let (gmm, binary) = match config.binary_actions {
            BinaryActions::InMixture => (config.gmm, None),
            BinaryActions::Bernoulli => {
                if config.gmm.action_dim <= BINARY_ENTRIES {
                    candle_core::bail!(
                        "an action of {} entries has no continuous ones besides the {BINARY_ENTRIES} binary",
                        config.gmm.action_dim
                    );
                }
                let continuous = GmmConfig { action_dim: config.gmm.action_dim - BINARY_ENTRIES, ..config.gmm };
                (continuous, Some(linear(actor.out_dim(), BINARY_ENTRIES, vb.pp("binary"))?))
            }
        };
        let head = GmmHead::new(actor.out_dim(), gmm, vb.pp("gmm"))?;
        Ok(Self { config: config.clone(), encoder, core, actor, head, binary })
    }

    /// Its shape.
    pub fn config(&self) -> &PolicyConfig {
        &self.config
    }

    /// The action distribution over windows: `inputs` hold `batch * steps` samples
    /// (window-major), the distribution is `[batch, steps, ...]`.
    pub fn window_distribution(
        &self,
        inputs: &[Tensor],
        batch: usize,
        steps: usize,
        train: bool,
    ) -> Result<ActionDistribution> {
        let features = self.encoder.forward(inputs, train)?;
        let features = features.reshape((batch, steps, features.dim(D::Minus1)?))?;
        let core = match &self.core {
            Core::Mlp => features,
            Core::Rnn { lstm, .. } => lstm.forward_window(&features)?,
            Core::Tiered(tiered) => tiered.forward_seq(&features)?,
        };
        self.head_forward(&core)
    }

    fn head_forward(&self, core: &Tensor) -> Result<ActionDistribution> {
        let actor = self.actor.forward(core)?;
        let binary_logits = self.binary.as_ref().map(|b| b.forward(&actor)).transpose()?;
        Ok(ActionDistribution { gmm: self.head.forward(&actor)?, binary_logits })
    }

    /// The training loss: the mean negative log-likelihood of `actions` `[batch, steps,
    /// action_dim]` over every step of every window, or its sum weighted by `weights` `[batch,
    /// steps]` (summing to one; see [`ActionDistribution::nll`]).
    pub fn loss(&self, inputs: &[Tensor], actions: &Tensor, weights: Option<&Tensor>, train: bool) -> Result<Tensor> {
        let (batch, steps, _) = actions.dims3()?;
        self.window_distribution(inputs, batch, steps, train)?.nll(actions, weights)
    }

    /// The state a rollout starts from.
    pub fn start(&self) -> Result<PolicyState> {
        Ok(match &self.core {
            Core::Mlp => PolicyState::Stateless,
            Core::Rnn { lstm, .. } => PolicyState::Rnn { states: lstm.zero_state(1)?, steps: 0 },
            Core::Tiered(tiered) => PolicyState::Tiered(tiered.zero_state(1)?),
        })
    }

    /// The action distribution for one step (`inputs` of one sample), advancing `state`.
    pub fn step_distribution(&self, inputs: &[Tensor], state: &mut PolicyState) -> Result<ActionDistribution> {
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
        self.head_forward(&core)
    }

    /// One rollout step: an action drawn from the low-noise distribution
    /// ([`ActionDistribution::sample_low_noise`]).
    pub fn act(
        &self,
        inputs: &[Tensor],
        state: &mut PolicyState,
        binary_cutoff: f32,
        rng: &mut ChaCha8Rng,
    ) -> Result<Vec<f32>> {
        self.step_distribution(inputs, state)?.sample_low_noise(self.config.gmm.low_noise_std, binary_cutoff, rng)
    }
}
