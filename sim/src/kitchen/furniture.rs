//! The kitchen's furniture at real-world sizes, each built in its own frame: origin on the floor
//! at the middle of its front, x out of the front into the room, z up; the body fills x < 0.
//!
//! Regions that things are put into start 1 cm below the floor they stand on, so that an object
//! resting on that floor is inside.

use std::f32::consts::FRAC_PI_2;

use rapier3d::prelude::*;

use super::names;
use crate::scene::{ArticulationKind, Part, SceneBuilder, box_part, span_part};

/// Width, depth and height of the dresser (m).
pub const DRESSER: [f32; 3] = [0.8, 0.45, 1.0];
/// The dresser's drawers, top first: name and the height range of its front.
pub const DRAWERS: [(&str, [f32; 2]); 3] =
    [(names::DRAWER_TOP, [0.80, 0.98]), (names::DRAWER_MIDDLE, [0.59, 0.77]), (names::DRAWER_BOTTOM, [0.38, 0.56])];
/// Where each drawer's handle sits across its front (m, same order). Staggered, so that a gripper
/// coming down onto a lower handle does not meet the one above it.
pub const DRAWER_HANDLE_OFFSETS: [f32; 3] = [0.0, 0.15, -0.15];
/// How far a drawer pulls out (m).
pub const DRAWER_TRAVEL: f32 = 0.36;
/// Depth of a drawer box behind its front (m).
pub const DRAWER_DEPTH: f32 = 0.4;

/// How far the dresser's D-handles stand out of the drawer fronts (m).
pub const HANDLE_REACH: f32 = 0.085;

/// Width, depth and height of the dishwasher (m). It is installed raised, as in accessible
/// kitchens, so that its door opens above the robot's base (0.35 m tall) and the robot can stand
/// close enough to reach the tray.
pub const DISHWASHER: [f32; 3] = [0.6, 0.6, 0.9];
/// Height of the door's hinge, the bottom of the washing cavity (m).
pub const DISHWASHER_HINGE: f32 = 0.45;
/// Height of the door above its hinge (m).
pub const DISHWASHER_DOOR: f32 = 0.385;
/// Height of the tray's floor (m).
pub const TRAY_HEIGHT: f32 = 0.52;
/// The tray's front when closed, in the dishwasher frame (x, m).
pub const TRAY_CLOSED_X: f32 = -0.05;
/// How far the tray pulls out (m).
pub const TRAY_TRAVEL: f32 = 0.38;
/// Tray floor depth and width (m).
pub const TRAY_SIZE: [f32; 2] = [0.5, 0.52];

/// Width, depth and height of the sink counter (m).
pub const SINK: [f32; 3] = [1.0, 0.6, 0.9];
/// Basin depth (x), width (y) and how deep it is (m), centred at x = -0.3.
pub const BASIN: [f32; 3] = [0.36, 0.5, 0.2];
/// Height of the counter tops (m).
pub const COUNTER_HEIGHT: f32 = 0.9;

/// Side, height and wall thickness of the square trash can (m).
pub const TRASH_CAN: [f32; 3] = [0.34, 0.5, 0.015];

const WOOD: [f32; 3] = [0.36, 0.45, 0.62];
const DRAWER_FRONT: [f32; 3] = [0.55, 0.66, 0.85];
const STEEL: [f32; 3] = [0.62, 0.64, 0.66];
const DOOR: [f32; 3] = [0.42, 0.44, 0.47];
const TRAY: [f32; 3] = [0.35, 0.72, 0.48];
const HANDLE: [f32; 3] = [0.12, 0.12, 0.13];
const COUNTER: [f32; 3] = [0.86, 0.8, 0.66];
const COUNTER_TOP: [f32; 3] = [0.3, 0.3, 0.32];
const BASIN_STEEL: [f32; 3] = [0.75, 0.78, 0.8];
const TRASH_CAN_COLOR: [f32; 3] = [0.14, 0.42, 0.22];

