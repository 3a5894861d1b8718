//! The kitchen's five tasks: randomisation, stage and success predicates, and the articulated
//! furniture's limits.
#![allow(clippy::unwrap_used)] // A panic in a test is a failed test, with its message.
mod common;

use std::f32::consts::FRAC_PI_2;

use common::*;
use momart_sim::kitchen::{self, names};
use momart_sim::rapier3d::prelude::*;
use momart_sim::{Action, Env, EnvConfig, Layout, MOMART_TASKS, ObservationSpec, TaskContext};

fn kitchen_env(task: &str, layout: Layout, seed: u64) -> Env {
    let mut config = EnvConfig::new(task);
    config.layout = layout;
    config.observe = ObservationSpec::PROPRIO_ONLY;
    Env::new(config, seed).unwrap()
}

fn pose_of(env: &Env, name: &str) -> Pose {
    *env.world().bodies[env.scene().body(name).unwrap()].position()
}

/// Puts a named object at `pose`, at rest.
fn put(env: &mut Env, name: &str, pose: Pose) {
    let body = env.scene().body(name).unwrap();
    let b = &mut env.world_mut().bodies[body];
    b.set_position(pose, true);
    b.set_linvel(Vector::ZERO, true);
    b.set_angvel(Vector::ZERO, true);
}

/// Puts a named object upright at the floor of a named region.
fn put_in(env: &mut Env, name: &str, region: &str) {
    let r = env.scene().region(region).unwrap().clone();
    let floor = r.world_pose(env.world()).transform_point(Vector::new(0.0, 0.0, -r.half_extents.z + 0.011));
    put(env, name, Pose::from_translation(floor));
}

fn open(env: &mut Env, part: &str, fraction: f32) {
    let a = env.scene().articulation(part).unwrap().clone();
    a.set_opening(env.world_mut(), a.range[0] + fraction * (a.range[1] - a.range[0]));
}

/// The task's stage flags and success, judged with `held` in the gripper.
fn judge(env: &Env, held: Option<&str>) -> (Vec<bool>, bool) {
    let ctx = TaskContext {
        world: env.world(),
        scene: env.scene(),
        robot: env.robot(),
        held: held.map(|n| env.scene().body(n).unwrap()),
    };
    (env.task().stage_flags(&ctx), env.task().is_success(&ctx))
}

#[test]
fn every_task_builds_in_both_layouts_with_nothing_reached_at_reset() {
    for task in MOMART_TASKS {
        for layout in Layout::ALL {
            let env = kitchen_env(task, layout, 3);
            let (flags, success) = env.evaluate();
            assert_eq!(flags.len(), env.task().stages().len());
            assert!(flags.iter().all(|f| !f), "{task} {layout}: stages hold at reset: {flags:?}");
            assert!(!success, "{task} {layout} is solved at reset");
            for part in [names::DISHWASHER, names::DRESSER, names::SINK, names::TABLE, names::TRASH_CAN] {
                assert!(env.scene().landmark(part).is_some(), "{task}: no landmark {part}");
            }
        }
    }
}

#[test]
fn the_shifted_layout_moves_the_dishwasher_dresser_and_sink() {
    let standard = kitchen_env("table-cleanup-to-sink", Layout::Standard, 1);
    let shifted = kitchen_env("table-cleanup-to-sink", Layout::Shifted, 1);
    for part in [names::DISHWASHER, names::DRESSER, names::SINK] {
        let a = standard.scene().landmark(part).unwrap().pose.translation;
        let b = shifted.scene().landmark(part).unwrap().pose.translation;
        assert!((a - b).length() > 1.0, "{part} stayed at {a:?}");
    }
    let table = |e: &Env| e.scene().landmark(names::TABLE).unwrap().pose.translation;
    assert_eq!(table(&standard), table(&shifted), "the table does not move");
}

