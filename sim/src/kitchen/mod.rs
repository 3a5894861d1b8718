//! The kitchen of the MoMaRT tasks: a table, a dresser, a raised dishwasher, a sink, counters and
//! a trash can in a 6 m by 5 m room, in the standard layout or the shifted one of the paper's
//! few-shot generalisation setting.

mod furniture;
mod layout;
pub mod names;

pub use furniture::*;
pub use layout::{Layout, Slot};

use std::f32::consts::FRAC_PI_2;

use rapier3d::prelude::*;

use crate::scene::SceneBuilder;

/// Room size along x and y, and wall height (m).
pub const ROOM: [f32; 3] = [6.0, 5.0, 2.5];
/// The table: centre (x, y), top size (x, y) and height (m).
pub const TABLE_CENTRE: [f32; 2] = [0.0, -0.3];
/// Table top size along x and y (m).
pub const TABLE_SIZE: [f32; 2] = [1.2, 0.8];
/// Height of the table top (m).
pub const TABLE_HEIGHT: f32 = 0.75;
/// Where the trash can stands when a task does not randomise it (floor centre x, y, yaw).
pub const TRASH_CAN_DEFAULT: [f32; 3] = [-1.6, -2.12, 0.0];

/// Furniture that trades places between layouts.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Furniture {
    /// The dishwasher.
    Dishwasher,
    /// The dresser.
    Dresser,
    /// The sink counter.
    Sink,
}

/// Builds the kitchen of `layout`, with the trash can at `trash_can_pose` (x, y, yaw). Tasks add the
/// bowl.
pub fn build_kitchen(b: &mut SceneBuilder<'_>, layout: Layout, trash_can_pose: [f32; 3]) {
    let [sx, sy, h] = ROOM;
    b.room(sx, sy, h);
    let [tw, td] = TABLE_SIZE;
    let table = b.table(names::TABLE, TABLE_CENTRE, Vector::new(tw, td, 0.04), TABLE_HEIGHT, [0.55, 0.36, 0.22]);
    b.region(
        names::TABLE_TOP,
        table,
        Pose::translation(0.0, 0.0, TABLE_HEIGHT + 0.04),
        Vector::new(tw * 0.5, td * 0.5, 0.05),
    );
    // The table is worked from its north side, the one facing the room's middle.
    b.landmark(
        names::TABLE,
        Pose::from_parts(
            Vector::new(TABLE_CENTRE[0], TABLE_CENTRE[1] + td * 0.5, 0.0),
            Rotation::from_rotation_z(FRAC_PI_2),
        ),
    );

    for furniture in [Furniture::Dishwasher, Furniture::Dresser, Furniture::Sink] {
        let depth = match furniture {
            Furniture::Dishwasher => DISHWASHER[1],
            Furniture::Dresser => DRESSER[1],
            Furniture::Sink => SINK[1],
        };
        let frame = layout.slot_of(furniture).frame(depth);
        match furniture {
            Furniture::Dishwasher => dishwasher(b, frame),
            Furniture::Dresser => dresser(b, frame),
            Furniture::Sink => sink(b, frame),
        }
    }
    // Counters along the north wall, between and beside the slots.
    let north = sy * 0.5;
    for (i, [x0, x1]) in [[-3.0, -2.15], [-1.05, 0.45], [1.45, 3.0]].into_iter().enumerate() {
        let slot = Slot { back: [(x0 + x1) * 0.5, north], yaw: -FRAC_PI_2 };
        counter(b, &format!("counter_{i}"), slot.frame(0.6), x1 - x0);
    }
    let [x, y, yaw] = trash_can_pose;
    trash_can(b, Pose::from_parts(Vector::new(x, y, 0.0), Rotation::from_rotation_z(yaw)));
}
