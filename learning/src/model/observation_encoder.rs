//! The observation encoder: one encoder per observation key, chosen by the key's kind (camera
//! images through an [`ImageEncoder`], the laser scan through a [`ScanEncoder`], low-dimensional
//! keys normalised and passed through), their outputs concatenated. As in robomimic, each
//! encoded key passes a ReLU.

use candle_core::{D, Result, Tensor};
use candle_nn::VarBuilder;
use rayon::prelude::*;

use super::image_encoder::{ImageEncoder, ImageEncoderConfig, ImageTrunk};
use super::scan_encoder::ScanEncoder;

/// What an observation key holds.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(tag = "kind", rename_all = "kebab-case")]
pub enum InputKind {
    /// An image stored `height x width x channels` (u8 RGB, or depth in [0, 1]).
    Image {
        /// Rows.
        height: usize,
        /// Columns.
        width: usize,
        /// 3 or 1.
        channels: usize,
    },
    /// Laser ranges, normalised by the dataset's mean and standard deviation.
    Scan {
        /// Rays.
        rays: usize,
        /// Per-ray mean.
        mean: Vec<f32>,
        /// Per-ray standard deviation (floored).
        std: Vec<f32>,
    },
    /// A vector, normalised like the scan.
    LowDim {
        /// Mean per element.
        mean: Vec<f32>,
        /// Standard deviation per element (floored).
        std: Vec<f32>,
    },
}

/// One observation key the policy reads.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct ObservationInput {
    /// Its robomimic name (`rgb`, `scan`, `proprio`, ...).
    pub name: String,
    /// What it holds.
    #[serde(flatten)]
    pub kind: InputKind,
}

impl ObservationInput {
    /// Numbers per step after preprocessing (images after cropping).
    pub fn width(&self, crop: Option<(usize, usize)>) -> usize {
        match &self.kind {
            InputKind::Image { height, width, channels } => {
                let (h, w) = crop.unwrap_or((*height, *width));
                h * w * channels
            }
            InputKind::Scan { rays, .. } => *rays,
            InputKind::LowDim { mean, .. } => mean.len(),
        }
    }
}

/// The encoders' settings.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct ObservationEncoderConfig {
    /// The keys, in the order their features are concatenated.
    pub inputs: Vec<ObservationInput>,
    /// Image trunk.
    pub trunk: ImageTrunk,
    /// Spatial-softmax keypoints per image.
    pub keypoints: usize,
    /// Features per image.
    pub image_features: usize,
    /// Features of the scan.
    pub scan_features: usize,
    /// Images are cropped to (height, width): at random places when training, at the centre
    /// otherwise (robomimic's crop randomizer). None: no crop.
    pub crop: Option<(usize, usize)>,
}

#[derive(Clone, Debug)]
enum KeyEncoder {
    Image(Box<ImageEncoder>),
    Scan(ScanEncoder),
    LowDim,
}

/// The encoder.
#[derive(Clone, Debug)]
pub struct ObservationEncoder {
    encoders: Vec<KeyEncoder>,
    out_dim: usize,
}

impl ObservationEncoder {
    /// Encoders for `config`'s keys, weights under `vb.pp(key)`.
    pub fn new(config: &ObservationEncoderConfig, vb: VarBuilder<'_>) -> Result<Self> {
        let mut encoders = Vec::new();
        let mut out_dim = 0;
        for input in &config.inputs {
            let vb = vb.pp(&input.name);
            let encoder = match &input.kind {
                InputKind::Image { channels, height, width } => {
                    if let Some((h, w)) = config.crop
                        && (h > *height || w > *width)
                    {
                        candle_core::bail!("a {h}x{w} crop does not fit {}'s {height}x{width} images", input.name)
                    }
                    out_dim += config.image_features;
                    let image = ImageEncoderConfig {
                        channels: *channels,
                        trunk: config.trunk,
                        keypoints: config.keypoints,
                        features: config.image_features,
                    };
                    KeyEncoder::Image(Box::new(ImageEncoder::new(image, vb)?))
                }
                InputKind::Scan { rays, .. } => {
                    out_dim += config.scan_features;
                    KeyEncoder::Scan(ScanEncoder::new(*rays, config.scan_features, vb)?)
                }
                InputKind::LowDim { mean, .. } => {
                    out_dim += mean.len();
                    KeyEncoder::LowDim
                }
            };
            encoders.push(encoder);
        }
        if encoders.is_empty() {
            candle_core::bail!("a policy needs at least one observation key")
        }
        Ok(Self { encoders, out_dim })
    }

    /// Features per step.
    pub fn out_dim(&self) -> usize {
        self.out_dim
    }

    /// Features `[n, out_dim]` of preprocessed inputs (one tensor per key, in the config's order,
    /// as [`super::observation_tensors`] makes them).
    pub fn forward(&self, inputs: &[Tensor], train: bool) -> Result<Tensor> {
        if inputs.len() != self.encoders.len() {
            candle_core::bail!("{} observation tensors for {} keys", inputs.len(), self.encoders.len())
        }
        // The keys in parallel: a rollout's step encodes one image per camera, each of whose
        // convolutions alone would keep one core busy.
        let features = self
            .encoders
            .par_iter()
            .zip(inputs)
            .map(|(encoder, x)| match encoder {
                KeyEncoder::Image(e) => e.forward(x, train)?.relu(),
                KeyEncoder::Scan(e) => e.forward(x)?.relu(),
                KeyEncoder::LowDim => Ok(x.clone()),
            })
            .collect::<Result<Vec<_>>>()?;
        Tensor::cat(&features, D::Minus1)
    }
}
