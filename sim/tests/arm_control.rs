//! The end effector follows the normalised deltas; reset returns the arm to its default pose.
#![allow(clippy::unwrap_used)] // A panic in a test is a failed test, with its message.
mod common;

use common::*;
use momart_sim::controllers::{joint_position, robot_multibody};

fn settle(env: &mut momart_sim::Env) {
    run(env, &action([0.0; 2], [0.0; 3], [0.0; 3], false, false), 30);
}

fn translate(axis: usize, sign: f32) {
    let mut env = physics_env(4);
    settle(&mut env);
    let before = ee_in_base(&env);
    let mut delta = [0.0; 3];
    delta[axis] = 0.05 * sign; // 1 cm per step
    run(&mut env, &action([0.0; 2], delta, [0.0; 3], false, false), 15);
    settle(&mut env);
    let after = ee_in_base(&env);
    let moved = after.translation - before.translation;
    let along = moved.to_array()[axis] * sign;
    assert!(along > 0.1, "axis {axis}: moved only {along:.3} m along the command ({moved:?})");
    let off_axis = (moved.length_squared() - along * along).max(0.0).sqrt();
    assert!(off_axis < 0.3 * along, "axis {axis}: {off_axis:.3} m off the commanded axis");
    let turned = angle_between(after.rotation, before.rotation).to_degrees();
    assert!(turned < 5.0, "axis {axis}: orientation drifted {turned:.1} degrees");
}

#[test]
fn plus_x_moves_the_gripper_forward_keeping_its_orientation() {
    translate(0, 1.0);
}

#[test]
fn plus_z_moves_the_gripper_up_keeping_its_orientation() {
    translate(2, 1.0);
}

#[test]
fn plus_y_moves_the_gripper_left() {
    // Toward the image centre: the default pose is to the right, near the head camera's edge.
    translate(1, 1.0);
}

#[test]
fn a_rotation_command_rotates_the_gripper_about_that_axis() {
    let mut env = physics_env(5);
    settle(&mut env);
    let before = ee_in_base(&env);
    // 0.05 of 0.5 rad per step about base z, for 10 steps: 0.25 rad.
    run(&mut env, &action([0.0; 2], [0.0; 3], [0.0, 0.0, 0.05], false, false), 10);
    settle(&mut env);
    let after = ee_in_base(&env);
    let rotation = (after.rotation * before.rotation.inverse()).to_scaled_axis();
    assert!((rotation.z - 0.25).abs() < 0.05, "turned {rotation:?} about base z, expected 0.25 rad");
    assert!(rotation.x.abs() < 0.05 && rotation.y.abs() < 0.05, "turned about other axes: {rotation:?}");
    let moved = (after.translation - before.translation).length();
    assert!(moved < 0.03, "the gripper moved {moved:.3} m while rotating");
}

#[test]
fn reset_returns_to_the_default_pose_within_three_seconds() {
    let mut env = physics_env(6);
    // Move the arm well away: up, sideways and rotated.
    run(&mut env, &action([0.0; 2], [0.0, 0.05, 0.05], [0.0, 0.05, 0.0], false, false), 30);
    let default = env.config().arm.default_pose;
    let robot = env.robot().clone();
    let max_error = |env: &momart_sim::Env| {
        let mb = robot_multibody(env.world(), &robot);
        robot.ik_joints().zip(default).map(|(j, q)| (joint_position(mb, j) - q).abs()).fold(0.0f32, f32::max)
    };
    assert!(max_error(&env) > 0.2, "the arm left its default pose first ({:.3})", max_error(&env));
    let mut steps = 0;
    while max_error(&env) > 0.02 {
        env.step(&action([0.0; 2], [0.3, 0.0, 0.0], [0.0; 3], false, true)).unwrap();
        steps += 1;
        assert!(steps <= 60, "not at the default pose after 3 s: max joint error {:.3}", max_error(&env));
    }
}
