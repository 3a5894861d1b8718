//! Turning a desired end-effector pose into the normalised action deltas that reach it: what a
//! scripted demonstrator (or a test) uses to act only through the 10-D action.

use rapier3d::prelude::*;

use crate::controllers::ArmConfig;

/// Translation and rotation deltas that move the end effector from `current` toward `target`
/// (both in the base frame), at most `max_delta` (a fraction of the per-step limits) per step.
pub fn arm_deltas_toward(config: &ArmConfig, current: &Pose, target: &Pose, max_delta: f32) -> ([f32; 3], [f32; 3]) {
    let clamp_norm = |v: Vector| if v.length() > max_delta { v.normalize() * max_delta } else { v };
    let dp = clamp_norm((target.translation - current.translation) / config.max_step_translation);
    let dr = clamp_norm((target.rotation * current.rotation.inverse()).to_scaled_axis() / config.max_step_rotation);
    (dp.to_array(), dr.to_array())
}

/// The 10-D action array with the given parts.
pub fn action_array(base: [f32; 2], translation: [f32; 3], rotation: [f32; 3], grasp: bool, reset: bool) -> [f32; 10] {
    [
        base[0],
        base[1],
        translation[0],
        translation[1],
        translation[2],
        rotation[0],
        rotation[1],
        rotation[2],
        if grasp { 1.0 } else { -1.0 },
        if reset { 1.0 } else { -1.0 },
    ]
}
