//! A multi-layer perceptron with a ReLU after every layer (robomimic's actor and detector MLPs).

use candle_core::{Result, Tensor};
use candle_nn::{Linear, Module as _, VarBuilder, linear};

/// Linear layers, each followed by a ReLU.
#[derive(Clone, Debug)]
pub struct Mlp {
    layers: Vec<Linear>,
    out_dim: usize,
}

impl Mlp {
    /// Layers of `widths` reading `in_dim` features (no layers: the identity).
    pub fn new(in_dim: usize, widths: &[usize], vb: VarBuilder<'_>) -> Result<Self> {
        let mut layers = Vec::new();
        let mut input = in_dim;
        for (i, &w) in widths.iter().enumerate() {
            layers.push(linear(input, w, vb.pp(i.to_string()))?);
            input = w;
        }
        Ok(Self { layers, out_dim: input })
    }

    /// Width of the output.
    pub fn out_dim(&self) -> usize {
        self.out_dim
    }

    /// `[..., in_dim]` → `[..., out_dim]`.
    pub fn forward(&self, x: &Tensor) -> Result<Tensor> {
        let mut x = x.clone();
        for layer in &self.layers {
            x = layer.forward(&x)?.relu()?;
        }
        Ok(x)
    }
}
