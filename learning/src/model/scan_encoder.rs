//! The laser scan encoder (robomimic's Conv1d core): convolutions along the rays with 32, 64 and
//! 64 channels, kernels 8, 4, 2 and strides 4, 2, 1, ReLUs, then a linear layer.

use candle_core::{Result, Tensor};
use candle_nn::{Linear, Module as _, VarBuilder, linear};

use super::conv::{Conv, ConvGeometry};

const LAYERS: [(usize, usize, usize); 3] = [(32, 8, 4), (64, 4, 2), (64, 2, 1)];

/// Conv1d stack and linear layer.
#[derive(Clone, Debug)]
pub struct ScanEncoder {
    convs: Vec<Conv>,
    out: Linear,
}

impl ScanEncoder {
    /// An encoder of `rays` ranges to `features` numbers.
    pub fn new(rays: usize, features: usize, vb: VarBuilder<'_>) -> Result<Self> {
        let mut convs = Vec::new();
        let (mut channels, mut length) = (1, rays);
        for (i, (out, kernel, stride)) in LAYERS.into_iter().enumerate() {
            let g = ConvGeometry { kernel: (1, kernel), stride: (1, stride), padding: (0, 0) };
            length = match g.output((1, length)) {
                Some((_, l)) => l,
                None => candle_core::bail!("a scan of {rays} rays is too short for the scan encoder"),
            };
            convs.push(Conv::new(channels, out, g, true, true, vb.pp(format!("conv{i}")))?);
            channels = out;
        }
        Ok(Self { convs, out: linear(channels * length, features, vb.pp("out"))? })
    }

    /// `[batch, rays]` → `[batch, features]`.
    pub fn forward(&self, scans: &Tensor) -> Result<Tensor> {
        let (b, rays) = scans.dims2()?;
        let mut x = scans.reshape((b, 1, 1, rays))?;
        for conv in &self.convs {
            x = conv.forward(&x)?;
        }
        self.out.forward(&x.flatten_from(1)?)
    }
}
