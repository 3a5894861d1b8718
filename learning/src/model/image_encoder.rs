//! The image encoder: a conv trunk, robomimic's spatial softmax (a 1x1 conv to keypoints, a
//! softmax over the image, the expected x and y of each on a [-1, 1] grid), then a linear layer.
//!
//! The trunk is the light one that trains on a CPU: three 4x4 stride-2 convolutions with 32, 64
//! and 64 channels and ReLUs (the paper's ResNet-18 is for a GPU). Before each convolution the
//! input is padded at the bottom and right so that `(size + 2 padding - kernel)` divides by the
//! stride: candle's conv2d backward fails otherwise (candle issue #1212), and 90x120 images hit it
//! at the second layer.

use candle_core::{D, DType, Result, Tensor};
use candle_nn::{Conv2d, Conv2dConfig, Linear, Module as _, VarBuilder, conv2d, linear};

/// The encoder's sizes.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct ImageEncoderConfig {
    /// Input channels: 3 for RGB, 1 for depth.
    pub channels: usize,
    /// Keypoints of the spatial softmax (robomimic: 32).
    pub keypoints: usize,
    /// Output features (robomimic: 64).
    pub features: usize,
}

const KERNEL: usize = 4;
const STRIDE: usize = 2;
const PADDING: usize = 1;
const TRUNK_CHANNELS: [usize; 3] = [32, 64, 64];

/// Conv trunk, spatial softmax, linear.
#[derive(Clone, Debug)]
pub struct ImageEncoder {
    convs: Vec<Conv2d>,
    keypoints: Conv2d,
    out: Linear,
}

/// Extra rows (or columns) that make a convolution's output size exact.
fn padding_for_stride(size: usize) -> usize {
    let rest = (size + 2 * PADDING).saturating_sub(KERNEL) % STRIDE;
    if rest == 0 { 0 } else { STRIDE - rest }
}

impl ImageEncoder {
    /// An encoder with its weights under `vb`.
    pub fn new(config: ImageEncoderConfig, vb: VarBuilder<'_>) -> Result<Self> {
        let conv = Conv2dConfig { padding: PADDING, stride: STRIDE, ..Default::default() };
        let mut convs = Vec::new();
        let mut channels = config.channels;
        for (i, &out) in TRUNK_CHANNELS.iter().enumerate() {
            convs.push(conv2d(channels, out, KERNEL, conv, vb.pp(format!("trunk{i}")))?);
            channels = out;
        }
        let keypoints = conv2d(channels, config.keypoints, 1, Conv2dConfig::default(), vb.pp("keypoints"))?;
        let out = linear(2 * config.keypoints, config.features, vb.pp("out"))?;
        Ok(Self { convs, keypoints, out })
    }

    /// Features `[batch, features]` of images `[batch, channels, height, width]` (values in
    /// [0, 1]).
    pub fn forward(&self, images: &Tensor) -> Result<Tensor> {
        let mut x = images.clone();
        for conv in &self.convs {
            let (h, w) = (x.dim(2)?, x.dim(3)?);
            x = x.pad_with_zeros(2, 0, padding_for_stride(h))?.pad_with_zeros(3, 0, padding_for_stride(w))?;
            x = conv.forward(&x)?.relu()?;
        }
        let points = spatial_softmax(&self.keypoints.forward(&x)?)?;
        self.out.forward(&points)
    }
}

/// The expected (x, y) of each channel's softmax over the image, on a [-1, 1] grid:
/// `[batch, k, h, w]` → `[batch, 2k]` (x then y per keypoint).
pub fn spatial_softmax(maps: &Tensor) -> Result<Tensor> {
    let (b, k, h, w) = maps.dims4()?;
    let device = maps.device();
    let grid = |n: usize| -> Result<Tensor> {
        if n == 1 {
            return Tensor::zeros(1, DType::F32, device);
        }
        (Tensor::arange(0u32, n as u32, device)?.to_dtype(DType::F32)? * (2.0 / (n - 1) as f64))? - 1.0
    };
    let xs = grid(w)?.to_dtype(maps.dtype())?.reshape((1, 1, 1, w))?;
    let ys = grid(h)?.to_dtype(maps.dtype())?.reshape((1, 1, h, 1))?;
    // `softmax`, not the fused `softmax_last_dim`, which has no backward pass.
    let attention = candle_nn::ops::softmax(&maps.reshape((b, k, h * w))?, D::Minus1)?.reshape((b, k, h, w))?;
    let x = attention.broadcast_mul(&xs)?.sum((2, 3))?;
    let y = attention.broadcast_mul(&ys)?.sum((2, 3))?;
    Tensor::stack(&[x, y], D::Minus1)?.reshape((b, 2 * k))
}
