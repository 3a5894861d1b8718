//! The messages of an episode: the project's own (JSON, with a JSON Schema in the file) and their
//! conversions to and from Foxglove's well-known schemas.

use foxglove::schemas::{
    CameraCalibration, FrameTransform, FrameTransforms, LaserScan, Quaternion, RawImage, Timestamp, Vector3,
};
use rapier3d::math::{Pose, Rotation};
use schemars::JsonSchema;
use serde::{Deserialize, Serialize};

use super::stats::StatsSet;
use super::{step_time_ns, topics::frames};
use crate::controllers::GripperController;
use crate::render::{CameraIntrinsics, RgbdFrame};
use crate::{Env, LaserConfig, Proprioception, kitchen::names};

/// The low-dimensional observations of one step.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct LowDimRecord {
    /// Step (0 is the state after the reset).
    pub step: u32,
    /// Proprioception (the paper's `proprio` and `proprio_nav`).
    pub proprio: Proprioception,
    /// Base pose in the world: x, y (m), yaw (rad). Privileged: `gt_nav`.
    pub base_pose: [f32; 3],
    /// The bowl's position and quaternion (x, y, z, w) in the world, zeros where there is none.
    /// Privileged: `object`.
    pub object: [f32; 7],
    /// How far each of [`ARTICULATED_PARTS`] is open, as a fraction of its range (0 closed, 1
    /// fully open, a percent beyond either where the joint's limit gives; zero where the scene
    /// lacks the part). Privileged: `articulations`. Absent from
    /// episodes recorded before it was added, which then have no such key.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub articulations: Option<[f32; 5]>,
    /// The arm controller's end-effector target in the base frame, as [`Self::object_in_base`]
    /// writes a pose: position, then the first two columns of its rotation matrix; the hand's own
    /// pose while there is none (after a reset, before the next delta). The controller moves the
    /// target by each delta and the hand follows it with a lag, so without it the hand's pose
    /// does not say what the last commands asked. Proprioceptive: a robot knows its own
    /// controller's target. `arm_target`; absent from episodes recorded before it was added.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub arm_target: Option<[f32; 9]>,
    /// The left and right finger's opening (m, 0 closed to 0.05 open). The gripper takes about a
    /// second to close, and assisted grasp holds an object only once both fingers touch it:
    /// until then `proprio`'s grasped flag is still 0 and the hand is still, so without this
    /// a closing gripper looks like one about to close (robomimic's `gripper_qpos`; the paper's
    /// policies see the fingers in the wrist camera). Proprioceptive. `gripper`; absent from
    /// episodes recorded before it was added.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub gripper: Option<[f32; 2]>,
    /// The piece of trash's position in the world, zeros where the scene has none. The bowl's
    /// pose does not say whether it has been emptied: without this, a bowl on its way to the
    /// trash can and one on its way to the sink look the same. Privileged: `trash`; absent from
    /// episodes recorded before it was added.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub trash: Option<[f32; 3]>,
    /// The trash can's floor centre and heading in the world: x, y (m), yaw (rad). Tasks that
    /// empty a bowl place it at random along the south wall, where nothing else observed says
    /// where it is. Privileged: `trash_can`; absent from episodes recorded before it was added.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub trash_can: Option<[f32; 3]>,
}

/// The parts whose openings `articulations` holds, in its order. The bowl's position says where
/// it is, but not whether the door in front of it is open: without these, the state at a staging
/// pose before the door is opened and after the tray is pulled out are the same.
pub const ARTICULATED_PARTS: [&str; 5] =
    [names::DISHWASHER_DOOR, names::DISHWASHER_TRAY, names::DRAWER_TOP, names::DRAWER_MIDDLE, names::DRAWER_BOTTOM];

impl LowDimRecord {
    /// The env's low-dimensional state now.
    pub fn of(env: &Env) -> Self {
        Self::with_proprio(env, env.proprioception())
    }

