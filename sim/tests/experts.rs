//! The scripted experts solve every task, in both kitchens, acting only through the 10-D action.
//! (`momart-sim experts` measures them over many seeds; these are a few fixed ones.)
#![allow(clippy::unwrap_used)] // A panic in a test is a failed test, with its message.

use momart_sim::expert::{Expert, ExpertMode, run_expert};
use momart_sim::{Env, EnvConfig, Layout, ObservationSpec};

fn solve(task: &str, layout: Layout, seed: u64, mode: ExpertMode) -> (momart_sim::expert::ExpertEpisode, u32) {
    let mut config = EnvConfig::new(task);
    config.layout = layout;
    config.observe = ObservationSpec::PROPRIO_ONLY;
    let mut env = Env::new(config, seed).unwrap();
    let horizon = env.task().horizon();
    let stages = env.task().stages().len();
    let expert = Expert::new(&env, mode, seed).unwrap();
    let episode = run_expert(&mut env, expert).unwrap();
    if mode == ExpertMode::Expert {
        assert!(episode.success, "{task} ({layout}, seed {seed}) not solved: {episode:?}");
        assert_eq!(episode.stages.len(), stages, "{task}: every stage is reached: {:?}", episode.stages);
    }
    assert!(episode.steps <= horizon, "{task}: {} steps, horizon {horizon}", episode.steps);
    (episode, horizon)
}

macro_rules! expert_solves {
    ($($name:ident: $task:literal,)*) => {$(
        #[test]
        fn $name() {
            solve($task, Layout::Standard, 1, ExpertMode::Expert);
            solve($task, Layout::Shifted, 2, ExpertMode::Expert);
        }
    )*};
}

expert_solves! {
    table_cleanup_to_dishwasher: "table-cleanup-to-dishwasher",
    table_cleanup_to_sink: "table-cleanup-to-sink",
    table_setup_from_dresser: "table-setup-from-dresser",
    table_setup_from_dishwasher: "table-setup-from-dishwasher",
    unload_dishwasher_to_dresser: "unload-dishwasher-to-dresser",
}

#[test]
fn the_suboptimal_demonstrator_takes_longer_than_the_expert() {
    let (expert, _) = solve("unload-dishwasher-to-dresser", Layout::Standard, 3, ExpertMode::Expert);
    let (suboptimal, _) = solve("unload-dishwasher-to-dresser", Layout::Standard, 3, ExpertMode::Suboptimal);
    assert!(suboptimal.steps > expert.steps, "suboptimal {} steps, expert {} steps", suboptimal.steps, expert.steps);
}

#[test]
fn an_expert_episode_is_the_same_every_time() {
    let a = solve("table-cleanup-to-sink", Layout::Standard, 4, ExpertMode::Suboptimal).0;
    let b = solve("table-cleanup-to-sink", Layout::Standard, 4, ExpertMode::Suboptimal).0;
    assert_eq!(a, b);
}

/// The fingers' room beside the rim held, as the expert needs it (`grasps::FINGER_ROOM`).
const FINGER_ROOM: f32 = 0.06;

#[test]
fn the_expert_holds_the_bowl_by_its_left_rim_unless_a_wall_is_in_the_way() {
    use momart_sim::kitchen::names;
    use rapier3d::prelude::Vector;
    // Seeds whose bowls stand with room to spare on the left (5, 7) and without (8, 12).
    for seed in [5, 7, 8, 12] {
        let mut config = EnvConfig::new("table-setup-from-dishwasher");
        config.observe = ObservationSpec::PROPRIO_ONLY;
        let mut env = Env::new(config, seed).unwrap();
        let mut expert = Expert::new(&env, ExpertMode::Expert, seed).unwrap();
        let bowl_body = env.scene().body(names::BOWL).unwrap();
        while env.controllers().gripper.attached.map(|a| a.object) != Some(bowl_body) {
            assert!(env.step_count() < env.task().horizon(), "seed {seed}: the bowl is never grasped");
            env.step(&expert.act(&env)).unwrap();
        }
        let bodies = &env.world().bodies;
        let left = bodies[env.robot().base].position().rotation * Vector::Y;
        let bowl = bodies[bowl_body].translation();
        let held_left = (bodies[env.robot().gripper].translation() - bowl).dot(left) > 0.0;
        // The room between the bowl's left rim (7.5 cm out) and the tray's wall on that side.
        let tray = env.scene().region(&names::inside_of(names::DISHWASHER_TRAY)).unwrap();
        let pose = tray.world_pose(env.world());
        let half = tray.half_extents;
        let width =
            half.x * (pose.rotation * Vector::X).dot(left).abs() + half.y * (pose.rotation * Vector::Y).dot(left).abs();
        let room = width - (bowl - pose.translation).dot(left) - 0.075;
        assert!((room - FINGER_ROOM).abs() > 0.01, "seed {seed}: room {room} too near the threshold to tell");
        assert_eq!(held_left, room >= FINGER_ROOM, "seed {seed}: room {room:.3} on the left");
    }
}
