//! Adam (Kingma and Ba), as PyTorch computes it, with its moments saved beside a checkpoint.
//!
//! Why not candle_nn's `AdamW`: its moments and step count are private, so a resumed run could not
//! continue where it stopped; resuming must give the same run as not stopping.

use std::collections::HashMap;
use std::path::Path;

use candle_core::backend::BackendStorage as _;
use candle_core::backprop::GradStore;
use candle_core::{CpuStorage, InplaceOp2, InplaceOp3, Layout, Result, Tensor, Var, WithDType};
use rayon::prelude::*;

use crate::model::{contiguous, contiguous_mut};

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
                fused_step(var, m, v, g, [b1, b2, eps, lr, correction1, correction2])?;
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

/// One variable's update on the CPU, in place: each moment in one pass over itself and the
/// gradient, then the weights in one over themselves and the moments (the same arithmetic as the
/// tensor ops above, which made ~12 weight-sized tensors per variable; making three fresh ones and
/// copying them in was a step's largest source of page faults after the convolutions).
/// `[beta1, beta2, eps, lr, correction1, correction2]`.
fn fused_step(var: &Var, m: &Var, v: &Var, g: &Tensor, h: [f64; 6]) -> Result<()> {
    if g.shape() != var.shape() {
        candle_core::bail!("a {:?} gradient for a {:?} weight", g.shape(), var.shape())
    }
    let [b1, b2, eps, lr, c1, c2] = h;
    let g = g.contiguous()?;
    m.inplace_op2(&g, &MomentUpdate { beta: b1, squared: false })?;
    v.inplace_op2(&g, &MomentUpdate { beta: b2, squared: true })?;
    var.inplace_op3(m.as_tensor(), v.as_tensor(), &WeightUpdate { eps, lr, c1, c2 })
}

/// Values per rayon task of an update: the divisions and square roots dominate, not memory.
const CHUNK: usize = 1 << 14;

/// `m = beta m + (1 - beta) g`, or with `g^2` for the second moment.
struct MomentUpdate {
    beta: f64,
    squared: bool,
}

impl MomentUpdate {
    fn apply<T: WithDType>(&self, m: &mut [T], g: &[T]) {
        let (beta, one) = (T::from_f64(self.beta), T::from_f64(1.0));
        m.par_chunks_mut(CHUNK).zip(g.par_chunks(CHUNK)).for_each(|(m, g)| {
            for (m, &g) in m.iter_mut().zip(g) {
                let g = if self.squared { g * g } else { g };
                *m = *m * beta + g * (one - beta);
            }
        });
    }
}

impl InplaceOp2 for MomentUpdate {
    fn name(&self) -> &'static str {
        "adam-moment"
    }

    fn cpu_fwd(&self, m: &mut CpuStorage, ml: &Layout, g: &CpuStorage, gl: &Layout) -> Result<()> {
        match (m, g) {
            (CpuStorage::F32(m), CpuStorage::F32(g)) => self.apply(contiguous_mut(m, ml)?, contiguous(g, gl)?),
            (CpuStorage::F64(m), CpuStorage::F64(g)) => self.apply(contiguous_mut(m, ml)?, contiguous(g, gl)?),
            (m, _) => candle_core::bail!("Adam supports f32 and f64 weights, not {:?}", m.dtype()),
        }
        Ok(())
    }
}

/// `w -= m / c1 / (sqrt(v / c2) + eps) lr`.
struct WeightUpdate {
    eps: f64,
    lr: f64,
    c1: f64,
    c2: f64,
}

impl WeightUpdate {
    fn apply<T: WithDType + nalgebra::RealField>(&self, w: &mut [T], m: &[T], v: &[T]) {
        let [eps, lr, c1, c2] = [self.eps, self.lr, self.c1, self.c2].map(<T as WithDType>::from_f64);
        w.par_chunks_mut(CHUNK).zip(m.par_chunks(CHUNK)).zip(v.par_chunks(CHUNK)).for_each(|((w, m), v)| {
            for ((w, &m), &v) in w.iter_mut().zip(m).zip(v) {
                let denom = (v / c2).sqrt() + eps;
                *w -= m / c1 / denom * lr;
            }
        });
    }
}

impl InplaceOp3 for WeightUpdate {
    fn name(&self) -> &'static str {
        "adam-weights"
    }

    fn cpu_fwd(
        &self,
        w: &mut CpuStorage,
        wl: &Layout,
        m: &CpuStorage,
        ml: &Layout,
        v: &CpuStorage,
        vl: &Layout,
    ) -> Result<()> {
        match (w, m, v) {
            (CpuStorage::F32(w), CpuStorage::F32(m), CpuStorage::F32(v)) => {
                self.apply(contiguous_mut(w, wl)?, contiguous(m, ml)?, contiguous(v, vl)?)
            }
            (CpuStorage::F64(w), CpuStorage::F64(m), CpuStorage::F64(v)) => {
                self.apply(contiguous_mut(w, wl)?, contiguous(m, ml)?, contiguous(v, vl)?)
            }
            (w, _, _) => candle_core::bail!("Adam supports f32 and f64 weights, not {:?}", w.dtype()),
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use candle_core::Device;

    use super::*;

    #[test]
    fn three_steps_move_the_weights_as_pytorchs_adam_does() {
        let device = Device::Cpu;
        let start = [0.5, -1.0, 2.0, 0.0, 3.0];
        let var = Var::new(&start, &device).unwrap();
        let mut adam = Adam::new(vec![("w".into(), var.clone())], 0.01).unwrap();
        // PyTorch's torch.optim.Adam, value by value.
        let (mut w, mut m, mut v) = (start, [0.0; 5], [0.0; 5]);
        for (t, g) in [[0.1, -0.2, 0.3, 0.0, 5.0], [1.0, 0.5, -0.25, 2.0, -5.0], [-0.3, 0.0, 0.1, 1e-3, 1.0]]
            .into_iter()
            .enumerate()
        {
            let loss = (var.as_tensor() * Tensor::new(&g, &device).unwrap()).unwrap().sum_all().unwrap();
            adam.step(&loss.backward().unwrap()).unwrap();
            let step = (t + 1) as i32;
            for i in 0..5 {
                m[i] = 0.9 * m[i] + 0.1 * g[i];
                v[i] = 0.999 * v[i] + 0.001 * g[i] * g[i];
                let denom = (v[i] / (1.0 - 0.999f64.powi(step))).sqrt() + 1e-8;
                w[i] -= 0.01 * m[i] / (1.0 - 0.9f64.powi(step)) / denom;
            }
            let ours = var.as_tensor().to_vec1::<f64>().unwrap();
            for (a, b) in ours.iter().zip(&w) {
                assert!((a - b).abs() < 1e-15, "step {step}: {ours:?} against {w:?}");
            }
        }
        assert_eq!(adam.steps(), 3);
    }
}
