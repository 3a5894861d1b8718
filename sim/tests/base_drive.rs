//! The base drives and turns as a differential drive with the robot's limits.
#![allow(clippy::unwrap_used)] // A panic in a test is a failed test, with its message.
mod common;

use common::*;

/// Distance covered in `t` seconds starting from rest, accelerating at `a` to speed `v`.
fn ramped_distance(v: f32, a: f32, t: f32) -> f32 {
    let ramp = v / a;
    if t <= ramp { 0.5 * a * t * t } else { 0.5 * v * ramp + v * (t - ramp) }
}

#[test]
fn drives_about_v_times_t_straight() {
    let mut env = physics_env(1);
    let start = base_pose(&env);
    let steps = 60; // 3 s, backing away from the table toward the far wall
    run(&mut env, &action([-0.5, 0.0], [0.0; 3], [0.0; 3], false, false), steps);
    let end = base_pose(&env);
    let travelled = end.translation - start.translation;
    let heading = start.rotation * momart_sim::rapier3d::prelude::Vector::X;
    let along = -travelled.dot(heading);
    let expected = ramped_distance(0.5, env.config().base.max_linear_accel, steps as f32 / 20.0);
    assert!((along - expected).abs() < 0.05 * expected, "drove {along:.3} m, expected about {expected:.3} m");
    let sideways = (travelled + heading * along).length();
    assert!(sideways < 0.02, "drifted {sideways:.3} m sideways");
    assert!((yaw(&end) - yaw(&start)).abs() < 0.01, "heading changed");
}

#[test]
fn turns_about_w_times_t_in_place() {
    let mut env = physics_env(2);
    let start = base_pose(&env);
    let mut turned = 0.0;
    let mut last = yaw(&start);
    let w = 1.5 * 0.6;
    for _ in 0..40 {
        env.step(&action([0.0, 0.6], [0.0; 3], [0.0; 3], false, false)).unwrap();
        let now = yaw(&base_pose(&env));
        let mut d = now - last;
        if d > std::f32::consts::PI {
            d -= std::f32::consts::TAU;
        } else if d < -std::f32::consts::PI {
            d += std::f32::consts::TAU;
        }
        turned += d;
        last = now;
    }
    let expected = ramped_distance(w, env.config().base.max_angular_accel, 2.0);
    assert!((turned - expected).abs() < 0.05 * expected, "turned {turned:.3} rad, expected about {expected:.3}");
    let moved = (base_pose(&env).translation - start.translation).length();
    assert!(moved < 0.03, "the base moved {moved:.3} m while turning in place");
}

#[test]
fn velocity_saturates_at_the_robot_limit() {
    let mut env = physics_env(3);
    run(&mut env, &action([-1.0, 0.0], [0.0; 3], [0.0; 3], false, false), 36);
    let v = env.proprioception().base_velocity[0];
    assert!((v + 1.0).abs() < 0.05, "full command drives at the 1 m/s limit, got {v}");
}
