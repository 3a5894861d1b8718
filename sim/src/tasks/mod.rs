//! Tasks: what scene to build, where the robot starts, which stages count and when it is done.
//!
//! Every task is listed once, in [`TASKS`], and chosen by name everywhere (CLI, server, training).

mod judging;
mod lift_bowl;
mod placement;
mod table_cleanup;
mod table_setup;
mod unload_dishwasher;

pub use lift_bowl::LiftBowl;
pub use placement::{BOWL, TRASH};
pub use table_cleanup::{CleanupDestination, TableCleanup};
pub use table_setup::{SetupSource, TableSetup};
pub use unload_dishwasher::UnloadDishwasher;

use rand_chacha::ChaCha8Rng;
use rapier3d::prelude::*;

use crate::error::{SimError, SimResult};
use crate::kitchen::Layout;
use crate::robot::Robot;
use crate::scene::Scene;

/// What a task sees when it judges progress: privileged simulator state.
pub struct TaskContext<'a> {
    /// The physics world.
    pub world: &'a PhysicsWorld,
    /// The task's scene.
    pub scene: &'a Scene,
    /// The robot.
    pub robot: &'a Robot,
    /// The body held by the gripper, if any.
    pub held: Option<RigidBodyHandle>,
}

/// A scene plus the robot's starting base pose.
pub struct TaskSetup {
    /// What was built.
    pub scene: Scene,
    /// Where the robot base starts.
    pub robot_pose: Pose,
}

/// A task of the simulator.
pub trait Task: std::fmt::Debug + Send + Sync {
    /// The name it is chosen by.
    fn name(&self) -> &'static str;
    /// Its stages, in the order they are normally reached.
    fn stages(&self) -> &'static [&'static str];
    /// Steps at 20 Hz before a rollout is cut off.
    fn horizon(&self) -> u32 {
        1500
    }
    /// Builds the scene of `layout` in `world`, randomised by `rng`, and says where the robot
    /// starts.
    fn build(&self, world: &mut PhysicsWorld, layout: Layout, rng: &mut ChaCha8Rng) -> TaskSetup;
    /// Which stages hold right now, one flag per entry of [`Task::stages`]. The Env latches them.
    fn stage_flags(&self, ctx: &TaskContext<'_>) -> Vec<bool>;
    /// Whether the task is solved right now.
    fn is_success(&self, ctx: &TaskContext<'_>) -> bool;
}

/// Every task, by name: the five MoMaRT tasks, then the warm-up.
pub const TASKS: &[&str] = &[
    TableCleanup::TO_DISHWASHER,
    TableCleanup::TO_SINK,
    TableSetup::FROM_DRESSER,
    TableSetup::FROM_DISHWASHER,
    UnloadDishwasher::NAME,
    LiftBowl::NAME,
];

/// The five tasks of the paper (section 3.2), without the warm-up.
pub const MOMART_TASKS: &[&str] = &[
    TableCleanup::TO_DISHWASHER,
    TableCleanup::TO_SINK,
    TableSetup::FROM_DRESSER,
    TableSetup::FROM_DISHWASHER,
    UnloadDishwasher::NAME,
];

/// The task with this name.
pub fn task_by_name(name: &str) -> SimResult<Box<dyn Task>> {
    Ok(match name {
        TableCleanup::TO_DISHWASHER => Box::new(TableCleanup { destination: CleanupDestination::Dishwasher }),
        TableCleanup::TO_SINK => Box::new(TableCleanup { destination: CleanupDestination::Sink }),
        TableSetup::FROM_DRESSER => Box::new(TableSetup { source: SetupSource::Dresser }),
        TableSetup::FROM_DISHWASHER => Box::new(TableSetup { source: SetupSource::Dishwasher }),
        UnloadDishwasher::NAME => Box::new(UnloadDishwasher),
        LiftBowl::NAME => Box::new(LiftBowl),
        _ => return Err(SimError::UnknownTask { name: name.to_owned(), known: TASKS.join(", ") }),
    })
}
