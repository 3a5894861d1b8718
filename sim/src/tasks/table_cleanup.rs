//! Table Cleanup to Dishwasher / to Sink: take the bowl with trash in it from the table, empty the
//! trash into the trash can, then put the bowl in the dishwasher's tray or drop it in the sink.

use rand::Rng;
use rand_chacha::ChaCha8Rng;
use rapier3d::prelude::*;

use super::{Task, TaskContext, TaskSetup, placement};
use crate::kitchen::{self, Layout, names};
use crate::scene::SceneBuilder;

/// Where the cleaned bowl goes.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum CleanupDestination {
    /// Into the dishwasher's tray.
    Dishwasher,
    /// Into the sink's basin.
    Sink,
}

/// A table cleanup task. Randomised: the robot's start, the bowl on the table and the trash can.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct TableCleanup {
    /// Where the bowl goes.
    pub destination: CleanupDestination,
}

impl TableCleanup {
    /// Name of the dishwasher variant.
    pub const TO_DISHWASHER: &'static str = "table-cleanup-to-dishwasher";
    /// Name of the sink variant.
    pub const TO_SINK: &'static str = "table-cleanup-to-sink";

    fn bowl_placed(&self, ctx: &TaskContext<'_>) -> bool {
        match self.destination {
            CleanupDestination::Dishwasher => ctx.placed_in(names::BOWL, &names::inside_of(names::DISHWASHER_TRAY)),
            CleanupDestination::Sink => ctx.is_in(names::BOWL, names::SINK_BASIN) && !ctx.bowl_grasped(),
        }
    }
}

impl Task for TableCleanup {
    fn name(&self) -> &'static str {
        match self.destination {
            CleanupDestination::Dishwasher => Self::TO_DISHWASHER,
            CleanupDestination::Sink => Self::TO_SINK,
        }
    }

    /// The dishwasher variant chains the most: open the door, pull out the tray, fetch the bowl,
    /// empty it, come back and put it in; it gets 100 s instead of 75 s.
    fn horizon(&self) -> u32 {
        match self.destination {
            CleanupDestination::Dishwasher => 2000,
            CleanupDestination::Sink => 1500,
        }
    }

    fn stages(&self) -> &'static [&'static str] {
        match self.destination {
            CleanupDestination::Dishwasher => {
                &["bowl grasped", "trash emptied", "dishwasher door open", "tray out", "bowl in tray"]
            }
            CleanupDestination::Sink => &["bowl grasped", "trash emptied", "bowl in sink"],
        }
    }

    fn build(&self, world: &mut PhysicsWorld, layout: Layout, rng: &mut ChaCha8Rng) -> TaskSetup {
        let mut b = SceneBuilder::new(world);
        kitchen::build_kitchen(&mut b, layout, placement::trash_can_pose(rng));
        let bowl = Pose::from_parts(
            placement::bowl_on_table(rng),
            Rotation::from_rotation_z(rng.random_range(-std::f32::consts::PI..std::f32::consts::PI)),
        );
        placement::bowl(&mut b, bowl);
        placement::trash_in_bowl(&mut b, bowl, rng);
        let robot_pose = placement::robot_start(rng);
        TaskSetup { scene: b.finish(), robot_pose }
    }

    fn stage_flags(&self, ctx: &TaskContext<'_>) -> Vec<bool> {
        match self.destination {
            CleanupDestination::Dishwasher => vec![
                ctx.bowl_grasped(),
                ctx.trash_emptied(),
                ctx.is_open(names::DISHWASHER_DOOR),
                ctx.is_open(names::DISHWASHER_TRAY),
                self.bowl_placed(ctx),
            ],
            CleanupDestination::Sink => vec![ctx.bowl_grasped(), ctx.trash_emptied(), self.bowl_placed(ctx)],
        }
    }

    fn is_success(&self, ctx: &TaskContext<'_>) -> bool {
        ctx.trash_emptied() && self.bowl_placed(ctx)
    }
}
