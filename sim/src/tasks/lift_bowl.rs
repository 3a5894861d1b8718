//! The warm-up task: a room with a table and a bowl on it.

use rand::Rng;
use rand_chacha::ChaCha8Rng;
use rapier3d::prelude::*;

use super::{Task, TaskContext, TaskSetup};
use crate::kitchen::Layout;
use crate::scene::SceneBuilder;

/// The simple scene of the simulator core: a room with a table and a bowl on it. The task is to
/// pick the bowl up and lift it 10 cm above the table.
#[derive(Clone, Copy, Debug, Default)]
pub struct LiftBowl;

impl LiftBowl {
    /// The task's name.
    pub const NAME: &'static str = "lift-bowl";
    /// Height of the table top (m).
    pub const TABLE_HEIGHT: f32 = 0.75;
    /// Table top size: depth (x), width (y), thickness.
    pub const TABLE_SIZE: [f32; 3] = [0.8, 1.2, 0.04];
    /// Table centre in the world.
    pub const TABLE_CENTRE: [f32; 2] = [0.9, 0.0];
    /// Bowl outer radius and wall height.
    pub const BOWL: [f32; 2] = [0.075, 0.05];

    fn bowl_height(ctx: &TaskContext<'_>) -> Option<f32> {
        ctx.scene.body("bowl").map(|b| ctx.world.bodies[b].translation().z)
    }
}

impl Task for LiftBowl {
    fn name(&self) -> &'static str {
        Self::NAME
    }

    fn stages(&self) -> &'static [&'static str] {
        &["bowl grasped", "bowl lifted"]
    }

    fn build(&self, world: &mut PhysicsWorld, _layout: Layout, rng: &mut ChaCha8Rng) -> TaskSetup {
        let mut b = SceneBuilder::new(world);
        b.room(6.0, 6.0, 2.5);
        let [sx, sy, sz] = Self::TABLE_SIZE;
        b.table("table", Self::TABLE_CENTRE, Vector::new(sx, sy, sz), Self::TABLE_HEIGHT, [0.55, 0.36, 0.22]);
        let near_edge = Self::TABLE_CENTRE[0] - sx * 0.5;
        let bowl_xy = [near_edge + rng.random_range(0.12..0.2), rng.random_range(-0.15..0.15)];
        let [radius, height] = Self::BOWL;
        b.bowl(
            "bowl",
            Vector::new(bowl_xy[0], bowl_xy[1], Self::TABLE_HEIGHT),
            radius,
            height,
            800.0,
            [0.85, 0.15, 0.12],
        );
        let yaw = rng.random_range(-0.1..0.1);
        let robot_pose = Pose::from_parts(
            Vector::new(rng.random_range(-0.05..0.05), rng.random_range(-0.05..0.05), 0.0),
            Rotation::from_rotation_z(yaw),
        );
        TaskSetup { scene: b.finish(), robot_pose }
    }

    fn stage_flags(&self, ctx: &TaskContext<'_>) -> Vec<bool> {
        let grasped = ctx.held.is_some() && ctx.held == ctx.scene.body("bowl");
        let lifted = grasped && Self::bowl_height(ctx).is_some_and(|z| z > Self::TABLE_HEIGHT + 0.1);
        vec![grasped, lifted]
    }

    fn is_success(&self, ctx: &TaskContext<'_>) -> bool {
        self.stage_flags(ctx)[1]
    }
}
