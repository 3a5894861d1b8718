//! Raw observation values (as the cache stores them and the env gives them) → the encoder's
//! input tensors: images to `[n, c, h, w]` floats in [0, 1], cropped; scans and low-dimensional
//! keys normalised. Done on the CPU side, before the network, so that augmentation costs one
//! copy.

use candle_core::{Device, Result, Tensor};
use momart_sim::dataset::KeyValues;
use rand::Rng as _;
use rand_chacha::ChaCha8Rng;

use super::observation_encoder::{InputKind, ObservationEncoderConfig};

/// Where images are cropped.
#[derive(Debug)]
pub enum Crop<'a> {
    /// At a random place per image (training).
    Random(&'a mut ChaCha8Rng),
    /// At the centre (evaluation).
    Centre,
}

/// The smallest standard deviation used to normalise (constant elements stay at zero).
pub const MIN_STD: f32 = 1e-3;

/// One tensor per input key of `config` for `n` samples; `values(name)` gives a key's raw values
/// (`n` steps, row-major).
pub fn observation_tensors<'v>(
    config: &ObservationEncoderConfig,
    n: usize,
    mut values: impl FnMut(&str) -> Option<&'v KeyValues>,
    mut crop: Crop<'_>,
    device: &Device,
) -> Result<Vec<Tensor>> {
    let mut tensors = Vec::with_capacity(config.inputs.len());
    for input in &config.inputs {
        let Some(raw) = values(&input.name) else { candle_core::bail!("no values for observation key {}", input.name) };
        let tensor = match (&input.kind, raw) {
            (&InputKind::Image { height, width, channels }, raw) => {
                let (ch, cw) = config.crop.unwrap_or((height, width));
                let frame = height * width * channels;
                let got = match raw {
                    KeyValues::U8(v) => v.len(),
                    KeyValues::F32(v) => v.len(),
                };
                if got != n * frame {
                    candle_core::bail!("{}: {got} values for {n} images of {height}x{width}x{channels}", input.name)
                }
                let mut out = vec![0f32; n * channels * ch * cw];
                for (i, image) in out.chunks_exact_mut(channels * ch * cw).enumerate() {
                    let (y0, x0) = match &mut crop {
                        Crop::Random(rng) => (rng.random_range(0..=height - ch), rng.random_range(0..=width - cw)),
                        Crop::Centre => ((height - ch) / 2, (width - cw) / 2),
                    };
                    let base = i * frame;
                    // Stored as rows of pixels of channels; wanted as planes of channels.
                    for c in 0..channels {
                        for y in 0..ch {
                            let row = &mut image[(c * ch + y) * cw..(c * ch + y + 1) * cw];
                            let src = base + ((y0 + y) * width + x0) * channels + c;
                            match raw {
                                KeyValues::U8(v) => {
                                    for (x, o) in row.iter_mut().enumerate() {
                                        *o = f32::from(v[src + x * channels]) / 255.0;
                                    }
                                }
                                KeyValues::F32(v) => {
                                    for (x, o) in row.iter_mut().enumerate() {
                                        *o = v[src + x * channels];
                                    }
                                }
                            }
                        }
                    }
                }
                Tensor::from_vec(out, (n, channels, ch, cw), device)?
            }
            (InputKind::Scan { mean, std, .. } | InputKind::LowDim { mean, std }, KeyValues::F32(v)) => {
                let dim = mean.len();
                if v.len() != n * dim {
                    candle_core::bail!("{}: {} values for {n} steps of {dim}", input.name, v.len())
                }
                let out: Vec<f32> =
                    v.iter().enumerate().map(|(i, x)| (x - mean[i % dim]) / std[i % dim].max(MIN_STD)).collect();
                Tensor::from_vec(out, (n, dim), device)?
            }
            (_, KeyValues::U8(_)) => candle_core::bail!("{} holds bytes where numbers were expected", input.name),
        };
        tensors.push(tensor);
    }
    Ok(tensors)
}
