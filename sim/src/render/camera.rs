//! Pinhole camera intrinsics and the RGB-D frame a camera produces.

use serde::{Deserialize, Serialize};

/// A pinhole camera with square pixels, its principal point at the image centre.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct CameraIntrinsics {
    /// Image width in pixels.
    pub width: u32,
    /// Image height in pixels.
    pub height: u32,
    /// Horizontal field of view in radians.
    pub horizontal_fov: f32,
    /// Nothing closer than this is drawn (metres).
    pub near: f32,
    /// Nothing farther is drawn; empty pixels read this depth (metres).
    pub far: f32,
}

impl CameraIntrinsics {
    /// The reference Fetch head camera model (60 degree horizontal field of view, 0.05..50 m) at
    /// the given size.
    pub fn fetch_head(width: u32, height: u32) -> Self {
        Self { width, height, horizontal_fov: 60f32.to_radians(), near: 0.05, far: 50.0 }
    }

    /// Focal length in pixels (the same on both axes).
    pub fn focal_px(&self) -> f32 {
        self.width as f32 * 0.5 / (self.horizontal_fov * 0.5).tan()
    }

    /// Projects a point in the optical frame (x right, y down, z forward) to pixel coordinates.
    pub fn project(&self, p: [f32; 3]) -> [f32; 2] {
        let f = self.focal_px();
        [f * p[0] / p[2] + self.width as f32 * 0.5, f * p[1] / p[2] + self.height as f32 * 0.5]
    }
}

/// One rendered view: RGB (u8, row-major, `height x width x 3`) and linear depth along the
/// optical axis (f32 metres, `height x width`).
#[derive(Clone, Debug, Default, PartialEq)]
pub struct RgbdFrame {
    /// Width in pixels.
    pub width: u32,
    /// Height in pixels.
    pub height: u32,
    /// RGB bytes.
    pub rgb: Vec<u8>,
    /// Depth in metres; `far` where nothing was hit.
    pub depth: Vec<f32>,
}

impl RgbdFrame {
    /// Depth at a pixel.
    pub fn depth_at(&self, x: u32, y: u32) -> f32 {
        self.depth[(y * self.width + x) as usize]
    }

    /// RGB at a pixel.
    pub fn rgb_at(&self, x: u32, y: u32) -> [u8; 3] {
        let i = 3 * (y * self.width + x) as usize;
        [self.rgb[i], self.rgb[i + 1], self.rgb[i + 2]]
    }
}
