//! A z-buffer triangle rasterizer on the CPU: perspective projection, near-plane clipping,
//! back-face culling, linear float depth and Lambert shading. Deterministic: no threads, no
//! state carried between frames.

use rapier3d::prelude::*;

use super::{CameraIntrinsics, DrawItem, Renderer, RgbdFrame};

/// Colour of pixels where nothing is drawn.
const BACKGROUND: [u8; 3] = [200, 214, 230];
/// Share of light that reaches faces turned away from the sun.
const AMBIENT: f32 = 0.4;

/// The CPU rasterizer. Holds scratch space only.
#[derive(Debug, Default)]
pub struct Rasterizer {
    optical: Vec<Vector>,
}

impl Rasterizer {
    /// A new rasterizer.
    pub fn new() -> Self {
        Self::default()
    }
}

impl Renderer for Rasterizer {
    fn render(&mut self, k: &CameraIntrinsics, camera_pose: Pose, items: &[DrawItem<'_>], out: &mut RgbdFrame) {
        let (w, h) = (k.width as usize, k.height as usize);
        out.width = k.width;
        out.height = k.height;
        out.rgb.clear();
        out.rgb.extend(std::iter::repeat_n(BACKGROUND, w * h).flatten());
        out.depth.clear();
        out.depth.resize(w * h, k.far);

        let sun = Vector::new(0.35, 0.25, 1.0).normalize();
        let camera_from_world = camera_pose.inverse();
        for item in items {
            let camera_from_mesh = camera_from_world * item.pose;
            self.optical.clear();
            // Link frame (x forward, y left, z up) to optical frame (x right, y down, z forward).
            self.optical.extend(item.mesh.vertices.iter().map(|v| {
                let p = camera_from_mesh.transform_point(*v);
                Vector::new(-p.y, -p.z, p.x)
            }));
            for tri in &item.mesh.triangles {
                let [a, b, c] = tri.map(|i| self.optical[i as usize]);
                let normal = (b - a).cross(c - a);
                // Back faces point away from the camera at the origin.
                if normal.dot(a) >= 0.0 {
                    continue;
                }
                let world_normal = item.pose.rotation
                    * (item.mesh.vertices[tri[1] as usize] - item.mesh.vertices[tri[0] as usize])
                        .cross(item.mesh.vertices[tri[2] as usize] - item.mesh.vertices[tri[0] as usize]);
                let light = AMBIENT + (1.0 - AMBIENT) * world_normal.normalize_or_zero().dot(sun).max(0.0);
                let rgb = item.color.map(|c| ((c * light).clamp(0.0, 1.0) * 255.0 + 0.5) as u8);
                clip_near_and_draw(k, [a, b, c], rgb, out);
            }
        }
    }
}

/// Clips a triangle against the near plane (it becomes 0, 1 or 2 triangles) and draws it.
fn clip_near_and_draw(k: &CameraIntrinsics, tri: [Vector; 3], rgb: [u8; 3], out: &mut RgbdFrame) {
    let inside = tri.map(|p| p.z >= k.near);
    match inside.iter().filter(|&&i| i).count() {
        3 => draw_triangle(k, tri, rgb, out),
        0 => {}
        _ => {
            let mut poly: [Vector; 4] = [Vector::ZERO; 4];
            let mut n = 0;
            for i in 0..3 {
                let (p, q) = (tri[i], tri[(i + 1) % 3]);
                if inside[i] {
                    poly[n] = p;
                    n += 1;
                }
                if inside[i] != inside[(i + 1) % 3] {
                    let t = (k.near - p.z) / (q.z - p.z);
                    poly[n] = p + (q - p) * t;
                    n += 1;
                }
            }
            for i in 1..n - 1 {
                draw_triangle(k, [poly[0], poly[i], poly[i + 1]], rgb, out);
            }
        }
    }
}

/// Scan-converts one triangle entirely in front of the near plane.
fn draw_triangle(k: &CameraIntrinsics, tri: [Vector; 3], rgb: [u8; 3], out: &mut RgbdFrame) {
    let s = tri.map(|p| k.project([p.x, p.y, p.z]));
    let inv_z = tri.map(|p| 1.0 / p.z);
    let area = edge(s[0], s[1], s[2]);
    if area.abs() < 1e-12 {
        return;
    }
    let (w, h) = (k.width as i64, k.height as i64);
    let min_x = (s.iter().map(|p| p[0]).fold(f32::INFINITY, f32::min).floor() as i64).max(0);
    let max_x = (s.iter().map(|p| p[0]).fold(f32::NEG_INFINITY, f32::max).ceil() as i64).min(w - 1);
    let min_y = (s.iter().map(|p| p[1]).fold(f32::INFINITY, f32::min).floor() as i64).max(0);
    let max_y = (s.iter().map(|p| p[1]).fold(f32::NEG_INFINITY, f32::max).ceil() as i64).min(h - 1);
    let inv_area = 1.0 / area;
    for y in min_y..=max_y {
        let py = y as f32 + 0.5;
        let row = (y * w) as usize;
        // Only the pixels of this row that can be inside: each edge bounds x on one side. The
        // exact test below still decides every pixel, so the image is the same as testing the
        // whole bounding box; this only skips pixels that would fail it.
        let (mut lo, mut hi) = (min_x, max_x);
        for (a, b) in [(s[1], s[2]), (s[2], s[0]), (s[0], s[1])] {
            let slope = (b[1] - a[1]) * inv_area.signum();
            if slope == 0.0 {
                continue;
            }
            let crossing = a[0] + (b[0] - a[0]) * (py - a[1]) / (b[1] - a[1]) - 0.5;
            if !crossing.is_finite() {
                continue;
            }
            if slope > 0.0 {
                hi = hi.min(crossing.floor() as i64 + 1);
            } else {
                lo = lo.max(crossing.ceil() as i64 - 1);
            }
        }
        for x in lo..=hi {
            let p = [x as f32 + 0.5, py];
            let b0 = edge(s[1], s[2], p) * inv_area;
            let b1 = edge(s[2], s[0], p) * inv_area;
            let b2 = edge(s[0], s[1], p) * inv_area;
            if b0 < 0.0 || b1 < 0.0 || b2 < 0.0 {
                continue;
            }
            // 1/z is linear in screen space, so this depth is exact for the triangle's plane.
            let z = 1.0 / (b0 * inv_z[0] + b1 * inv_z[1] + b2 * inv_z[2]);
            let i = row + x as usize;
            if z < out.depth[i] && z <= k.far {
                out.depth[i] = z;
                out.rgb[3 * i..3 * i + 3].copy_from_slice(&rgb);
            }
        }
    }
}

fn edge(a: [f32; 2], b: [f32; 2], p: [f32; 2]) -> f32 {
    (b[0] - a[0]) * (p[1] - a[1]) - (b[1] - a[1]) * (p[0] - a[0])
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::mesh::Mesh;

    fn box_at(distance: f32) -> (Mesh, Pose) {
        // A 1 m cube whose near face is `distance` in front of the camera.
        (Mesh::cuboid(Vector::splat(1.0)), Pose::from_translation(Vector::new(distance + 0.5, 0.0, 0.0)))
    }

    #[test]
    fn centre_depth_of_a_box_is_its_distance() {
        let k = CameraIntrinsics::fetch_head(120, 90);
        for distance in [0.4, 1.0, 2.5, 7.0] {
            let (mesh, pose) = box_at(distance);
            let mut frame = RgbdFrame::default();
            Rasterizer::new().render(
                &k,
                Pose::IDENTITY,
                &[DrawItem { pose, mesh: &mesh, color: [1.0, 0.0, 0.0] }],
                &mut frame,
            );
            let d = frame.depth_at(60, 45);
            assert!((d - distance).abs() < 0.01, "distance {distance}: depth {d}");
            assert!(frame.rgb_at(60, 45)[0] > 50, "the box is drawn red");
            if distance > 1.0 {
                assert_eq!(frame.depth_at(0, 0), k.far, "a corner sees past the box");
            }
        }
    }

    #[test]
    fn geometry_crossing_the_near_plane_is_clipped_not_dropped() {
        // A floor slab that starts behind the camera and runs ahead: without clipping it vanishes.
        let k = CameraIntrinsics::fetch_head(120, 90);
        let mesh = Mesh::cuboid(Vector::new(20.0, 20.0, 0.1));
        let pose = Pose::from_translation(Vector::new(0.0, 0.0, -1.0));
        let mut frame = RgbdFrame::default();
        Rasterizer::new().render(&k, Pose::IDENTITY, &[DrawItem { pose, mesh: &mesh, color: [0.5; 3] }], &mut frame);
        // Bottom row looks down at about 19 degrees: the floor 0.95 m below is hit at z = 0.95 / tan.
        let f = k.focal_px();
        let y = 89.5 - 45.0;
        let expected = 0.95 * f / y;
        let d = frame.depth_at(60, 89);
        assert!((d - expected).abs() < 0.02, "floor depth {d}, expected {expected}");
        assert_eq!(frame.depth_at(60, 0), k.far, "the top row sees the sky");
    }

    #[test]
    fn nearer_surfaces_hide_farther_ones() {
        let k = CameraIntrinsics::fetch_head(64, 48);
        let (far_mesh, far_pose) = box_at(3.0);
        let (near_mesh, near_pose) = box_at(1.0);
        let mut frame = RgbdFrame::default();
        let items = [
            DrawItem { pose: near_pose, mesh: &near_mesh, color: [0.0, 1.0, 0.0] },
            DrawItem { pose: far_pose, mesh: &far_mesh, color: [1.0, 0.0, 0.0] },
        ];
        Rasterizer::new().render(&k, Pose::IDENTITY, &items, &mut frame);
        let centre = frame.rgb_at(32, 24);
        assert!(centre[1] > centre[0], "the near green box wins: {centre:?}");
        assert!((frame.depth_at(32, 24) - 1.0).abs() < 0.01);
    }
}
