//! Where the hand goes: gripper orientations, grasps on the bowl's rim and on handles, and the
//! floor poses the base works from.

use rapier3d::glamx::Mat3;
use rapier3d::prelude::*;

use super::navigation::Pose2;
use crate::env::Env;
use crate::kitchen::names;
use crate::tasks::BOWL;

/// The gripper pointing down, its fingers opening along the horizontal `d`.
pub fn pointing_down(d: Vector) -> Rotation {
    Rotation::from_mat3(&Mat3::from_cols(Vector::NEG_Z, d, Vector::NEG_Z.cross(d)))
}

/// The gripper pointing down with its fingers opening along `d`, turned whichever way round is
/// nearer the hand's roll now: the two fingers close alike either way.
fn nearer_roll(env: &Env, d: Vector) -> Rotation {
    let hand = env.world().bodies[env.robot().gripper].position().rotation;
    let turn = |r: Rotation| (r * hand.inverse()).to_scaled_axis().length();
    let (a, b) = (pointing_down(d), pointing_down(-d));
    if turn(a) <= turn(b) { a } else { b }
}

/// The floor pose `standoff` metres in front of a landmark and `lateral` along it, facing it.
pub fn in_front_of(landmark: &Pose, standoff: f32, lateral: f32) -> Pose2 {
    let out = landmark.rotation * Vector::X;
    let side = landmark.rotation * Vector::Y;
    let p = landmark.translation + out * standoff + side * lateral;
    [p.x, p.y, (-out.y).atan2(-out.x)]
}

/// Where a named landmark is.
pub fn landmark(env: &Env, name: &str) -> Option<Pose> {
    env.scene().landmark(name).map(|l| l.pose)
}

/// A named object's pose.
pub fn object(env: &Env, name: &str) -> Option<Pose> {
    env.scene().body(name).map(|b| *env.world().bodies[b].position())
}

/// The bowl's offset along a landmark's y axis: how far to the side to stand to face it.
pub fn lateral_of_bowl(env: &Env, landmark_name: &str) -> Option<f32> {
    let l = landmark(env, landmark_name)?;
    let bowl = object(env, names::BOWL)?;
    Some((bowl.translation - l.translation).dot(l.rotation * Vector::Y))
}

/// The robot's left, horizontal: the bowl is held by its rim on that side, so that rolling the
/// hand about the robot's forward axis tips the bowl's far side down, away from the gripper.
fn robot_left(env: &Env) -> Vector {
    env.world().bodies[env.robot().base].position().rotation * Vector::Y
}

/// The grasp on the bowl's rim on the robot's left (`side` 1) or right (-1), `above` metres higher
/// (0 for the grasp itself), `miss` metres off along the rim: the gripper points down with its
/// fingers across the wall.
pub fn bowl_rim(env: &Env, above: f32, miss: f32, side: f32) -> Option<Pose> {
    let bowl = object(env, names::BOWL)?;
    let left = robot_left(env) * side;
    let [radius, height] = BOWL;
    let up = bowl.rotation * Vector::Z;
    let rim_top = bowl.translation + up * (0.01 + height);
    let along = Vector::Z.cross(left);
    let p = rim_top + left * (radius - 0.004) + Vector::Z * (above + 0.004) + along * miss;
    Some(Pose::from_parts(p, nearer_roll(env, left)))
}

/// The grasp on a named handle from above, `above` metres over it and `out` in front of it (both
/// 0 for the grasp itself): the gripper points down with its fingers closing across the bar or
/// edge.
pub fn handle(env: &Env, name: &str, above: f32, out: f32) -> Option<Pose> {
    let h = env.scene().handle(name)?.world_pose(env.world());
    let outward = h.rotation * Vector::X;
    let d = Vector::new(outward.x, outward.y, 0.0).normalize_or_zero();
    Some(Pose::from_parts(h.translation + Vector::Z * above + d * out, nearer_roll(env, d)))
}

/// The hand pose that puts the held bowl upright with its floor centre at `bowl_floor`, keeping
/// the grasp, and turned about the vertical so that the hand is on the robot's left or right of
/// it, whichever is nearer.
pub fn hand_for_bowl_at(env: &Env, bowl_floor: Vector) -> Option<Pose> {
    let bowl = object(env, names::BOWL)?;
    let hand = *env.world().bodies[env.robot().gripper].position();
    let hand_in_bowl = bowl.inverse() * hand;
    let upright = Rotation::from_rotation_arc(bowl.rotation * Vector::Z, Vector::Z) * bowl.rotation;
    let offset = upright * hand_in_bowl.translation;
    let flat = Vector::new(offset.x, offset.y, 0.0);
    let side = robot_left(env) * flat.dot(robot_left(env)).signum();
    let turn = flat.cross(side).z.atan2(flat.dot(side));
    let level = Rotation::from_rotation_z(turn) * upright;
    Some(Pose::from_parts(bowl_floor, level) * hand_in_bowl)
}

/// Room (m) the fingers need between the rim held and a wall beside it.
const FINGER_ROOM: f32 = 0.06;

/// Which rim of the bowl to hold: the robot's left (1), unless the bowl stands in the named region
/// with less than [`FINGER_ROOM`] between its left rim and the wall on that side (-1). Why not
/// the side nearer the region's centre, as until session 22: that split the demonstrations
/// evenly between the two rims at the tray's centre line (57% left), and a policy cloned from
/// them closed its hand between the two, over the bowl.
pub fn roomier_side(env: &Env, region: Option<&str>) -> f32 {
    let (Some(region), Some(bowl)) = (region.and_then(|r| env.scene().region(r)), object(env, names::BOWL)) else {
        return 1.0;
    };
    let pose = region.world_pose(env.world());
    let left = robot_left(env);
    // The region's half-width along the robot's left, whichever way the region is turned.
    let half = region.half_extents;
    let width =
        half.x * (pose.rotation * Vector::X).dot(left).abs() + half.y * (pose.rotation * Vector::Y).dot(left).abs();
    let room = width - (bowl.translation - pose.translation).dot(left) - BOWL[0];
    if room >= FINGER_ROOM { 1.0 } else { -1.0 }
}

/// A point on the floor of a named region: `along` from its centre in the region's x (toward the
/// front of a drawer or tray) and `side` in its y.
pub fn region_floor(env: &Env, region: &str, along: f32, side: f32) -> Option<Vector> {
    let r = env.scene().region(region)?;
    Some(r.world_pose(env.world()).transform_point(Vector::new(along, side, -r.half_extents.z + 0.011)))
}

/// The hand moved by `offset` in the world, same orientation.
pub fn hand_moved(env: &Env, offset: Vector) -> Option<Pose> {
    let hand = *env.world().bodies[env.robot().gripper].position();
    Some(Pose::from_parts(hand.translation + offset, hand.rotation))
}