/// A horizontal bar handle standing `reach` out of a front at x = `front_x`, at height `z`, of
/// length `length`, with its two posts; and the handle's grasp frame. A D-handle stands 8.5 cm
/// out, so that a gripper coming from above fits its fingers around the bar and its palm clears
/// the front.
fn bar_handle(front_x: f32, z: f32, length: f32, reach: f32) -> (Vec<Part>, Pose) {
    let bar = 0.02;
    let x = front_x + reach;
    let mut parts = vec![box_part(Vector::new(x, 0.0, z), Vector::new(bar, length, bar), HANDLE)];
    for side in [-1.0, 1.0] {
        parts.push(span_part(
            Vector::new(front_x, side * (length * 0.5 - 0.015) - 0.008, z - 0.008),
            Vector::new(x, side * (length * 0.5 - 0.015) + 0.008, z + 0.008),
            HANDLE,
        ));
    }
    (parts, Pose::translation(x, 0.0, z))
}

/// Builds the dresser at `frame`: a carcass and three drawers on prismatic joints with friction.
pub fn dresser(b: &mut SceneBuilder<'_>, frame: Pose) {
    let [w, d, h] = DRESSER;
    let t = 0.02;
    let hw = w * 0.5;
    let carcass = vec![
        span_part(Vector::new(-d, -hw, 0.0), Vector::new(-d + t, hw, h), WOOD),
        span_part(Vector::new(-d, -hw, 0.0), Vector::new(0.0, -hw + t, h), WOOD),
        span_part(Vector::new(-d, hw - t, 0.0), Vector::new(0.0, hw, h), WOOD),
        span_part(Vector::new(-d, -hw, h - t), Vector::new(0.0, hw, h), WOOD),
        span_part(Vector::new(-d, -hw, 0.0), Vector::new(0.0, hw, 0.36), WOOD),
    ];
    let body = b.add(names::DRESSER, RigidBodyBuilder::fixed().pose(frame), carcass, 0.7, 0.0);
    b.landmark(names::DRESSER, frame);
    b.region(names::DRESSER_TOP, body, Pose::translation(-d * 0.5, 0.0, h + 0.04), Vector::new(d * 0.5, hw, 0.05));

    let inner = hw - t;
    for ((name, [z0, z1]), handle_y) in DRAWERS.into_iter().zip(DRAWER_HANDLE_OFFSETS) {
        let zc = (z0 + z1) * 0.5;
        let fh = (z1 - z0) * 0.5;
        let dd = DRAWER_DEPTH;
        let wall = 0.01;
        let side_top = fh - 0.03;
        let mut parts = vec![
            span_part(Vector::new(-0.02, -inner + 0.002, -fh), Vector::new(0.0, inner - 0.002, fh), DRAWER_FRONT),
            span_part(Vector::new(-dd, -inner + 0.01, -fh + 0.01), Vector::new(-0.02, inner - 0.01, -fh + 0.02), WOOD),
            span_part(
                Vector::new(-dd, -inner + 0.01, -fh + 0.01),
                Vector::new(-0.02, -inner + 0.01 + wall, side_top),
                WOOD,
            ),
            span_part(
                Vector::new(-dd, inner - 0.01 - wall, -fh + 0.01),
                Vector::new(-0.02, inner - 0.01, side_top),
                WOOD,
            ),
            span_part(
                Vector::new(-dd, -inner + 0.01, -fh + 0.01),
                Vector::new(-dd + wall, inner - 0.01, side_top),
                WOOD,
            ),
        ];
        let (handle_parts, handle) = bar_handle(0.0, 0.02, 0.14, HANDLE_REACH);
        let shift = Pose::translation(0.0, handle_y, 0.0);
        parts.extend(handle_parts.into_iter().map(|(pose, shape, color)| (shift * pose, shape, color)));
        let handle = shift * handle;
        let drawer = b.articulated(
            name,
            body,
            ArticulationKind::Prismatic,
            Pose::translation(0.0, 0.0, zc),
            Vector::X,
            Vector::new(0.0, 0.0, zc),
            [0.0, DRAWER_TRAVEL],
            8.0,
            parts,
            500.0,
        );
        b.handle(&names::handle_of(name), drawer, handle);
        let floor = -fh + 0.02;
        b.region(
            &names::inside_of(name),
            drawer,
            Pose::translation(-dd * 0.5 - 0.01, 0.0, floor + 0.035),
            Vector::new(dd * 0.5 - 0.01, inner - 0.02, 0.045),
        );
    }
}

