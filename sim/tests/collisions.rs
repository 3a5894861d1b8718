//! The base and the arm cannot pass through furniture or walls.
#![allow(clippy::unwrap_used)] // A panic in a test is a failed test, with its message.
mod common;

use common::*;
use momart_sim::Env;

/// The deepest penetration (m) of any robot collider into the named scene object.
fn deepest_penetration(env: &Env, object: &str) -> f32 {
    let body = env.scene().body(object).unwrap();
    let world = env.world();
    let mut deepest = 0.0f32;
    for &c in world.bodies[body].colliders() {
        for pair in world.contact_pairs_with(c) {
            let other = if pair.collider1 == c { pair.collider2 } else { pair.collider1 };
            if !env.robot().colliders.contains(&other) {
                continue;
            }
            for m in pair.manifolds() {
                for p in &m.points {
                    deepest = deepest.max(-p.dist);
                }
            }
        }
    }
    deepest
}

#[test]
fn the_base_stops_at_the_table() {
    let mut env = physics_env(31);
    run(&mut env, &action([0.5, 0.0], [0.0; 3], [0.0; 3], false, false), 60);
    let before = base_pose(&env).translation;
    run(&mut env, &action([0.5, 0.0], [0.0; 3], [0.0; 3], false, false), 20);
    let crept = (base_pose(&env).translation - before).length();
    assert!(crept < 0.01, "the base kept going into the table: {crept:.3} m");
    let depth = deepest_penetration(&env, "table");
    assert!(depth < 0.01, "the robot is {depth:.3} m inside the table");
}

#[test]
fn the_base_stops_at_a_wall() {
    let mut env = physics_env(32);
    run(&mut env, &action([-1.0, 0.0], [0.0; 3], [0.0; 3], false, false), 100);
    let x = base_pose(&env).translation.x;
    assert!(x > -3.0 + 0.28 - 0.01, "the base (radius 0.28) passed into the west wall: x = {x:.3}");
    let depth = deepest_penetration(&env, "wall_west");
    assert!(depth < 0.01, "the robot is {depth:.3} m inside the wall");
}

#[test]
fn the_arm_cannot_push_through_the_table_top() {
    let mut env = physics_env(33);
    // Down, hard, for 4 s: the workspace allows z down to 0.2 m, below the table top.
    run(&mut env, &action([0.0; 2], [0.02, 0.0, -0.5], [0.0; 3], false, false), 80);
    let world = env.world();
    let lowest = [env.robot().gripper].iter().map(|b| world.bodies[*b].translation().z).fold(f32::MAX, f32::min);
    assert!(lowest > 0.74 - 0.05, "the gripper went through the table top: z = {lowest:.3}");
    let depth = deepest_penetration(&env, "table");
    assert!(depth < 0.01, "the arm is {depth:.3} m inside the table");
}

#[test]
fn contacts_name_the_robot_link_and_what_it_touches() {
    let mut env = physics_env(31);
    run(&mut env, &action([0.0, 0.0], [0.0; 3], [0.0; 3], false, false), 5);
    assert!(env.robot_contacts().is_empty(), "standing free: {:?}", env.robot_contacts());
    run(&mut env, &action([0.5, 0.0], [0.0; 3], [0.0; 3], false, false), 80);
    let contacts = env.robot_contacts();
    let table = contacts.iter().find(|c| c.object == "table").unwrap_or_else(|| panic!("{contacts:?}"));
    assert!(table.impulse > 0.0, "pushing into it: {table:?}");
    assert!(!table.robot_link.is_empty());
}