    /// The env's low-dimensional state now, its proprioception already known (from the step's
    /// observation).
    pub fn with_proprio(env: &Env, proprio: Proprioception) -> Self {
        let pose_of = |name: &str| env.scene().body(name).map(|b| *env.world().bodies[b].position());
        let object = pose_of(names::BOWL).map_or([0.0; 7], |p| {
            let [x, y, z] = p.translation.to_array();
            let [qx, qy, qz, qw] = p.rotation.to_array();
            [x, y, z, qx, qy, qz, qw]
        });
        let trash = pose_of(names::TRASH).map_or([0.0; 3], |p| p.translation.to_array());
        let trash_can = pose_of(names::TRASH_CAN).map_or([0.0; 3], |p| on_floor(&p));
        Self {
            step: env.step_count(),
            proprio,
            base_pose: on_floor(env.world().bodies[env.robot().base].position()),
            object,
            articulations: Some(
                ARTICULATED_PARTS
                    .map(|name| env.scene().articulation(name).map_or(0.0, |a| a.open_fraction(env.world()))),
            ),
            arm_target: Some(arm_target(env)),
            gripper: Some(GripperController::finger_openings(env.robot(), env.world())),
            trash: Some(trash),
            trash_can: Some(trash_can),
        }
    }

    /// Adds this step's keys to the dataset statistics.
    pub(crate) fn add_to(&self, stats: &mut StatsSet) {
        stats.push("proprio", &self.proprio.proprio_vector());
        stats.push("proprio_nav", &self.proprio.base_velocity);
        stats.push("gt_nav", &self.gt_nav());
        stats.push("object", &self.object);
        if let Some(articulations) = &self.articulations {
            stats.push("articulations", articulations);
        }
        if let Some(arm_target) = &self.arm_target {
            stats.push("arm_target", arm_target);
        }
        if let Some(gripper) = &self.gripper {
            stats.push("gripper", gripper);
        }
        if let Some(trash) = &self.trash {
            stats.push("trash", trash);
        }
        if let Some(trash_can) = &self.trash_can {
            stats.push("trash_can", trash_can);
        }
    }

    /// robomimic's `gt_nav`: x, y, sin yaw, cos yaw.
    pub fn gt_nav(&self) -> [f32; 4] {
        let [x, y, yaw] = self.base_pose;
        [x, y, yaw.sin(), yaw.cos()]
    }

    /// The bowl's pose in the base frame (`object_in_base`): position (x forward, y left, z its
    /// height above the floor), then the first two columns of its rotation matrix in that frame,
    /// zeros where there is none. The arm's commands and the end effector's pose (`proprio`) are
    /// in the base frame, so reaching for the bowl is a difference of two inputs here (up to the
    /// base's constant height), where from `object` and `gt_nav` it is a rotation by yaw. The
    /// two columns, not a quaternion: a quaternion's sign would jump whenever the base turns
    /// through west (its yaw through ±π), a jump in the network's input for the same pose.
    pub fn object_in_base(&self) -> [f32; 9] {
        if self.object == [0.0; 7] {
            return [0.0; 9];
        }
        let [x, y, z, qx, qy, qz, qw] = self.object;
        let q = Rotation::from_rotation_z(-self.base_pose[2]) * Rotation::from_xyzw(qx, qy, qz, qw).normalize();
        pose_as_nine(self.in_base([x, y, z]), q)
    }

    /// The trash's position in the base frame (`trash_in_base`, as [`Self::object_in_base`]
    /// writes a position), zeros where there is none; `None` where [`Self::trash`] is not
    /// recorded.
    pub fn trash_in_base(&self) -> Option<[f32; 3]> {
        let trash = self.trash?;
        Some(if trash == [0.0; 3] { trash } else { self.in_base(trash) })
    }

    /// The trash can in the base frame (`trash_can_in_base`): its floor centre's x forward and y
    /// left, then the sine and cosine of its heading relative to the base's (no jump where an
    /// angle wraps), zeros where there is none; `None` where [`Self::trash_can`] is not recorded.
    pub fn trash_can_in_base(&self) -> Option<[f32; 4]> {
        let [x, y, yaw] = self.trash_can?;
        if [x, y, yaw] == [0.0; 3] {
            return Some([0.0; 4]);
        }
        let [bx, by, _] = self.in_base([x, y, 0.0]);
        let (s, c) = (yaw - self.base_pose[2]).sin_cos();
        Some([bx, by, s, c])
    }

