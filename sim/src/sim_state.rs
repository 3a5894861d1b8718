//! A full, serialisable snapshot of the simulation, and its stable digest.

use serde::{Deserialize, Serialize};

use crate::controllers::{ArmController, BaseController, GripperController, HeadController};
use crate::error::{SimError, SimResult};
use crate::kitchen::Layout;

/// Version of the [`SimState`] encoding; bumped whenever it changes incompatibly.
pub const SIM_STATE_VERSION: u32 = 2;

/// The controllers' state: everything besides physics that the next step depends on.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ControllerState {
    /// Base velocity ramp.
    pub base: BaseController,
    /// Arm targets.
    pub arm: ArmController,
    /// Head targets.
    pub head: HeadController,
    /// Gripper and held object.
    pub gripper: GripperController,
}

/// Everything needed to continue an episode exactly where it was: restore it with
/// `Env::restore` and the following steps are bit for bit those the original would have taken.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct SimState {
    /// [`SIM_STATE_VERSION`] of the encoder.
    pub version: u32,
    /// The task's name.
    pub task: String,
    /// The kitchen layout.
    pub layout: Layout,
    /// The seed the episode was reset with.
    pub seed: u64,
    /// Steps taken since the reset.
    pub step: u32,
    /// Stages reached so far, one flag per task stage.
    pub stages_reached: Vec<bool>,
    /// Controller state.
    pub controllers: ControllerState,
    /// The rapier world (bodies, colliders, joints, contacts, islands), postcard-encoded.
    pub physics: Vec<u8>,
}

impl SimState {
    /// Encodes the state (postcard).
    pub fn to_bytes(&self) -> SimResult<Vec<u8>> {
        postcard::to_stdvec(self).map_err(|e| SimError::InvalidState(e.to_string()))
    }

    /// Decodes a state written by [`SimState::to_bytes`]; a state of another version is refused.
    pub fn from_bytes(bytes: &[u8]) -> SimResult<Self> {
        let state: Self = postcard::from_bytes(bytes).map_err(|e| SimError::InvalidState(e.to_string()))?;
        if state.version != SIM_STATE_VERSION {
            return Err(SimError::InvalidState(format!(
                "state version {} but this simulator reads version {SIM_STATE_VERSION}",
                state.version
            )));
        }
        Ok(state)
    }
}
