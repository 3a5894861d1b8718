//! An exponential moving average of the weights (Polyak averaging), as Diffusion Policy and most
//! recent behaviour cloning train: `average = d * average + (1 - d) * weights` after every step,
//! with diffusers' warm-up `d = min(decay, (1 + t) / (10 + t))` at step `t`, so that the first
//! epochs' average is not mostly the random initial weights. Evaluation, validation and the saved model use the average; the optimiser steps the
//! weights. Successive checkpoints of one run can act very differently where the policy must
//! decide between two behaviours (stop turning, raise the arm); the average moves less.
//!
//! Batch-norm running statistics (the ResNet-18 trunk) are averaged like the weights; Diffusion
//! Policy copies them instead. Either follows the trained network's.

use candle_core::{Result, Var};

use crate::model::Parameters;

/// The averaged copy of a policy's weights.
#[derive(Debug)]
pub struct WeightAverage {
    decay: f64,
    /// (trained, averaged) pairs of the same weight.
    pairs: Vec<(Var, Var)>,
}

impl WeightAverage {
    /// Averages `trained` into `averaged` (the same network built on another store), starting
    /// from the trained weights as they are.
    pub fn new(trained: &Parameters, averaged: &Parameters, decay: f64) -> Result<Self> {
        if !(0.0..1.0).contains(&decay) {
            candle_core::bail!("the weight average's decay must be in [0, 1), not {decay}");
        }
        let averaged = averaged.vars();
        let mut pairs = Vec::new();
        for (name, var) in trained.vars() {
            let Some((_, average)) = averaged.iter().find(|(n, _)| *n == name) else {
                candle_core::bail!("the averaged network has no weight {name}");
            };
            pairs.push((var, average.clone()));
        }
        if pairs.len() != averaged.len() {
            candle_core::bail!("the averaged network has {} weights, the trained one {}", averaged.len(), pairs.len());
        }
        let average = Self { decay, pairs };
        average.restart()?;
        Ok(average)
    }

    /// Sets the average to the trained weights.
    pub fn restart(&self) -> Result<()> {
        for (trained, average) in &self.pairs {
            average.set(&trained.as_tensor().copy()?)?;
        }
        Ok(())
    }

    /// Moves the average toward the trained weights after optimiser step `step` (1-based).
    pub fn update(&self, step: u64) -> Result<()> {
        let t = step as f64;
        let decay = self.decay.min((1.0 + t) / (10.0 + t));
        for (trained, average) in &self.pairs {
            let next = ((average.as_tensor() * decay)? + (trained.as_tensor() * (1.0 - decay))?)?;
            average.set(&next)?;
        }
        Ok(())
    }
}
