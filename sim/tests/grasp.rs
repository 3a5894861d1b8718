//! Assisted grasp: close on the bowl's rim, lift it, carry it, open to drop it.
#![allow(clippy::unwrap_used)] // A panic in a test is a failed test, with its message.
mod common;

use common::*;
use momart_sim::rapier3d::prelude::*;
use momart_sim::servo::arm_deltas_toward;
use momart_sim::{Env, LiftBowl};

/// Drives the end effector to `target_world` with the gripper pointing down and its fingers
/// opening along world x, for at most `steps`; returns the remaining position error.
fn servo_to(env: &mut Env, target_world: Vector, grasp: bool, steps: u32) -> f32 {
    // Gripper x (its approach) down, its y (finger opening) along world x.
    let down =
        Rotation::from_mat3(&momart_sim::rapier3d::glamx::Mat3::from_cols(Vector::NEG_Z, Vector::X, Vector::NEG_Y));
    for _ in 0..steps {
        let base = base_pose(env);
        let target = base.inverse() * Pose::from_parts(target_world, down);
        // Steer the controller's own target (not the lagging hand), so that it stops on the goal.
        let current = match env.controllers().arm.target {
            Some((p, q)) => Pose::from_parts(Vector::from(p), Rotation::from_array(q)),
            None => ee_in_base(env),
        };
        let (dp, dr) = arm_deltas_toward(&env.config().arm, &current, &target, 0.05);
        env.step(&action([0.0; 2], dp, dr, grasp, false)).unwrap();
    }
    let ee = env.world().bodies[env.robot().gripper].translation();
    (ee - target_world).length()
}

#[test]
fn grasp_lift_carry_and_drop_the_bowl() {
    let mut env = physics_env(11);
    let bowl = env.scene().body("bowl").unwrap();
    let start = env.world().bodies[bowl].translation();
    let [radius, height] = LiftBowl::BOWL;
    // The wall segment nearest the robot, its top at table + bottom + wall height.
    let rim_top = LiftBowl::TABLE_HEIGHT + 0.01 + height;
    let rim = Vector::new(start.x - radius + 0.004, start.y, rim_top + 0.02);

    let above = servo_to(&mut env, rim + Vector::new(0.0, 0.0, 0.15), false, 120);
    assert!(above < 0.02, "could not reach above the rim: {above:.3} m off");
    let at = servo_to(&mut env, rim - Vector::new(0.0, 0.0, 0.02), false, 80);
    assert!(at < 0.02, "could not reach the rim: {at:.3} m off");
    servo_to(&mut env, rim - Vector::new(0.0, 0.0, 0.02), true, 30);
    assert!(env.proprioception().grasped, "closing on the rim grasps the bowl");

    let lifted_to = servo_to(&mut env, rim + Vector::new(0.0, 0.0, 0.2), true, 80);
    let z = env.world().bodies[bowl].translation().z;
    assert!(z > start.z + 0.15, "the bowl was lifted to {z:.3} (from {:.3}), hand {lifted_to:.3} m off", start.z);

    // Carry: back away with it.
    let base_before = base_pose(&env).translation;
    let bowl_before = env.world().bodies[bowl].translation();
    run(&mut env, &action([-0.3, 0.0], [0.0; 3], [0.0; 3], true, false), 30);
    let base_moved = base_pose(&env).translation - base_before;
    let bowl_moved = env.world().bodies[bowl].translation() - bowl_before;
    assert!(base_moved.length() > 0.2, "the base moved {:.3} m", base_moved.length());
    assert!((bowl_moved - base_moved).length() < 0.03, "the bowl moved {bowl_moved:?}, the base {base_moved:?}");

    // Open: it drops to the floor.
    run(&mut env, &action([0.0; 2], [0.0; 3], [0.0; 3], false, false), 30);
    assert!(!env.proprioception().grasped);
    let dropped = env.world().bodies[bowl].translation().z;
    assert!(dropped < 0.1, "opened, the bowl fell to the floor: z = {dropped:.3}");
}
