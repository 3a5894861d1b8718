//! Helpers shared by the simulator's integration tests.
#![allow(dead_code)] // Each test file uses a different subset.

use momart_sim::rapier3d::prelude::*;
use momart_sim::servo::action_array;
use momart_sim::{Action, Env, EnvConfig, ObservationSpec};

/// An env of the simple scene without rendering (physics tests do not need images).
pub fn physics_env(seed: u64) -> Env {
    let mut config = EnvConfig::new("lift-bowl");
    config.observe = ObservationSpec::PROPRIO_ONLY;
    Env::new(config, seed).expect("env builds")
}

/// An action from its parts.
pub fn action(base: [f32; 2], translation: [f32; 3], rotation: [f32; 3], grasp: bool, reset: bool) -> Action {
    Action::new(action_array(base, translation, rotation, grasp, reset)).expect("valid action")
}

/// Runs `n` steps of the same action.
pub fn run(env: &mut Env, action: &Action, n: u32) {
    for _ in 0..n {
        env.step(action).expect("step");
    }
}

/// The base pose in the world.
pub fn base_pose(env: &Env) -> Pose {
    *env.world().bodies[env.robot().base].position()
}

/// The base's yaw.
pub fn yaw(pose: &Pose) -> f32 {
    let x = pose.rotation * Vector::X;
    x.y.atan2(x.x)
}

/// The end-effector pose in the base frame.
pub fn ee_in_base(env: &Env) -> Pose {
    momart_sim::controllers::ArmController::end_effector_in_base(env.robot(), env.world())
}

/// Angle between two rotations (rad).
pub fn angle_between(a: Rotation, b: Rotation) -> f32 {
    (a * b.inverse()).to_scaled_axis().length()
}
