//! The randomisation the kitchen tasks share: where the robot starts, the bowl and its trash,
//! the trash can.

use std::f32::consts::PI;

use rand::Rng;
use rand_chacha::ChaCha8Rng;
use rapier3d::prelude::*;

use crate::kitchen::{self, names};
use crate::scene::SceneBuilder;

/// Bowl outer radius and wall height (m).
pub const BOWL: [f32; 2] = [0.075, 0.05];
/// Radius of the piece of trash, a ball of crumpled paper (m).
pub const TRASH: f32 = 0.02;
const BOWL_COLOR: [f32; 3] = [0.85, 0.15, 0.12];
const TRASH_COLOR: [f32; 3] = [0.95, 0.85, 0.1];

/// A random starting pose for the robot in the open middle of the kitchen, facing anywhere.
pub fn robot_start(rng: &mut ChaCha8Rng) -> Pose {
    Pose::from_parts(
        Vector::new(rng.random_range(-1.2..1.2), rng.random_range(0.6..1.2), 0.0),
        Rotation::from_rotation_z(rng.random_range(-PI..PI)),
    )
}

/// A random trash can pose along the south wall (x, y, yaw).
pub fn trash_can_pose(rng: &mut ChaCha8Rng) -> [f32; 3] {
    let south = -kitchen::ROOM[1] * 0.5;
    let half = kitchen::TRASH_CAN[0] * 0.5;
    [rng.random_range(-2.3..2.0), south + half + rng.random_range(0.06..0.2), rng.random_range(-0.3..0.3)]
}

/// A random bowl position on the table's north half, the side the robot works from (floor of the
/// bowl, world frame).
pub fn bowl_on_table(rng: &mut ChaCha8Rng) -> Vector {
    let [cx, cy] = kitchen::TABLE_CENTRE;
    let north = cy + kitchen::TABLE_SIZE[1] * 0.5;
    Vector::new(cx + rng.random_range(-0.4..0.4), north - rng.random_range(0.13..0.2), kitchen::TABLE_HEIGHT)
}

/// Adds the bowl standing at `pose` (the centre of its floor).
pub fn bowl(b: &mut SceneBuilder<'_>, pose: Pose) {
    let [radius, height] = BOWL;
    let handle = b.bowl(names::BOWL, pose.translation, radius, height, 800.0, BOWL_COLOR);
    b.world_mut().bodies[handle].set_position(pose, true);
}

/// Adds a small piece of trash lying in the bowl standing at `bowl_pose`.
pub fn trash_in_bowl(b: &mut SceneBuilder<'_>, bowl_pose: Pose, rng: &mut ChaCha8Rng) {
    let offset = Vector::new(rng.random_range(-0.02..0.02), rng.random_range(-0.02..0.02), 0.01 + TRASH + 0.001);
    let pose = bowl_pose * Pose::from_translation(offset);
    // Rolling resistance through angular damping: paper does not roll like a marble.
    let body = RigidBodyBuilder::dynamic().pose(pose).angular_damping(2.0);
    b.add(names::TRASH, body, vec![(Pose::IDENTITY, SharedShape::ball(TRASH), TRASH_COLOR)], 0.6, 150.0);
}

/// A random bowl pose on the floor of the named region of a drawer or tray: in the half nearest
/// the front, so that it is in reach once the part is pulled out.
pub fn bowl_in_part(b: &mut SceneBuilder<'_>, region: &str, rng: &mut ChaCha8Rng) -> Pose {
    let (local, half) = {
        let r = b.scene().region(region).expect("the kitchen has this region");
        (r.world_pose(b.world()), r.half_extents)
    };
    let margin = BOWL[0] + 0.02;
    // Region x runs from the back (-) to the front (+) of the part.
    let x = rng.random_range((half.x * 0.35)..(half.x - margin));
    let y = rng.random_range(-(half.y - margin)..(half.y - margin));
    let floor = local.transform_point(Vector::new(x, y, -half.z + 0.011));
    Pose::from_parts(floor, local.rotation * Rotation::from_rotation_z(rng.random_range(-PI..PI)))
}