    /// A world position in the base frame: x forward, y left, z unchanged (the base moves on the
    /// floor).
    fn in_base(&self, [x, y, z]: [f32; 3]) -> [f32; 3] {
        let [bx, by, yaw] = self.base_pose;
        let (dx, dy) = (x - bx, y - by);
        let (s, c) = yaw.sin_cos();
        [c * dx + s * dy, -s * dx + c * dy, z]
    }
}

/// A pose on the floor as x, y (m) and the heading of its x axis (rad).
fn on_floor(p: &Pose) -> [f32; 3] {
    let forward = p.rotation * rapier3d::math::Vector::X;
    [p.translation.x, p.translation.y, forward.y.atan2(forward.x)]
}

/// The arm controller's target in the base frame ([`LowDimRecord::arm_target`]).
fn arm_target(env: &Env) -> [f32; 9] {
    let target = env.controllers().arm.target_or_hand(env.robot(), env.world());
    pose_as_nine(target.translation.to_array(), target.rotation)
}

/// A position and the first two columns of a rotation matrix: a pose without a quaternion's
/// sign ambiguity.
fn pose_as_nine([x, y, z]: [f32; 3], q: Rotation) -> [f32; 9] {
    let (a, b) = (q * rapier3d::math::Vector::X, q * rapier3d::math::Vector::Y);
    [x, y, z, a.x, a.y, a.z, b.x, b.y, b.z]
}

/// The action applied at a step, and the digest of the state it led to.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct ActionRecord {
    /// The step it was applied at (leading to `step + 1`).
    pub step: u32,
    /// The 10-D action, as applied (clamped to [-1, 1]).
    pub action: [f32; 10],
    /// What the demonstrator meant to do, where execution noise perturbed it into `action`
    /// (DART's label: the states come from the perturbed run, the label is the expert's own
    /// action). Absent for operators, policies, noise-free experts and older recordings.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub intended: Option<[f32; 10]>,
    /// Whether the step is part of a mistake a scripted demonstrator showed on purpose (a
    /// grasp missed to show its retry): its states are history for a learner, its action is
    /// not a label. Absent (false) for every other step and older recordings.
    #[serde(default, skip_serializing_if = "std::ops::Not::not")]
    pub mistake: bool,
    /// `Env::digest` after the step: replay checks every step against it.
    pub digest: String,
}

impl ActionRecord {
    /// The action to learn from at this step: the intended one where recorded, else the applied.
    pub fn label(&self) -> [f32; 10] {
        self.intended.unwrap_or(self.action)
    }

    /// Whether a learner is taught [`ActionRecord::label`] here: every step but a shown mistake.
    pub fn is_taught(&self) -> bool {
        !self.mistake
    }
}

/// A task stage, first reached at a step.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize, JsonSchema)]
pub struct StageRecord {
    /// The step it was reached at.
    pub step: u32,
    /// The stage's name.
    pub stage: String,
}

/// What the operator's phone sent for a step, exactly as received.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct OperatorInputRecord {
    /// The step the input was applied at.
    pub step: u32,
    /// The raw message (phone pose, joystick, buttons).
    pub input: serde_json::Value,
}

/// The JSON Schema of a record, as stored in the file.
pub(crate) fn json_schema<T: JsonSchema>() -> Vec<u8> {
    serde_json::to_vec(&schemars::schema_for!(T)).unwrap_or_default()
}

pub(crate) fn timestamp(step: u32) -> Timestamp {
    let ns = step_time_ns(step);
    Timestamp::new((ns / 1_000_000_000) as u32, (ns % 1_000_000_000) as u32)
}

/// A frame's pixels as a `RawImage` of `encoding`, `bytes_per_pixel` wide.
fn raw_image(
    frame: &RgbdFrame,
    frame_id: &str,
    step: u32,
    encoding: &str,
    bytes_per_pixel: u32,
    data: Vec<u8>,
) -> RawImage {
    RawImage {
        timestamp: Some(timestamp(step)),
        frame_id: frame_id.to_owned(),
        width: frame.width,
        height: frame.height,
        encoding: encoding.into(),
        step: frame.width * bytes_per_pixel,
        data: data.into(),
    }
}

