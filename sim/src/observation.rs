//! What the robot senses each step.

use serde::{Deserialize, Serialize};

use crate::render::RgbdFrame;

/// Which observations `Env::step` produces. Rendering is most of a step's cost, so a caller that
/// does not need images (a fast rollout, a physics test) turns them off.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct ObservationSpec {
    /// Head and wrist RGB-D.
    pub cameras: bool,
    /// The base laser scan.
    pub laser: bool,
}

impl ObservationSpec {
    /// Everything the paper's policies see.
    pub const ALL: Self = Self { cameras: true, laser: true };
    /// Proprioception only.
    pub const PROPRIO_ONLY: Self = Self { cameras: false, laser: false };
}

impl Default for ObservationSpec {
    fn default() -> Self {
        Self::ALL
    }
}

/// The robot's own state, as the paper's `proprio` and `proprio_nav` keys.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
pub struct Proprioception {
    /// Head pan and tilt (rad).
    pub head_joints: [f32; 2],
    /// Whether an object is held.
    pub grasped: bool,
    /// End-effector position in the base frame (m).
    pub ee_position: [f32; 3],
    /// End-effector orientation in the base frame, quaternion (x, y, z, w).
    pub ee_quaternion: [f32; 4],
    /// Base forward velocity (m/s) and yaw rate (rad/s).
    pub base_velocity: [f32; 2],
}

impl Proprioception {
    /// The paper's `proprio` vector: head joints, grasped flag, end-effector position and quaternion.
    pub fn proprio_vector(&self) -> [f32; 10] {
        let [p0, p1] = self.head_joints;
        let [x, y, z] = self.ee_position;
        let [qx, qy, qz, qw] = self.ee_quaternion;
        [p0, p1, if self.grasped { 1.0 } else { 0.0 }, x, y, z, qx, qy, qz, qw]
    }
}

/// One step's observations. Images and scan are empty when the [`ObservationSpec`] leaves them out.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Observation {
    /// Robot state.
    pub proprio: Proprioception,
    /// Head camera RGB-D (90x120).
    pub head: RgbdFrame,
    /// Wrist camera RGB-D (90x120).
    pub wrist: RgbdFrame,
    /// Laser ranges (m), counter-clockwise.
    pub scan: Vec<f32>,
}
