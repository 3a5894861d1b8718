//! The head tilts by itself to keep the end effector in the head camera's image.
#![allow(clippy::unwrap_used)] // A panic in a test is a failed test, with its message.
mod common;

use common::*;
use momart_sim::Env;

/// The end effector's normalised image coordinates in the head camera, `[-1, 1]` inside.
fn ee_in_image(env: &Env) -> [f32; 2] {
    let camera = env.robot().head_camera.world_pose(&env.world().bodies);
    let p = camera.inverse_transform_point(env.world().bodies[env.robot().gripper].translation());
    assert!(p.x > 0.0, "the end effector is behind the head camera");
    let k = env.config().camera;
    let [u, v] = k.project([-p.y, -p.z, p.x]);
    let (hw, hh) = (k.width as f32 * 0.5, k.height as f32 * 0.5);
    [(u - hw) / hw, (v - hh) / hh]
}

#[test]
fn the_end_effector_stays_in_view_while_the_arm_goes_up_and_down() {
    let mut env = physics_env(12);
    let tilt_at_start = env.proprioception().head_joints[1];
    let mut tilts = Vec::new();
    for (dz, steps) in [(0.05, 50), (-0.05, 100), (0.05, 50)] {
        for _ in 0..steps {
            env.step(&action([0.0; 2], [0.0, 0.01, dz], [0.0; 3], false, false)).unwrap();
            let [x, y] = ee_in_image(&env);
            assert!(x.abs() <= 1.0 && y.abs() <= 1.0, "end effector left the image at ({x:.2}, {y:.2})");
            tilts.push(env.proprioception().head_joints[1]);
        }
    }
    let (lo, hi) = tilts.iter().fold((f32::MAX, f32::MIN), |(lo, hi), t| (lo.min(*t), hi.max(*t)));
    assert!(hi - lo > 0.3, "the head tilted by itself (tilt {lo:.2}..{hi:.2}, from {tilt_at_start:.2})");
    assert!(env.proprioception().head_joints[0].abs() < 0.01, "pan stays fixed");
}
