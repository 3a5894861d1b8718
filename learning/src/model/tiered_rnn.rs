//! The paper's TieredRNN (section 4.2): tiers of LSTMs with their own periods. At step `t` (from
//! the last reset) tier `i` updates only when `t` is a multiple of its period, reading the step's
//! features and the `z` vector last emitted by the tier above it (the next slower one); it then
//! emits its own `z` for the tier below. The fastest tier's output is the network's. A tier is a
//! stack of LSTM layers, as the BC-RNN's LSTM is.

use candle_core::{D, Result, Tensor};
use candle_nn::{Linear, Module as _, VarBuilder, linear};

use super::lstm_sequence::runs_as_one_node;
use super::recurrent::{LstmStates, StackedLstm};

/// One tier.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct TierConfig {
    /// LSTM units per layer (paper: 1000 for the fastest tier, 400 for the slow one).
    pub hidden: usize,
    /// Stacked LSTM layers. The paper does not say; 2, robomimic's BC-RNN's, is what keeps its
    /// TieredRNN's LSTM weights "roughly" its BC-RNN's count (about 16 M against 19 M; one layer a tier
    /// would be 7 M). Configs written before tiers had layers have one.
    #[serde(default = "one_layer")]
    pub layers: usize,
    /// Steps between updates (paper: 1 and 10).
    pub period: usize,
    /// Updates after which the tier's state is reset at rollout (paper: 50 and 5).
    pub horizon: usize,
}

/// The tiers, fastest first, and the width of the `z` vectors between them (paper: 32).
#[derive(Clone, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct TieredRnnConfig {
    /// Tiers with increasing periods.
    pub tiers: Vec<TierConfig>,
    /// Width of each `z`.
    pub z_dim: usize,
}

impl TieredRnnConfig {
    /// The paper's: periods 1 and 10, horizons 50 and 5, 1000 and 400 units, `z` of 32.
    pub fn paper() -> Self {
        Self {
            tiers: vec![
                TierConfig { hidden: 1000, layers: 2, period: 1, horizon: 50 },
                TierConfig { hidden: 400, layers: 2, period: 10, horizon: 5 },
            ],
            z_dim: 32,
        }
    }
}

fn one_layer() -> usize {
    1
}

#[derive(Clone, Debug)]
struct Tier {
    lstm: StackedLstm,
    /// To the tier below; none for the fastest tier.
    z: Option<Linear>,
    config: TierConfig,
}

/// The network.
#[derive(Clone, Debug)]
pub struct TieredRnn {
    tiers: Vec<Tier>,
}

/// The recurrent state of each tier, its last `z`, and the steps since the last reset.
#[derive(Clone, Debug)]
pub struct TieredState {
    states: Vec<LstmStates>,
    zs: Vec<Option<Tensor>>,
    updates: Vec<usize>,
    step: usize,
}

impl TieredRnn {
    /// Tiers reading `in_dim` features, weights under `vb` (`tier{i}.lstm`, `tier{i}.z`).
    pub fn new(in_dim: usize, config: &TieredRnnConfig, vb: VarBuilder<'_>) -> Result<Self> {
        if config.tiers.is_empty() {
            candle_core::bail!("a TieredRNN needs at least one tier")
        }
        if config.tiers.windows(2).any(|w| w[0].period >= w[1].period) || config.tiers[0].period == 0 {
            candle_core::bail!("tier periods must increase from the first tier, which updates every step or less often")
        }
        let top = config.tiers.len() - 1;
        let tiers = config
            .tiers
            .iter()
            .enumerate()
            .map(|(i, &tier)| {
                let vb = vb.pp(format!("tier{i}"));
                let input = in_dim + if i < top { config.z_dim } else { 0 };
                let lstm = StackedLstm::new(input, tier.hidden, tier.layers, vb.pp("lstm"))?;
                let z = if i > 0 { Some(linear(tier.hidden, config.z_dim, vb.pp("z"))?) } else { None };
                Ok(Tier { lstm, z, config: tier })
            })
            .collect::<Result<_>>()?;
        Ok(Self { tiers })
    }

    /// Width of the output (the fastest tier's units).
    pub fn out_dim(&self) -> usize {
        self.tiers[0].config.hidden
    }

