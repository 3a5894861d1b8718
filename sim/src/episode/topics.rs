//! The channels of an episode file. Images, scans and transforms use Foxglove's well-known
//! protobuf schemas, so that the file opens in the Foxglove viewer with its cameras; the
//! project's own messages are JSON with a JSON Schema stored in the file.

/// Head camera colour, `foxglove.RawImage` (`rgb8`).
pub const HEAD_RGB: &str = "/head/rgb";
/// Head camera depth in metres, `foxglove.RawImage` (`32FC1`).
pub const HEAD_DEPTH: &str = "/head/depth";
/// Wrist camera colour, `foxglove.RawImage` (`rgb8`).
pub const WRIST_RGB: &str = "/wrist/rgb";
/// Wrist camera depth in metres, `foxglove.RawImage` (`32FC1`).
pub const WRIST_DEPTH: &str = "/wrist/depth";
/// Base laser, `foxglove.LaserScan`, counter-clockwise in the base frame.
pub const SCAN: &str = "/scan";
/// Frames `world` -> `base_link` -> `head_camera`, `wrist_camera`, `foxglove.FrameTransforms`.
pub const TF: &str = "/tf";
/// Head camera model, `foxglove.CameraCalibration`, once at step 0.
pub const HEAD_CALIBRATION: &str = "/head/calibration";
/// Wrist camera model, `foxglove.CameraCalibration`, once at step 0.
pub const WRIST_CALIBRATION: &str = "/wrist/calibration";
/// Low-dimensional observations of each step, [`super::LowDimRecord`] (JSON).
pub const LOWDIM: &str = "/momart/lowdim";
/// The 10-D action applied at each step and the state digest after it, [`super::ActionRecord`].
pub const ACTION: &str = "/momart/action";
/// The operator's input as received, [`super::OperatorInputRecord`] (teleoperation only).
pub const OPERATOR_INPUT: &str = "/momart/operator_input";
/// A task stage reached, [`super::StageRecord`].
pub const STAGE: &str = "/momart/stage";
/// A full [`crate::SimState`] (postcard, its own version inside) every `state_stride` steps and at
/// the last step.
pub const STATE: &str = "/momart/state";

/// Message encoding of [`STATE`]: `SimState::to_bytes`.
pub const STATE_ENCODING: &str = "momart.sim_state.postcard";

/// Name of the metadata record written when the episode starts ([`super::EpisodeHeader`]).
pub const HEADER_METADATA: &str = "momart.episode";
/// Name of the metadata record written when it ends ([`super::EpisodeOutcome`]).
pub const OUTCOME_METADATA: &str = "momart.outcome";

/// Frame names.
pub mod frames {
    /// The kitchen.
    pub const WORLD: &str = "world";
    /// The robot's base.
    pub const BASE: &str = "base_link";
    /// The head camera's optical frame (x right, y down, z forward).
    pub const HEAD_CAMERA: &str = "head_camera";
    /// The wrist camera's optical frame.
    pub const WRIST_CAMERA: &str = "wrist_camera";
}
