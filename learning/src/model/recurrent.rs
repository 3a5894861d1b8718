//! A stack of LSTM layers (PyTorch's layout and names: `weight_ih_l{k}`, gates input, forget,
//! cell, output), run over sequences for training and step by step at rollout.

use candle_core::{IndexOp as _, Result, Tensor};
use candle_nn::VarBuilder;
use candle_nn::rnn::{LSTM, LSTMConfig, LSTMState, RNN as _};

/// A multi-layer LSTM.
#[derive(Clone, Debug)]
pub struct StackedLstm {
    layers: Vec<LSTM>,
    hidden: usize,
}

/// Its recurrent state: one (h, c) per layer.
pub type LstmStates = Vec<LSTMState>;

impl StackedLstm {
    /// `layers` LSTM layers of `hidden` units reading `in_dim` features.
    pub fn new(in_dim: usize, hidden: usize, layers: usize, vb: VarBuilder<'_>) -> Result<Self> {
        let layers = (0..layers)
            .map(|k| {
                let config = LSTMConfig { layer_idx: k, ..LSTMConfig::default() };
                candle_nn::lstm(if k == 0 { in_dim } else { hidden }, hidden, config, vb.clone())
            })
            .collect::<Result<_>>()?;
        Ok(Self { layers, hidden })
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

    /// A whole sequence `xs` `[batch, steps, in_dim]` → outputs `[batch, steps, hidden]`.
    pub fn forward_seq(&self, xs: &Tensor, state: &[LSTMState]) -> Result<(Tensor, LstmStates)> {
        let steps = xs.dim(1)?;
        let mut state = state.to_vec();
        let mut outputs = Vec::with_capacity(steps);
        for t in 0..steps {
            let (out, next) = self.step(&xs.i((.., t))?, &state)?;
            outputs.push(out);
            state = next;
        }
        Ok((Tensor::stack(&outputs, 1)?, state))
    }
}