    /// The state every window and rollout starts from.
    pub fn zero_state(&self, batch: usize) -> Result<TieredState> {
        Ok(TieredState {
            states: self.tiers.iter().map(|t| t.lstm.zero_state(batch)).collect::<Result<_>>()?,
            zs: vec![None; self.tiers.len()],
            updates: vec![0; self.tiers.len()],
            step: 0,
        })
    }

    /// One step of features `[batch, in_dim]` → `[batch, out_dim]`. With `reset_on_horizon`
    /// (rollouts), a tier whose state has made `horizon` updates starts again from zero.
    pub fn step(&self, features: &Tensor, state: &mut TieredState, reset_on_horizon: bool) -> Result<Tensor> {
        let batch = features.dim(0)?;
        for (i, tier) in self.tiers.iter().enumerate().rev() {
            if !state.step.is_multiple_of(tier.config.period) {
                continue;
            }
            if reset_on_horizon && state.updates[i] == tier.config.horizon {
                state.states[i] = tier.lstm.zero_state(batch)?;
                state.updates[i] = 0;
            }
            let input = match state.zs.get(i + 1).and_then(|z| z.as_ref()) {
                Some(z) => Tensor::cat(&[features, z], D::Minus1)?,
                None => features.clone(),
            };
            let (output, next) = tier.lstm.step(&input, &state.states[i])?;
            state.states[i] = next;
            state.updates[i] += 1;
            if let Some(z) = &tier.z {
                state.zs[i] = Some(z.forward(&output)?);
            }
        }
        state.step += 1;
        // The fastest tier's top layer, held between its updates.
        match state.states[0].last() {
            Some(top) => Ok(top.h().clone()),
            None => candle_core::bail!("a tier without layers"),
        }
    }

    /// A window of features `[batch, steps, in_dim]` from the zero state → `[batch, steps,
    /// out_dim]`. On the CPU each tier's layers are one node each over the steps it updates at
    /// ([`StackedLstm::forward_window`]): a tier reads only the features and the tier above it, so the
    /// slowest runs first and each `z` is held for the tier below until its next update.
    /// Elsewhere the tiers are stepped.
    pub fn forward_seq(&self, features: &Tensor) -> Result<Tensor> {
        if !runs_as_one_node(features) {
            return self.step_window(features);
        }
        let steps = features.dim(1)?;
        let device = features.device();
        // Indices into a tier's updates of the last one at or before each of `at`.
        let last_update =
            |at: &[u32], period: usize| Tensor::new(at.iter().map(|&t| t / period as u32).collect::<Vec<_>>(), device);
        let mut above: Option<(Tensor, usize)> = None;
        for tier in self.tiers.iter().rev() {
            let period = tier.config.period;
            let updates: Vec<u32> = (0..steps as u32).step_by(period).collect();
            let mut input = features.index_select(&Tensor::new(updates.as_slice(), device)?, 1)?;
            if let Some((z, above_period)) = &above {
                input = Tensor::cat(&[&input, &z.index_select(&last_update(&updates, *above_period)?, 1)?], D::Minus1)?;
            }
            let hidden = tier.lstm.forward_window(&input)?;
            match &tier.z {
                Some(z) => above = Some((z.forward(&hidden)?, period)),
                // The fastest tier, last: its output held between its updates.
                None if period == 1 => return Ok(hidden),
                None => {
                    let every: Vec<u32> = (0..steps as u32).collect();
                    return hidden.index_select(&last_update(&every, period)?, 1);
                }
            }
        }
        candle_core::bail!("a TieredRNN without a fastest tier")
    }

    /// [`TieredRnn::forward_seq`] by stepping every tier (any device).
    pub fn step_window(&self, features: &Tensor) -> Result<Tensor> {
        let (batch, steps, _) = features.dims3()?;
        let mut state = self.zero_state(batch)?;
        let outputs = (0..steps)
            .map(|t| self.step(&features.narrow(1, t, 1)?.squeeze(1)?, &mut state, false))
            .collect::<Result<Vec<_>>>()?;
        Tensor::stack(&outputs, 1)
    }
}