#[test]
fn randomisation_differs_across_seeds_and_repeats_for_the_same_seed() {
    for task in MOMART_TASKS {
        let a = kitchen_env(task, Layout::Standard, 5);
        let b = kitchen_env(task, Layout::Standard, 5);
        assert_eq!(a.digest(), b.digest(), "{task}: the same seed gave another episode");
        let mut bowls = Vec::new();
        let mut starts = Vec::new();
        for seed in 0..6 {
            let env = kitchen_env(task, Layout::Standard, seed);
            bowls.push(pose_of(&env, names::BOWL).translation);
            starts.push(base_pose(&env));
        }
        for i in 1..bowls.len() {
            assert!((bowls[i] - bowls[0]).length() > 1e-3, "{task}: seed {i} put the bowl where seed 0 did");
            assert!((starts[i].translation - starts[0].translation).length() > 1e-3, "{task}: same start");
        }
    }
    for task in ["table-cleanup-to-dishwasher", "table-cleanup-to-sink"] {
        let cans: Vec<Vector> =
            (0..4).map(|s| pose_of(&kitchen_env(task, Layout::Standard, s), names::TRASH_CAN).translation).collect();
        assert!(cans.windows(2).all(|w| (w[0] - w[1]).length() > 1e-3), "{task}: the trash can did not move: {cans:?}");
    }
    // The bowl's drawer varies with the seed.
    let drawers: std::collections::BTreeSet<&str> = (0..12)
        .map(|s| {
            let env = kitchen_env("table-setup-from-dresser", Layout::Standard, s);
            let bowl = pose_of(&env, names::BOWL).translation;
            kitchen::DRAWERS
                .iter()
                .map(|(d, _)| *d)
                .find(|d| env.scene().region(&names::inside_of(d)).unwrap().contains(env.world(), bowl))
                .expect("the bowl starts in a drawer")
        })
        .collect();
    assert_eq!(drawers.len(), 3, "every drawer holds the bowl for some seed: {drawers:?}");
}

#[test]
fn cleanup_to_dishwasher_stages_and_success() {
    let mut env = kitchen_env("table-cleanup-to-dishwasher", Layout::Standard, 2);
    assert_eq!(judge(&env, Some(names::BOWL)).0, [true, false, false, false, false]);
    put_in(&mut env, names::TRASH, names::TRASH_CAN_INSIDE);
    open(&mut env, names::DISHWASHER_DOOR, 1.0);
    assert_eq!(judge(&env, None).0, [false, true, true, false, false]);
    open(&mut env, names::DISHWASHER_TRAY, 1.0);
    assert!(!judge(&env, None).1, "the bowl is still on the table");
    put_in(&mut env, names::BOWL, &names::inside_of(names::DISHWASHER_TRAY));
    assert_eq!(judge(&env, None), (vec![false, true, true, true, true], true));
    assert!(!judge(&env, Some(names::BOWL)).1, "a bowl still held is not put away");
}

#[test]
fn cleanup_to_sink_stages_and_success() {
    let mut env = kitchen_env("table-cleanup-to-sink", Layout::Shifted, 2);
    put_in(&mut env, names::BOWL, names::SINK_BASIN);
    assert_eq!(judge(&env, None), (vec![false, false, true], false), "the trash is not emptied yet");
    put_in(&mut env, names::TRASH, names::TRASH_CAN_INSIDE);
    assert_eq!(judge(&env, None), (vec![false, true, true], true));
}

#[test]
fn setup_from_dresser_stages_and_success() {
    let mut env = kitchen_env("table-setup-from-dresser", Layout::Standard, 4);
    let bowl = pose_of(&env, names::BOWL).translation;
    let (with_bowl, without): (Vec<&str>, Vec<&str>) = kitchen::DRAWERS
        .iter()
        .map(|(d, _)| *d)
        .partition(|d| env.scene().region(&names::inside_of(d)).unwrap().contains(env.world(), bowl));
    open(&mut env, without[0], 1.0);
    assert_eq!(judge(&env, None).0, [true, false, false, false], "an empty drawer is open");
    open(&mut env, without[0], 0.0);
    open(&mut env, with_bowl[0], 1.0);
    put_in(&mut env, names::BOWL, &names::inside_of(with_bowl[0]));
    assert_eq!(judge(&env, Some(names::BOWL)).0, [true, true, true, false]);
    put_in(&mut env, names::BOWL, names::TABLE_TOP);
    assert_eq!(judge(&env, None), (vec![true, false, false, true], true));
}

#[test]
fn setup_from_dishwasher_stages_and_success() {
    let mut env = kitchen_env("table-setup-from-dishwasher", Layout::Shifted, 4);
    open(&mut env, names::DISHWASHER_DOOR, 1.0);
    open(&mut env, names::DISHWASHER_TRAY, 1.0);
    assert_eq!(judge(&env, Some(names::BOWL)).0, [true, true, true, false]);
    put_in(&mut env, names::BOWL, names::TABLE_TOP);
    assert_eq!(judge(&env, None), (vec![true, true, false, true], true));
    // Tipped over, it is not set.
    let p = pose_of(&env, names::BOWL);
    put(
        &mut env,
        names::BOWL,
        Pose::from_parts(p.translation + Vector::Z * 0.08, Rotation::from_rotation_x(FRAC_PI_2)),
    );
    assert!(!judge(&env, None).1);
}

