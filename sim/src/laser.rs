//! The base laser scanner (SICK TiM571 on Fetch).

use rapier3d::prelude::*;
use serde::{Deserialize, Serialize};

use crate::robot::MountFrame;
use crate::scene::scene_query_groups;

/// Laser settings: the paper keeps 100 rays over the TiM571's 220 degrees.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct LaserConfig {
    /// Number of rays.
    pub rays: usize,
    /// Field of view (rad), centred on the base's forward axis.
    pub field_of_view: f32,
    /// Maximum range (m); rays that hit nothing read this.
    pub range: f32,
}

impl Default for LaserConfig {
    fn default() -> Self {
        Self { rays: 100, field_of_view: 220f32.to_radians(), range: 25.0 }
    }
}

impl LaserConfig {
    /// The bearing of ray `i` in the base frame, counter-clockwise from `-fov/2` to `+fov/2`.
    ///
    /// The real sensor is mounted upside down, which mirrors its raw angles; the scan here is
    /// given in the base frame's counter-clockwise order, so that mirroring never leaks out.
    pub fn bearing(&self, i: usize) -> f32 {
        let step = self.field_of_view / (self.rays.max(2) - 1) as f32;
        -0.5 * self.field_of_view + step * i as f32
    }

    /// Casts the scan from `mount` (its horizontal plane); the robot's own colliders are not seen.
    pub fn scan(&self, world: &PhysicsWorld, mount: &MountFrame, base_pose: &Pose, out: &mut Vec<f32>) {
        let origin = mount.world_pose(&world.bodies).translation;
        out.clear();
        out.extend((0..self.rays).map(|i| {
            let dir = base_pose.rotation * Rotation::from_rotation_z(self.bearing(i)) * Vector::X;
            cast_scene_ray(world, &Ray::new(origin, dir), self.range).unwrap_or(self.range)
        }));
    }
}

/// Distance along `ray` to the first scene collider (the robot's own are skipped), within
/// `max_range`.
///
/// It tests every scene collider rather than asking rapier's broad phase, which is only filled
/// by a physics step: the sensors must also work right after a reset. A scene has tens of
/// colliders, so this costs microseconds.
pub fn cast_scene_ray(world: &PhysicsWorld, ray: &Ray, max_range: f32) -> Option<f32> {
    let groups = scene_query_groups();
    world
        .colliders
        .iter()
        .filter(|(_, c)| groups.test(c.collision_groups()))
        .filter_map(|(_, c)| c.shape().cast_ray(c.position(), ray, max_range, true))
        .min_by(f32::total_cmp)
}
