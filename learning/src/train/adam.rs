//! Adam (Kingma and Ba), as PyTorch computes it, with its moments saved beside a checkpoint.
//!
//! Why not candle_nn's `AdamW`: its moments and step count are private, so a resumed run could not
//! continue where it stopped; resuming must give the same run as not stopping.

use std::collections::HashMap;
use std::path::Path;

use candle_core::backprop::GradStore;
use candle_core::{Result, Tensor, Var};

/// The optimiser: one (first moment, second moment) per variable.
#[derive(Debug)]
pub struct Adam {
    vars: Vec<(String, Var, Var, Var)>,
    step: u64,
    lr: f64,
    beta1: f64,
    beta2: f64,
    eps: f64,
}

impl Adam {
    /// Adam over `vars` (name, variable) with PyTorch's defaults (betas 0.9, 0.999, eps 1e-8).
    pub fn new(vars: Vec<(String, Var)>, lr: f64) -> Result<Self> {
        let vars = vars
            .into_iter()
            .map(|(name, var)| {
                let m = Var::zeros(var.shape(), var.dtype(), var.device())?;
                let v = Var::zeros(var.shape(), var.dtype(), var.device())?;
                Ok((name, var, m, v))
            })
            .collect::<Result<_>>()?;
        Ok(Self { vars, step: 0, lr, beta1: 0.9, beta2: 0.999, eps: 1e-8 })
    }

    /// Steps taken.
    pub fn steps(&self) -> u64 {
        self.step
    }

    /// One update from `grads`; variables without a gradient (batch-norm running statistics)
    /// are left alone.
    pub fn step(&mut self, grads: &GradStore) -> Result<()> {
        self.step += 1;
        let t = self.step as i32;
        let correction1 = 1.0 - self.beta1.powi(t);
        let correction2 = 1.0 - self.beta2.powi(t);
        for (_, var, m, v) in &self.vars {
            let Some(g) = grads.get(var) else { continue };
            let next_m = ((m.as_tensor() * self.beta1)? + (g * (1.0 - self.beta1))?)?;
            let next_v = ((v.as_tensor() * self.beta2)? + (g.sqr()? * (1.0 - self.beta2))?)?;
            let denom = ((&next_v / correction2)?.sqrt()? + self.eps)?;
            let update = ((&next_m / correction1)? / denom)?;
            var.set(&(var.as_tensor() - (update * self.lr)?)?)?;
            m.set(&next_m)?;
            v.set(&next_v)?;
        }
        Ok(())
    }

    /// Writes the moments and the step count (safetensors).
    pub fn save(&self, path: &Path) -> Result<()> {
        let mut tensors = HashMap::new();
        for (name, _, m, v) in &self.vars {
            tensors.insert(format!("m.{name}"), m.as_tensor().clone());
            tensors.insert(format!("v.{name}"), v.as_tensor().clone());
        }
        tensors.insert("step".to_owned(), Tensor::new(&[self.step as f64], &candle_core::Device::Cpu)?);
        candle_core::safetensors::save(&tensors, path)
    }

    /// Reads what [`Adam::save`] wrote, for these same variables.
    pub fn load(&mut self, path: &Path) -> Result<()> {
        let device = self.vars.first().map_or(candle_core::Device::Cpu, |(_, var, _, _)| var.device().clone());
        let mut tensors = candle_core::safetensors::load(path, &device)?;
        for (name, var, m, v) in &self.vars {
            for (prefix, moment) in [("m", m), ("v", v)] {
                let key = format!("{prefix}.{name}");
                let Some(t) = tensors.remove(&key) else { candle_core::bail!("{}: no {key}", path.display()) };
                if t.shape() != var.shape() {
                    candle_core::bail!(
                        "{}: {key} is {:?}, the model needs {:?}",
                        path.display(),
                        t.shape(),
                        var.shape()
                    )
                }
                moment.set(&t.to_dtype(var.dtype())?)?;
            }
        }
        let Some(step) = tensors.remove("step") else { candle_core::bail!("{}: no step", path.display()) };
        self.step = step.to_vec1::<f64>()?[0] as u64;
        Ok(())
    }
}
