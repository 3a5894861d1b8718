//! The paper's 10-D teleoperation action and its validation.

use serde::{Deserialize, Serialize};

use crate::error::{SimError, SimResult};

/// Number of entries in an [`Action`].
pub const ACTION_DIM: usize = 10;

/// Names of the action entries, in order.
pub const ACTION_NAMES: [&str; ACTION_DIM] =
    ["v_lin", "v_ang", "dx", "dy", "dz", "dax", "day", "daz", "grasp", "reset"];

/// The index of `grasp`, the gripper command read by its sign.
pub const GRASP_ENTRY: usize = 8;

/// The index of `reset`, the arm-reset command read by its sign.
pub const RESET_ENTRY: usize = 9;

/// One 20 Hz command: `[v_lin, v_ang, dx, dy, dz, dax, day, daz, grasp, reset]`.
///
/// Every entry is normalised to `[-1, 1]`:
/// - `v_lin`, `v_ang`: base velocity as a fraction of the robot's limits.
/// - `dx, dy, dz`: end-effector translation this step, in the base frame, as a fraction of the
///   per-step limit ([`crate::ArmConfig::max_step_translation`]).
/// - `dax, day, daz`: end-effector rotation this step (axis-angle, base frame), as a fraction of
///   [`crate::ArmConfig::max_step_rotation`].
/// - `grasp > 0` closes the gripper, `<= 0` opens it.
/// - `reset > 0` moves the arm to its default pose and overrides the six deltas.
///
/// Build one with [`Action::new`] (or [`Action::from_slice`]): NaN or infinite entries are
/// refused, and out-of-range entries are clamped to `[-1, 1]` one by one (the documented rule:
/// each entry saturates independently, so a too-large command means "as fast as allowed").
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Action([f32; ACTION_DIM]);

impl Action {
    /// The zero action: stand still, gripper open, no reset.
    pub const IDLE: Self = Self([0.0; ACTION_DIM]);

    /// Validates and clamps a raw action.
    pub fn new(raw: [f32; ACTION_DIM]) -> SimResult<Self> {
        Self::from_slice(&raw)
    }

    /// Validates and clamps a raw action given as a slice (from a policy or the network).
    pub fn from_slice(raw: &[f32]) -> SimResult<Self> {
        if raw.len() != ACTION_DIM {
            return Err(SimError::ActionLength { expected: ACTION_DIM, got: raw.len() });
        }
        let mut out = [0.0; ACTION_DIM];
        for (index, (&value, slot)) in raw.iter().zip(out.iter_mut()).enumerate() {
            if !value.is_finite() {
                return Err(SimError::ActionNotFinite { index, name: ACTION_NAMES[index], value });
            }
            *slot = value.clamp(-1.0, 1.0);
        }
        Ok(Self(out))
    }

    /// The clamped entries.
    pub fn as_array(&self) -> &[f32; ACTION_DIM] {
        &self.0
    }

    /// Normalised base command `(v_lin, v_ang)`.
    pub fn base(&self) -> [f32; 2] {
        [self.0[0], self.0[1]]
    }

    /// Normalised end-effector translation delta.
    pub fn translation(&self) -> [f32; 3] {
        [self.0[2], self.0[3], self.0[4]]
    }

    /// Normalised end-effector rotation delta (axis-angle).
    pub fn rotation(&self) -> [f32; 3] {
        [self.0[5], self.0[6], self.0[7]]
    }

    /// Whether the gripper is commanded closed.
    pub fn grasp(&self) -> bool {
        self.0[GRASP_ENTRY] > 0.0
    }

    /// Whether the arm is commanded back to its default pose.
    pub fn reset(&self) -> bool {
        self.0[RESET_ENTRY] > 0.0
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn refuses_wrong_length() {
        let err = Action::from_slice(&[0.0; 9]).unwrap_err();
        assert!(matches!(err, SimError::ActionLength { expected: 10, got: 9 }));
        assert!(Action::from_slice(&[0.0; 11]).is_err());
    }

    #[test]
    fn refuses_non_finite_and_names_the_entry() {
        let mut raw = [0.0; ACTION_DIM];
        raw[4] = f32::NAN;
        let err = Action::new(raw).unwrap_err();
        assert!(err.to_string().contains("dz"), "{err}");
        raw[4] = f32::INFINITY;
        assert!(Action::new(raw).is_err());
    }

    #[test]
    fn clamps_each_entry_independently() {
        let raw = [2.0, -3.0, 0.5, 0.0, 0.0, 0.0, 0.0, 0.0, 7.0, -0.2];
        let action = Action::new(raw).unwrap();
        assert_eq!(action.base(), [1.0, -1.0]);
        assert_eq!(action.translation(), [0.5, 0.0, 0.0]);
        assert!(action.grasp());
        assert!(!action.reset());
    }
}
