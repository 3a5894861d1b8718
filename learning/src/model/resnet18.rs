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

/// One axis (2 or 3) of torchvision's 3x3, stride-2, padding-1 max pool, from ops candle can
/// differentiate (its `max_pool2d` has no backward when the kernel differs from the stride):
/// `out[i] = max(x[2i - 1], x[2i], x[2i + 1])`, as the even and odd elements of the padded axis.
/// Zeros pad as well as -inf here: the input comes out of a ReLU.
fn max_pool_3x3_stride_2(x: &Tensor, dim: usize) -> Result<Tensor> {
    let len = x.dim(dim)?;
    let out = len.div_ceil(2);
    // Padded to 2 * out + 2: one before, the rest after.
    let padded = x.pad_with_zeros(dim, 1, 2 * out + 1 - len)?;
    let mut pairs = padded.dims().to_vec();
    pairs[dim] = out + 1;
    pairs.insert(dim + 1, 2);
    let pairs = padded.reshape(pairs)?;
    let even = pairs.narrow(dim + 1, 0, 1)?.squeeze(dim + 1)?;
    let odd = pairs.narrow(dim + 1, 1, 1)?.squeeze(dim + 1)?;
    even.narrow(dim, 0, out)?.maximum(&odd.narrow(dim, 0, out)?)?.maximum(&even.narrow(dim, 1, out)?)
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
        let mut x = max_pool_3x3_stride_2(&max_pool_3x3_stride_2(&x, 2)?, 3)?;
        for block in &self.blocks {
            x = block.forward(&x, train)?;
        }
        Ok(x)
    }
}

#[cfg(test)]
mod tests {
    use candle_core::{Device, Tensor};

    #[test]
    fn the_max_pool_matches_candles_forward_on_odd_and_even_sizes() {
        for (h, w) in [(42, 56), (21, 28), (7, 9)] {
            let x = Tensor::rand(0f32, 1f32, (2, 3, h, w), &Device::Cpu).expect("x");
            let ours =
                super::max_pool_3x3_stride_2(&super::max_pool_3x3_stride_2(&x, 2).expect("rows"), 3).expect("cols");
            let theirs = x
                .pad_with_zeros(2, 1, 1)
                .and_then(|x| x.pad_with_zeros(3, 1, 1))
                .and_then(|x| x.max_pool2d_with_stride(3, 2))
                .expect("candle");
            assert_eq!(ours.dims(), theirs.dims());
            let diff: f32 =
                (ours - theirs).expect("sub").abs().expect("abs").sum_all().expect("sum").to_scalar().expect("s");
            assert_eq!(diff, 0.0);
        }
    }
}
