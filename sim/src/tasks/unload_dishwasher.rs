//! Unload Dishwasher to Dresser: take the bowl from the open dishwasher's tray and put it in the
//! dresser's top drawer.

use std::f32::consts::FRAC_PI_2;

use rand_chacha::ChaCha8Rng;
use rapier3d::prelude::*;

use super::{Task, TaskContext, TaskSetup, placement};
use crate::kitchen::{self, Layout, names};
use crate::scene::SceneBuilder;

/// The unload task. The dishwasher starts open with its tray out. Randomised: the robot's start
/// and the bowl's place in the tray.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct UnloadDishwasher;

impl UnloadDishwasher {
    /// The task's name.
    pub const NAME: &'static str = "unload-dishwasher-to-dresser";
}

impl Task for UnloadDishwasher {
    fn name(&self) -> &'static str {
        Self::NAME
    }

    fn stages(&self) -> &'static [&'static str] {
        &["bowl grasped", "top drawer open", "bowl in drawer"]
    }

    fn build(&self, world: &mut PhysicsWorld, layout: Layout, rng: &mut ChaCha8Rng) -> TaskSetup {
        let mut b = SceneBuilder::new(world);
        kitchen::build_kitchen(&mut b, layout, kitchen::TRASH_CAN_DEFAULT);
        for (part, opening) in [(names::DISHWASHER_DOOR, FRAC_PI_2), (names::DISHWASHER_TRAY, kitchen::TRAY_TRAVEL)] {
            let articulation = b.scene().articulation(part).cloned().expect("the kitchen has it");
            articulation.set_opening(b.world_mut(), opening);
        }
        let bowl = placement::bowl_in_part(&mut b, &names::inside_of(names::DISHWASHER_TRAY), rng);
        placement::bowl(&mut b, bowl);
        let robot_pose = placement::robot_start(rng);
        TaskSetup { scene: b.finish(), robot_pose }
    }

    fn stage_flags(&self, ctx: &TaskContext<'_>) -> Vec<bool> {
        vec![ctx.bowl_grasped(), ctx.is_open(names::DRAWER_TOP), self.is_success(ctx)]
    }

    fn is_success(&self, ctx: &TaskContext<'_>) -> bool {
        ctx.placed_in(names::BOWL, &names::inside_of(names::DRAWER_TOP))
    }
}
