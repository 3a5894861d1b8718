//! Adam (Kingma and Ba), as PyTorch computes it, with its moments saved beside a checkpoint.
//!
//! Why not candle_nn's `AdamW`: its moments and step count are private, so a resumed run could not
//! continue where it stopped; resuming must give the same run as not stopping.

use std::collections::HashMap;
use std::path::Path;

use candle_core::backprop::GradStore;
use candle_core::{DType, Result, Tensor, Var, WithDType};

use rayon::prelude::*;

use crate::model::with_slices;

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

    /// Sets the learning rate of the steps to come (a schedule's).
    pub fn set_lr(&mut self, lr: f64) {
        self.lr = lr;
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
        let (b1, b2, eps, lr) = (self.beta1, self.beta2, self.eps, self.lr);
        for (_, var, m, v) in &self.vars {
            let Some(g) = grads.get(var) else { continue };
            if var.device().is_cpu() {
                match var.dtype() {
                    DType::F32 => fused_step::<f32>(var, m, v, g, [b1, b2, eps, lr, correction1, correction2])?,
                    DType::F64 => fused_step::<f64>(var, m, v, g, [b1, b2, eps, lr, correction1, correction2])?,
                    other => candle_core::bail!("Adam supports f32 and f64 weights, not {other:?}"),
                }
                continue;
            }
            let next_m = ((m.as_tensor() * b1)? + (g * (1.0 - b1))?)?;
            let next_v = ((v.as_tensor() * b2)? + (g.sqr()? * (1.0 - b2))?)?;
            let denom = ((&next_v / correction2)?.sqrt()? + eps)?;
            let update = ((&next_m / correction1)? / denom)?;
            var.set(&(var.as_tensor() - (update * lr)?)?)?;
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

/// One variable's update on the CPU in a single pass over its weights, moments and gradient (the
/// same arithmetic as the tensor ops above, which made ~12 weight-sized tensors per variable).
/// `[beta1, beta2, eps, lr, correction1, correction2]`.
fn fused_step<T: WithDType + nalgebra::RealField>(var: &Var, m: &Var, v: &Var, g: &Tensor, h: [f64; 6]) -> Result<()> {
    if g.shape() != var.shape() {
        candle_core::bail!("a {:?} gradient for a {:?} weight", g.shape(), var.shape())
    }
    let [b1, b2, eps, lr, c1, c2] = h.map(<T as WithDType>::from_f64);
    let one = <T as WithDType>::from_f64(1.0);
    let (next_w, next_m, next_v) = with_slices::<T, _>(&[var.as_tensor(), m.as_tensor(), v.as_tensor(), g], |s| {
        let (w, mv, vv, gv) = (s[0], s[1], s[2], s[3]);
        let zeros = || vec![T::zero(); w.len()];
        let (mut nw, mut nm, mut nv) = (zeros(), zeros(), zeros());
        // In parallel chunks: the divisions and square roots dominate, not memory.
        const CHUNK: usize = 1 << 14;
        nw.par_chunks_mut(CHUNK).zip(nm.par_chunks_mut(CHUNK)).zip(nv.par_chunks_mut(CHUNK)).enumerate().for_each(
            |(i, ((nw, nm), nv))| {
                let at = i * CHUNK;
                for j in 0..nw.len() {
                    let g = gv[at + j];
                    let m = mv[at + j] * b1 + g * (one - b1);
                    let v = vv[at + j] * b2 + g * g * (one - b2);
                    let denom = (v / c2).sqrt() + eps;
                    nw[j] = w[at + j] - m / c1 / denom * lr;
                    nm[j] = m;
                    nv[j] = v;
                }
            },
        );
        Ok((nw, nm, nv))
    })?;
    let (shape, device) = (var.shape(), var.device());
    var.set(&Tensor::from_vec(next_w, shape, device)?)?;
    m.set(&Tensor::from_vec(next_m, shape, device)?)?;
    v.set(&Tensor::from_vec(next_v, shape, device)?)
}
