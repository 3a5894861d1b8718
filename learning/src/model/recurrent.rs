//! A stack of LSTM layers (PyTorch's layout and names: `weight_ih_l{k}`, gates input, forget,
//! cell, output), run over sequences for training and step by step at rollout.

use candle_core::{IndexOp as _, Result, Tensor};
use candle_nn::VarBuilder;
use candle_nn::rnn::{LSTM, LSTMConfig, LSTMState, RNN as _};

use super::lstm_sequence::{LstmLayerWeights, runs_as_one_node};

/// A multi-layer LSTM.
#[derive(Clone, Debug)]
pub struct StackedLstm {
    layers: Vec<LSTM>,
    /// The same variables as `layers`, for the whole-window op.
    weights: Vec<LstmLayerWeights>,
    hidden: usize,
}

/// Its recurrent state: one (h, c) per layer.
pub type LstmStates = Vec<LSTMState>;

impl StackedLstm {
    /// `layers` LSTM layers of `hidden` units reading `in_dim` features.
    pub fn new(in_dim: usize, hidden: usize, layers: usize, vb: VarBuilder<'_>) -> Result<Self> {
        if layers == 0 {
            candle_core::bail!("an LSTM needs at least one layer")
        }
        let (mut lstms, mut weights) = (Vec::new(), Vec::new());
        for k in 0..layers {
            let config = LSTMConfig { layer_idx: k, ..LSTMConfig::default() };
            let input = if k == 0 { in_dim } else { hidden };
            lstms.push(candle_nn::lstm(input, hidden, config, vb.clone())?);
            // Already made by `candle_nn::lstm`: these are the same variables.
            weights.push(LstmLayerWeights::get(&vb, k, input, hidden)?);
        }
        Ok(Self { layers: lstms, weights, hidden })
    }

    /// Units per layer.
    pub fn hidden(&self) -> usize {
        self.hidden
    }

    /// The zero state for `batch` sequences (training windows and rollouts start from it).
    pub fn zero_state(&self, batch: usize) -> Result<LstmStates> {
        self.layers.iter().map(|l| l.zero_state(batch)).collect()
    }

    /// One step: `x` `[batch, in_dim]` → the top layer's output `[batch, hidden]`.
    pub fn step(&self, x: &Tensor, state: &[LSTMState]) -> Result<(Tensor, LstmStates)> {
        let mut input = x.clone();
        let mut next = Vec::with_capacity(self.layers.len());
        for (layer, s) in self.layers.iter().zip(state) {
            let out = layer.step(&input, s)?;
            input = out.h.clone();
            next.push(out);
        }
        Ok((input, next))
    }

    /// A training window `xs` `[batch, steps, in_dim]` from the zero state → the top layer's
    /// outputs `[batch, steps, hidden]`. On the CPU each layer is one node
    /// ([`LstmLayerWeights::forward_window`]); elsewhere the layers are stepped.
    pub fn forward_window(&self, xs: &Tensor) -> Result<Tensor> {
        if runs_as_one_node(xs) {
            let mut input = xs.clone();
            for layer in &self.weights {
                input = layer.forward_window(&input)?;
            }
            return Ok(input);
        }
        self.step_window(xs)
    }

    /// [`StackedLstm::forward_window`] by stepping every layer (any device).
    pub fn step_window(&self, xs: &Tensor) -> Result<Tensor> {
        let (batch, steps, _) = xs.dims3()?;
        let mut state = self.zero_state(batch)?;
        let mut outputs = Vec::with_capacity(steps);
        for t in 0..steps {
            let (out, next) = self.step(&xs.i((.., t))?, &state)?;
            outputs.push(out);
            state = next;
        }
        Tensor::stack(&outputs, 1)
    }
}
