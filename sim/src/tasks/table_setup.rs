//! Table Setup from Dresser / from Dishwasher: find the bowl (searching the dresser's drawers, or
//! opening the dishwasher and pulling out its tray), take it and put it down on the table.

use rand::Rng;
use rand_chacha::ChaCha8Rng;
use rapier3d::prelude::*;

use super::{Task, TaskContext, TaskSetup, placement};
use crate::kitchen::{self, Layout, names};
use crate::scene::SceneBuilder;

/// Where the bowl starts.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum SetupSource {
    /// In one of the dresser's closed drawers, chosen per seed.
    Dresser,
    /// In the closed dishwasher's tray.
    Dishwasher,
}

/// A table setup task. Randomised: the robot's start, the bowl's place (and its drawer).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct TableSetup {
    /// Where the bowl starts.
    pub source: SetupSource,
}

impl TableSetup {
    /// Name of the dresser variant.
    pub const FROM_DRESSER: &'static str = "table-setup-from-dresser";
    /// Name of the dishwasher variant.
    pub const FROM_DISHWASHER: &'static str = "table-setup-from-dishwasher";
}

impl Task for TableSetup {
    fn name(&self) -> &'static str {
        match self.source {
            SetupSource::Dresser => Self::FROM_DRESSER,
            SetupSource::Dishwasher => Self::FROM_DISHWASHER,
        }
    }

    /// Searching the dresser may open all three drawers before the bowl turns up; that variant
    /// gets 100 s instead of 75 s.
    fn horizon(&self) -> u32 {
        match self.source {
            SetupSource::Dresser => 2000,
            SetupSource::Dishwasher => 1500,
        }
    }

    fn stages(&self) -> &'static [&'static str] {
        match self.source {
            SetupSource::Dresser => &["a drawer open", "bowl drawer open", "bowl grasped", "bowl on table"],
            SetupSource::Dishwasher => &["dishwasher door open", "tray out", "bowl grasped", "bowl on table"],
        }
    }

    fn build(&self, world: &mut PhysicsWorld, layout: Layout, rng: &mut ChaCha8Rng) -> TaskSetup {
        let mut b = SceneBuilder::new(world);
        kitchen::build_kitchen(&mut b, layout, kitchen::TRASH_CAN_DEFAULT);
        let region = match self.source {
            SetupSource::Dresser => {
                let drawer = kitchen::DRAWERS[rng.random_range(0..kitchen::DRAWERS.len())].0;
                names::inside_of(drawer)
            }
            SetupSource::Dishwasher => names::inside_of(names::DISHWASHER_TRAY),
        };
        let bowl = placement::bowl_in_part(&mut b, &region, rng);
        placement::bowl(&mut b, bowl);
        let robot_pose = placement::robot_start(rng);
        TaskSetup { scene: b.finish(), robot_pose }
    }

    fn stage_flags(&self, ctx: &TaskContext<'_>) -> Vec<bool> {
        let on_table = ctx.placed_in(names::BOWL, names::TABLE_TOP);
        match self.source {
            SetupSource::Dresser => {
                let drawers = kitchen::DRAWERS.map(|(d, _)| d);
                let bowl_drawer_open =
                    drawers.iter().any(|d| ctx.is_open(d) && ctx.is_in(names::BOWL, &names::inside_of(d)));
                vec![drawers.iter().any(|d| ctx.is_open(d)), bowl_drawer_open, ctx.bowl_grasped(), on_table]
            }
            SetupSource::Dishwasher => vec![
                ctx.is_open(names::DISHWASHER_DOOR),
                ctx.is_open(names::DISHWASHER_TRAY),
                ctx.bowl_grasped(),
                on_table,
            ],
        }
    }

    fn is_success(&self, ctx: &TaskContext<'_>) -> bool {
        ctx.placed_in(names::BOWL, names::TABLE_TOP)
    }
}