/// Builds the dishwasher at `frame`: a raised cavity, a door hinged at its bottom edge that
/// drops open, damped, under its own weight once pulled past a few degrees, and a tray on rails.
///
/// Nothing sticks out of the door (it is opened by the grip along its top edge), so that once
/// open it leaves room for the robot's base under it; and the top panel starts 15 cm behind the
/// front, so that a gripper can reach down to the door's edge and to the tray's front wall.
pub fn dishwasher(b: &mut SceneBuilder<'_>, frame: Pose) {
    let [w, d, h] = DISHWASHER;
    let t = 0.02;
    let hw = w * 0.5;
    let hinge = DISHWASHER_HINGE;
    let top = hinge + DISHWASHER_DOOR + 0.005;
    let carcass = vec![
        span_part(Vector::new(-d, -hw, 0.0), Vector::new(0.0, hw, hinge), STEEL),
        span_part(Vector::new(-d, -hw, top), Vector::new(-0.15, hw, h), COUNTER_TOP),
        span_part(Vector::new(-d, -hw, hinge), Vector::new(-d + t, hw, top), STEEL),
        span_part(Vector::new(-d, -hw, hinge), Vector::new(0.0, -hw + t, top), STEEL),
        span_part(Vector::new(-d, hw - t, hinge), Vector::new(0.0, hw, top), STEEL),
    ];
    let body = b.add(names::DISHWASHER, RigidBodyBuilder::fixed().pose(frame), carcass, 0.7, 0.0);
    b.landmark(names::DISHWASHER, frame);
    b.region(names::DISHWASHER_TOP, body, Pose::translation(-d * 0.5, 0.0, h + 0.04), Vector::new(d * 0.5, hw, 0.05));

    // The door's frame is on its hinge, along the bottom of its outer face; closed, the door stands
    // up in front of the cavity with its centre of mass behind the hinge, so that it stays shut,
    // and drops open once pulled past a few degrees.
    let door_h = DISHWASHER_DOOR;
    let door_parts = vec![
        span_part(Vector::new(-0.03, -hw + 0.01, 0.005), Vector::new(0.0, hw - 0.01, door_h - 0.02), DOOR),
        span_part(Vector::new(-0.03, -hw + 0.01, door_h - 0.02), Vector::new(0.0, hw - 0.01, door_h), HANDLE),
    ];
    // The grip: the door's top edge, held from above with a finger on each face.
    let handle = Pose::translation(-0.015, 0.0, door_h - 0.02);
    let door = b.articulated(
        names::DISHWASHER_DOOR,
        body,
        ArticulationKind::Revolute,
        Pose::translation(0.03, 0.0, hinge),
        Vector::Y,
        Vector::new(0.03, 0.0, hinge),
        [0.0, FRAC_PI_2],
        6.0,
        door_parts,
        600.0,
    );
    b.handle(&names::handle_of(names::DISHWASHER_DOOR), door, handle);

    // The tray's frame is on its front wall's outer face, at floor height.
    let [td, tw] = TRAY_SIZE;
    let htw = tw * 0.5;
    let rim = 0.06;
    let wall = 0.01;
    let tray_parts = vec![
        span_part(Vector::new(-td, -htw, 0.0), Vector::new(0.0, htw, 0.01), TRAY),
        span_part(Vector::new(-wall, -htw, 0.0), Vector::new(0.0, htw, rim), TRAY),
        span_part(Vector::new(-td, -htw, 0.0), Vector::new(-td + wall, htw, rim), TRAY),
        span_part(Vector::new(-td, -htw, 0.0), Vector::new(0.0, -htw + wall, rim), TRAY),
        span_part(Vector::new(-td, htw - wall, 0.0), Vector::new(0.0, htw, rim), TRAY),
    ];
    // The grip: the front wall's top edge, held from above.
    let handle = Pose::translation(-wall * 0.5, 0.0, rim - 0.02);
    let tray = b.articulated(
        names::DISHWASHER_TRAY,
        body,
        ArticulationKind::Prismatic,
        Pose::translation(TRAY_CLOSED_X, 0.0, TRAY_HEIGHT),
        Vector::X,
        Vector::new(TRAY_CLOSED_X, 0.0, TRAY_HEIGHT),
        [0.0, TRAY_TRAVEL],
        6.0,
        tray_parts,
        400.0,
    );
    b.handle(&names::handle_of(names::DISHWASHER_TRAY), tray, handle);
    b.region(
        &names::inside_of(names::DISHWASHER_TRAY),
        tray,
        Pose::translation(-td * 0.5, 0.0, 0.045),
        Vector::new(td * 0.5 - wall, htw - wall, 0.045),
    );
}

