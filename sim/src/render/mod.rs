//! Camera rendering: the [`Renderer`] seam and the CPU rasterizer behind it.
//!
//! Rendering sits behind a small trait so a GPU backend can be added later without touching the
//! Env. The CPU rasterizer is hand-written on purpose: measured here, it drew two 120x90 RGB-D
//! views in under 0.5 ms and 640x480 in about 2 ms on one core, while wgpu on lavapipe was 2-3
//! times slower and needs a 150 MB driver stack in CI, and `euc` has no near-plane clipping.

mod camera;
mod rasterizer;

pub use camera::{CameraIntrinsics, RgbdFrame};
pub use rasterizer::Rasterizer;

use rapier3d::prelude::*;

use crate::mesh::Mesh;

/// One mesh placed in the world, ready to draw.
#[derive(Clone, Copy, Debug)]
pub struct DrawItem<'a> {
    /// The mesh's pose in the world.
    pub pose: Pose,
    /// The mesh.
    pub mesh: &'a Mesh,
    /// Linear RGB in `[0, 1]`.
    pub color: [f32; 3],
}

/// Draws RGB and linear depth images of posed meshes.
pub trait Renderer {
    /// Renders `items` seen from a camera whose *link* frame (x forward, y left, z up) has pose
    /// `camera_pose` in the world, into `out` (resized to the intrinsics).
    fn render(&mut self, intrinsics: &CameraIntrinsics, camera_pose: Pose, items: &[DrawItem<'_>], out: &mut RgbdFrame);
}