/// The colour half of a frame.
pub(crate) fn rgb_image(frame: &RgbdFrame, frame_id: &str, step: u32) -> RawImage {
    raw_image(frame, frame_id, step, "rgb8", 3, frame.rgb.clone())
}

/// The depth half of a frame, metres as little-endian f32.
pub(crate) fn depth_image(frame: &RgbdFrame, frame_id: &str, step: u32) -> RawImage {
    raw_image(frame, frame_id, step, "32FC1", 4, frame.depth.iter().flat_map(|d| d.to_le_bytes()).collect())
}

/// Colour pixels of a recorded `rgb8` image.
pub fn decode_rgb(image: &RawImage) -> Result<Vec<u8>, String> {
    let n = (image.width * image.height * 3) as usize;
    if image.encoding != "rgb8" || image.data.len() != n {
        return Err(format!("expected {n} bytes of rgb8, got {} of {}", image.data.len(), image.encoding));
    }
    Ok(image.data.to_vec())
}

/// Depth values of a recorded `32FC1` image.
pub fn decode_depth(image: &RawImage) -> Result<Vec<f32>, String> {
    let n = (image.width * image.height) as usize;
    if image.encoding != "32FC1" || image.data.len() != n * 4 {
        return Err(format!("expected {} bytes of 32FC1, got {} of {}", n * 4, image.data.len(), image.encoding));
    }
    Ok(image.data.chunks_exact(4).map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]])).collect())
}

pub(crate) fn laser_scan(config: &LaserConfig, ranges: &[f32], step: u32) -> LaserScan {
    LaserScan {
        timestamp: Some(timestamp(step)),
        frame_id: frames::BASE.into(),
        pose: None,
        start_angle: f64::from(config.bearing(0)),
        end_angle: f64::from(config.bearing(config.rays.saturating_sub(1))),
        ranges: ranges.iter().map(|r| f64::from(*r)).collect(),
        intensities: Vec::new(),
    }
}

/// The optical frame (x right, y down, z forward) of a camera whose link frame has x forward and
/// z up.
fn optical(pose: Pose) -> Pose {
    Pose::from_parts(pose.translation, pose.rotation * Rotation::from_xyzw(-0.5, 0.5, -0.5, 0.5))
}

fn transform(parent: &str, child: &str, pose: Pose, step: u32) -> FrameTransform {
    let t = pose.translation;
    let q = pose.rotation;
    FrameTransform {
        timestamp: Some(timestamp(step)),
        parent_frame_id: parent.into(),
        child_frame_id: child.into(),
        translation: Some(Vector3 { x: t.x.into(), y: t.y.into(), z: t.z.into() }),
        rotation: Some(Quaternion { x: q.x.into(), y: q.y.into(), z: q.z.into(), w: q.w.into() }),
    }
}

pub(crate) fn frame_transforms(env: &Env, step: u32) -> FrameTransforms {
    let bodies = &env.world().bodies;
    let base = *bodies[env.robot().base].position();
    let in_base = |p: Pose| base.inverse() * optical(p);
    FrameTransforms {
        transforms: vec![
            transform(frames::WORLD, frames::BASE, base, step),
            transform(frames::BASE, frames::HEAD_CAMERA, in_base(env.robot().head_camera.world_pose(bodies)), step),
            transform(frames::BASE, frames::WRIST_CAMERA, in_base(env.robot().wrist_camera.world_pose(bodies)), step),
        ],
    }
}

pub(crate) fn calibration(k: &CameraIntrinsics, frame_id: &str) -> CameraCalibration {
    let f = f64::from(k.focal_px());
    let (cx, cy) = (f64::from(k.width) / 2.0, f64::from(k.height) / 2.0);
    CameraCalibration {
        timestamp: Some(timestamp(0)),
        frame_id: frame_id.into(),
        width: k.width,
        height: k.height,
        distortion_model: "plumb_bob".into(),
        d: vec![0.0; 5],
        k: vec![f, 0.0, cx, 0.0, f, cy, 0.0, 0.0, 1.0],
        r: vec![1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0],
        p: vec![f, 0.0, cx, 0.0, 0.0, f, cy, 0.0, 0.0, 0.0, 1.0, 0.0],
    }
}