/// Builds the sink counter at `frame`: a cabinet with a steel basin let into its top and a tap.
pub fn sink(b: &mut SceneBuilder<'_>, frame: Pose) {
    let [w, d, h] = SINK;
    let [bd, bw, depth] = BASIN;
    let hw = w * 0.5;
    let (bx0, bx1) = (-0.3 - bd * 0.5, -0.3 + bd * 0.5);
    let floor = h - depth;
    let parts = vec![
        span_part(Vector::new(-d, -hw, 0.0), Vector::new(0.0, hw, floor - 0.02), COUNTER),
        span_part(Vector::new(bx0, -bw * 0.5, floor - 0.02), Vector::new(bx1, bw * 0.5, floor), BASIN_STEEL),
        span_part(Vector::new(bx1, -hw, floor - 0.02), Vector::new(0.0, hw, h), COUNTER),
        span_part(Vector::new(-d, -hw, floor - 0.02), Vector::new(bx0, hw, h), COUNTER),
        span_part(Vector::new(bx0, bw * 0.5, floor - 0.02), Vector::new(bx1, hw, h), COUNTER),
        span_part(Vector::new(bx0, -hw, floor - 0.02), Vector::new(bx1, -bw * 0.5, h), COUNTER),
        span_part(Vector::new(-0.56, -0.02, h), Vector::new(-0.52, 0.02, h + 0.25), BASIN_STEEL),
        span_part(Vector::new(-0.56, -0.015, h + 0.21), Vector::new(-0.4, 0.015, h + 0.25), BASIN_STEEL),
    ];
    let body = b.add(names::SINK, RigidBodyBuilder::fixed().pose(frame), parts, 0.6, 0.0);
    b.landmark(names::SINK, frame);
    b.region(
        names::SINK_BASIN,
        body,
        Pose::translation(-0.3, 0.0, floor + depth * 0.5 + 0.01),
        Vector::new(bd * 0.5, bw * 0.5, depth * 0.5 + 0.02),
    );
}

/// A plain counter of `width` at `frame`.
pub fn counter(b: &mut SceneBuilder<'_>, name: &str, frame: Pose, width: f32) {
    let d = 0.6;
    let hw = width * 0.5;
    let parts = vec![
        span_part(Vector::new(-d, -hw, 0.0), Vector::new(-0.0, hw, COUNTER_HEIGHT - 0.04), COUNTER),
        span_part(Vector::new(-d, -hw, COUNTER_HEIGHT - 0.04), Vector::new(0.02, hw, COUNTER_HEIGHT), COUNTER_TOP),
    ];
    b.add(name, RigidBodyBuilder::fixed().pose(frame), parts, 0.7, 0.0);
}

/// Builds the open square trash can standing at `pose` (its floor centre). Its landmark faces
/// +y of the world, the side a robot comes from.
pub fn trash_can(b: &mut SceneBuilder<'_>, pose: Pose) {
    let [s, h, t] = TRASH_CAN;
    let hs = s * 0.5;
    let c = TRASH_CAN_COLOR;
    let parts = vec![
        span_part(Vector::new(-hs, -hs, 0.0), Vector::new(hs, hs, 0.02), c),
        span_part(Vector::new(-hs, -hs, 0.0), Vector::new(-hs + t, hs, h), c),
        span_part(Vector::new(hs - t, -hs, 0.0), Vector::new(hs, hs, h), c),
        span_part(Vector::new(-hs, -hs, 0.0), Vector::new(hs, -hs + t, h), c),
        span_part(Vector::new(-hs, hs - t, 0.0), Vector::new(hs, hs, h), c),
    ];
    let body = b.add(names::TRASH_CAN, RigidBodyBuilder::fixed().pose(pose), parts, 0.6, 0.0);
    // Up to 5 cm under the rim: what is held over the can is not in it.
    b.region(
        names::TRASH_CAN_INSIDE,
        body,
        Pose::translation(0.0, 0.0, h * 0.45),
        Vector::new(hs - t, hs - t, h * 0.45),
    );
    let front = pose.translation + Vector::new(0.0, hs, 0.0);
    b.landmark(
        names::TRASH_CAN,
        Pose::from_parts(Vector::new(front.x, front.y, 0.0), Rotation::from_rotation_z(FRAC_PI_2)),
    );
}
