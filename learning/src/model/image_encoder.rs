//! The image encoder: a conv trunk, robomimic's spatial softmax (a 1x1 conv to keypoints, a
//! softmax over the image, the expected x and y of each on a [-1, 1] grid), then a linear layer.

use candle_core::{Result, Tensor};
use candle_nn::{Linear, Module as _, VarBuilder, linear};

use super::conv::{ChannelOrder, Conv, ConvGeometry};
use super::resnet18::{RESNET18_CHANNELS, ResNet18};
use super::spatial_softmax::spatial_softmax;
use super::winograd_conv::light_trunk_order;

/// Which conv trunk.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum ImageTrunk {
    /// Three 4x4 stride-2 convolutions with 32, 64 and 64 channels and ReLUs: the default, since
    /// it trains at a usable speed on a CPU.
    Light,
    /// The paper's ResNet-18 (11 M weights per camera): for a GPU.
    Resnet18,
}

/// The encoder's sizes.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct ImageEncoderConfig {
    /// Input channels: 3 for RGB, 1 for depth.
    pub channels: usize,
    /// The trunk.
    pub trunk: ImageTrunk,
    /// Keypoints of the spatial softmax (robomimic: 32).
    pub keypoints: usize,
    /// Output features (robomimic: 64).
    pub features: usize,
}

const LIGHT_CHANNELS: [usize; 3] = [32, 64, 64];

#[derive(Clone, Debug)]
enum Trunk {
    Light(Vec<Conv>),
    Resnet18(Box<ResNet18>),
}

/// Conv trunk, spatial softmax, linear.
#[derive(Clone, Debug)]
pub struct ImageEncoder {
    trunk: Trunk,
    keypoints: Conv,
    out: Linear,
}

impl ImageEncoder {
    /// An encoder with its weights under `vb`.
    pub fn new(config: ImageEncoderConfig, vb: VarBuilder<'_>) -> Result<Self> {
        let (trunk, channels) = match config.trunk {
            ImageTrunk::Light => {
                let mut convs = Vec::new();
                let mut channels = config.channels;
                for (i, &out) in LIGHT_CHANNELS.iter().enumerate() {
                    convs.push(Conv::new(
                        channels,
                        out,
                        ConvGeometry::square(4, 2, 1),
                        true,
                        true,
                        vb.pp(format!("trunk{i}")),
                    )?);
                    channels = out;
                }
                (Trunk::Light(convs), channels)
            }
            ImageTrunk::Resnet18 => {
                (Trunk::Resnet18(Box::new(ResNet18::new(config.channels, vb.pp("resnet18"))?)), RESNET18_CHANNELS)
            }
        };
        let keypoints =
            Conv::new(channels, config.keypoints, ConvGeometry::square(1, 1, 0), true, false, vb.pp("keypoints"))?;
        let out = linear(2 * config.keypoints, config.features, vb.pp("out"))?;
        Ok(Self { trunk, keypoints, out })
    }

    /// Features `[batch, features]` of images `[batch, channels, height, width]` (values in
    /// [0, 1]); `train` selects batch statistics in the ResNet's batch norms.
    pub fn forward(&self, images: &Tensor, train: bool) -> Result<Tensor> {
        let maps = match &self.trunk {
            Trunk::Light(convs) => {
                // A training batch runs channels-last from the first layer's output on, for the
                // Winograd form of the next two layers (`winograd_conv.rs`); a rollout's image
                // channels-first, whose patches the products read fastest. The keypoints' 1x1
                // conv turns back.
                let order = light_trunk_order(images.dim(0)?);
                let mut x = images.clone();
                for (i, conv) in convs.iter().enumerate() {
                    let input = if i == 0 { ChannelOrder::First } else { order };
                    x = conv.forward_ordered(&x, (input, order))?;
                }
                self.keypoints.forward_ordered(&x, (order, ChannelOrder::First))?
            }
            Trunk::Resnet18(resnet) => self.keypoints.forward(&resnet.forward(images, train)?)?,
        };
        self.out.forward(&spatial_softmax(&maps)?)
    }
}
