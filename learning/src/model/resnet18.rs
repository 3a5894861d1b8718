//! The ResNet-18 trunk of the paper's image encoder (torchvision's layout, without its pooling
//! and classifier): 512 channels at 1/32 of the input's size. Batch norm uses batch statistics
//! when training and running averages at evaluation.

use candle_core::{Result, Tensor};
use candle_nn::{BatchNorm, ModuleT as _, VarBuilder, batch_norm};

use super::conv::{Conv, ConvGeometry};

/// Channels of the trunk's output.
pub const RESNET18_CHANNELS: usize = 512;

#[derive(Clone, Debug)]
struct ConvNorm {
    conv: Conv,
    norm: BatchNorm,
}

impl ConvNorm {
    fn new(
        input: usize,
        output: usize,
        geometry: ConvGeometry,
        vb: VarBuilder<'_>,
        conv: &str,
        norm: &str,
    ) -> Result<Self> {
        Ok(Self {
            conv: Conv::new(input, output, geometry, false, false, vb.pp(conv))?,
            norm: batch_norm(output, 1e-5, vb.pp(norm))?,
        })
    }

    fn forward(&self, x: &Tensor, train: bool) -> Result<Tensor> {
        self.norm.forward_t(&self.conv.forward(x)?, train)
    }
}

/// Two 3x3 convolutions with a skip connection (a 1x1 projection when the shape changes).
#[derive(Clone, Debug)]
struct BasicBlock {
    first: ConvNorm,
    second: ConvNorm,
    downsample: Option<ConvNorm>,
}

impl BasicBlock {
    fn new(input: usize, output: usize, stride: usize, vb: VarBuilder<'_>) -> Result<Self> {
        let downsample = if stride != 1 || input != output {
            let g = ConvGeometry::square(1, stride, 0);
            Some(ConvNorm::new(input, output, g, vb.pp("downsample"), "0", "1")?)
        } else {
            None
        };
        Ok(Self {
            first: ConvNorm::new(input, output, ConvGeometry::square(3, stride, 1), vb.clone(), "conv1", "bn1")?,
            second: ConvNorm::new(output, output, ConvGeometry::square(3, 1, 1), vb, "conv2", "bn2")?,
            downsample,
        })
    }

    fn forward(&self, x: &Tensor, train: bool) -> Result<Tensor> {
        let y = self.second.forward(&self.first.forward(x, train)?.relu()?, train)?;
        let skip = match &self.downsample {
            Some(d) => d.forward(x, train)?,
            None => x.clone(),
        };
        (y + skip)?.relu()
    }
}

/// The trunk.
#[derive(Clone, Debug)]
pub struct ResNet18 {
    stem: ConvNorm,
    blocks: Vec<BasicBlock>,
}

impl ResNet18 {
    /// A trunk for `channels`-channel images, weights under `vb` with torchvision's names.
    pub fn new(channels: usize, vb: VarBuilder<'_>) -> Result<Self> {
        let stem = ConvNorm::new(channels, 64, ConvGeometry::square(7, 2, 3), vb.clone(), "conv1", "bn1")?;
        let mut blocks = Vec::new();
        let mut input = 64;
        for (layer, output) in [64, 128, 256, 512].into_iter().enumerate() {
            for block in 0..2 {
                let stride = if layer > 0 && block == 0 { 2 } else { 1 };
                blocks.push(BasicBlock::new(input, output, stride, vb.pp(format!("layer{}.{block}", layer + 1)))?);
                input = output;
            }
        }
        Ok(Self { stem, blocks })
    }

    /// `[n, channels, h, w]` → `[n, 512, h/32, w/32]` (rounded up).
    pub fn forward(&self, x: &Tensor, train: bool) -> Result<Tensor> {
        let x = self.stem.forward(x, train)?.relu()?;
        // 3x3 stride-2 max pool with one pixel of padding: zeros pad as well as -inf after a ReLU.
        let mut x = x.pad_with_zeros(2, 1, 1)?.pad_with_zeros(3, 1, 1)?.max_pool2d_with_stride(3, 2)?;
        for block in &self.blocks {
            x = block.forward(&x, train)?;
        }
        Ok(x)
    }
}