#[test]
fn unload_dishwasher_stages_and_success() {
    let mut env = kitchen_env("unload-dishwasher-to-dresser", Layout::Standard, 4);
    let tray = env.scene().articulation(names::DISHWASHER_TRAY).unwrap().open_fraction(env.world());
    assert!(tray > 0.99, "the tray starts out: {tray}");
    let region = names::inside_of(names::DISHWASHER_TRAY);
    assert!(env.scene().region(&region).unwrap().contains(env.world(), pose_of(&env, names::BOWL).translation));
    open(&mut env, names::DRAWER_TOP, 1.0);
    assert_eq!(judge(&env, Some(names::BOWL)).0, [true, true, false]);
    put_in(&mut env, names::BOWL, &names::inside_of(names::DRAWER_MIDDLE));
    assert!(!judge(&env, None).1, "the middle drawer is not the top one");
    put_in(&mut env, names::BOWL, &names::inside_of(names::DRAWER_TOP));
    assert_eq!(judge(&env, None), (vec![false, true, true], true));
}

/// Pushes an articulated part along its axis with `force` (N, or N m for a door) for `steps`.
fn push(env: &mut Env, part: &str, force: f32, steps: u32) {
    let a = env.scene().articulation(part).unwrap().clone();
    for _ in 0..steps {
        let frame = *env.world().bodies[a.parent].position();
        let axis = frame.rotation * a.axis;
        let child = &mut env.world_mut().bodies[a.child];
        child.reset_forces(true);
        child.reset_torques(true);
        match a.kind {
            momart_sim::scene::ArticulationKind::Prismatic => child.add_force(axis * force, true),
            momart_sim::scene::ArticulationKind::Revolute => child.add_torque(axis * force, true),
        }
        env.step(&Action::IDLE).unwrap();
    }
    let child = &mut env.world_mut().bodies[a.child];
    child.reset_forces(true);
    child.reset_torques(true);
}

#[test]
fn articulated_parts_move_only_within_their_limits() {
    let mut env = kitchen_env("table-setup-from-dresser", Layout::Standard, 0);
    let parts =
        [names::DRAWER_TOP, names::DRAWER_MIDDLE, names::DRAWER_BOTTOM, names::DISHWASHER_DOOR, names::DISHWASHER_TRAY];
    open(&mut env, names::DISHWASHER_DOOR, 1.0);
    for part in parts {
        let a = env.scene().articulation(part).unwrap().clone();
        push(&mut env, part, 60.0, 40);
        let q = a.opening(env.world());
        assert!((q - a.range[1]).abs() < 0.02, "{part} pushed open stops at {q} (limit {})", a.range[1]);
        push(&mut env, part, -60.0, 40);
        let q = a.opening(env.world());
        assert!(q > a.range[0] - 0.02, "{part} pushed closed goes past its limit to {q}");
        if part == names::DISHWASHER_DOOR {
            open(&mut env, part, 1.0);
        }
    }
}

#[test]
fn a_half_open_drawer_stays_put_and_the_dishwasher_door_drops_open_once_pulled() {
    let mut env = kitchen_env("table-setup-from-dresser", Layout::Standard, 0);
    open(&mut env, names::DRAWER_MIDDLE, 0.5);
    run(&mut env, &Action::IDLE, 40);
    let f = env.scene().articulation(names::DRAWER_MIDDLE).unwrap().open_fraction(env.world());
    assert!((f - 0.5).abs() < 0.02, "friction holds the drawer: {f}");

    let door = env.scene().articulation(names::DISHWASHER_DOOR).unwrap().clone();
    run(&mut env, &Action::IDLE, 40);
    assert!(door.opening(env.world()).abs() < 0.01, "a closed door stays closed");
    door.set_opening(env.world_mut(), 0.4);
    run(&mut env, &Action::IDLE, 60);
    let q = door.opening(env.world());
    assert!((q - FRAC_PI_2).abs() < 0.05, "pulled 23 degrees open, the door drops to horizontal: {q}");
}

#[test]
fn the_bowl_stays_in_the_tray_when_it_is_pulled_out_and_pushed_back_in() {
    let mut env = kitchen_env("table-setup-from-dishwasher", Layout::Standard, 6);
    let region = env.scene().region(&names::inside_of(names::DISHWASHER_TRAY)).unwrap().clone();
    let tray = env.scene().articulation(names::DISHWASHER_TRAY).unwrap().clone();
    open(&mut env, names::DISHWASHER_DOOR, 1.0);
    push(&mut env, names::DISHWASHER_TRAY, 25.0, 40);
    assert!(tray.open_fraction(env.world()) > 0.95, "pulled out");
    assert!(region.contains(env.world(), pose_of(&env, names::BOWL).translation), "the bowl came out with the tray");
    push(&mut env, names::DISHWASHER_TRAY, -25.0, 40);
    assert!(tray.open_fraction(env.world()) < 0.05, "pushed back in");
    run(&mut env, &Action::IDLE, 10);
    assert!(region.contains(env.world(), pose_of(&env, names::BOWL).translation), "the bowl went in with the tray");
    assert!(env.evaluate().0[0], "the door is still open");
}
