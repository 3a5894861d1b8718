//! What the error detector reconstructs: the paper's visual observations, each camera image
//! averaged down by a whole factor (90x120 by 3: 30x40) and flattened, values in [0, 1] (RGB
//! divided by 255, depth as stored, already clipped to [0, 1]). On that fixed scale the
//! reconstruction error, a mean squared error per value, is comparable across tasks, so that one
//! threshold (the paper's psi = 0.05) carries over.

use candle_core::{Device, Result, Tensor};
use momart_sim::dataset::KeyValues;

/// One camera image the detector reads.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct StateImage {
    /// Its robomimic key (`rgb`, `rgb_wrist`, `depth`, `depth_wrist`).
    pub name: String,
    /// Rows as stored.
    pub height: usize,
    /// Columns as stored.
    pub width: usize,
    /// 3 (RGB) or 1 (depth).
    pub channels: usize,
}

/// The detector's state: images, each averaged over `downsample x downsample` blocks.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct DetectorStateConfig {
    /// The images, in the order they are concatenated.
    pub images: Vec<StateImage>,
    /// Block size of the averaging; it divides every image's height and width.
    pub downsample: usize,
}

impl DetectorStateConfig {
    /// Refuses a downsampling that does not divide an image.
    pub fn check(&self) -> std::result::Result<(), String> {
        if self.images.is_empty() {
            return Err("the detector reads no image".into());
        }
        let f = self.downsample;
        for i in &self.images {
            if f == 0 || i.height % f != 0 || i.width % f != 0 {
                return Err(format!("downsample {f} does not divide {} ({}x{})", i.name, i.height, i.width));
            }
        }
        Ok(())
    }

    /// Numbers in one state.
    pub fn dim(&self) -> usize {
        let f = self.downsample.max(1);
        self.images.iter().map(|i| (i.height / f) * (i.width / f) * i.channels).sum()
    }
}

/// Adds the means of `f x f` blocks of one image `src` (rows of pixels of channels) into `out`.
fn average_blocks<T: Copy>(src: &[T], value: impl Fn(T) -> f32, image: &StateImage, f: usize, out: &mut [f32]) {
    let (w, c) = (image.width, image.channels);
    let row = (w / f) * c;
    let scale = 1.0 / (f * f) as f32;
    for (y, pixels) in src.chunks_exact(w * c).enumerate() {
        let out_row = &mut out[(y / f) * row..(y / f + 1) * row];
        for (x, pixel) in pixels.chunks_exact(c).enumerate() {
            let o = &mut out_row[(x / f) * c..(x / f + 1) * c];
            for (acc, &v) in o.iter_mut().zip(pixel) {
                *acc += value(v) * scale;
            }
        }
    }
}

/// `[n, dim]` states for `n` steps; `values(name)` gives a key's raw values (`n` steps,
/// row-major, as the cache stores them and the env gives them).
pub fn detector_states<'v>(
    config: &DetectorStateConfig,
    n: usize,
    mut values: impl FnMut(&str) -> Option<&'v KeyValues>,
    device: &Device,
) -> Result<Tensor> {
    config.check().map_err(candle_core::Error::msg)?;
    let f = config.downsample;
    let dim = config.dim();
    let mut out = vec![0f32; n * dim];
    let mut at = 0;
    for image in &config.images {
        let Some(raw) = values(&image.name) else { candle_core::bail!("no values for image key {}", image.name) };
        let (h, w, c) = (image.height, image.width, image.channels);
        let frame = h * w * c;
        let got = match raw {
            KeyValues::U8(v) => v.len(),
            KeyValues::F32(v) => v.len(),
        };
        if got != n * frame {
            candle_core::bail!("{}: {got} values for {n} images of {h}x{w}x{c}", image.name)
        }
        let size = (h / f) * (w / f) * c;
        for s in 0..n {
            let block = &mut out[s * dim + at..s * dim + at + size];
            match raw {
                KeyValues::U8(v) => {
                    average_blocks(&v[s * frame..(s + 1) * frame], |x| f32::from(x) / 255.0, image, f, block)
                }
                KeyValues::F32(v) => average_blocks(&v[s * frame..(s + 1) * frame], |x| x, image, f, block),
            }
        }
        at += size;
    }
    Tensor::from_vec(out, (n, dim), device)
}
