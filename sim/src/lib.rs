//! `momart-sim`: the simulated Fetch mobile manipulator of momart.
//!
//! One [`Env`] is driven by everything else in the project: the teleoperation server, the
//! dataset tools and the training rollouts. It holds a rapier multibody Fetch loaded from
//! `assets/robots/fetch/fetch.urdf`, the controllers that turn the paper's 10-D action into motor
//! commands at 20 Hz, CPU-rendered RGB-D cameras and a laser, and a task that builds the scene and
//! judges progress. Every step is deterministic, and the whole state can be saved, restored and
//! digested.
//!
//! ```no_run
//! use momart_sim::{Action, Env, EnvConfig};
//! let mut env = Env::new(EnvConfig::new("lift-bowl"), 1)?;
//! for _ in 0..20 {
//!     let outcome = env.step(&Action::new([1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, -1.0, -1.0])?)?;
//!     assert_eq!(outcome.observation.head.width, 120);
//! }
//! # Ok::<(), momart_sim::SimError>(())
//! ```

mod action;
mod contacts;
pub mod controllers;
pub mod dataset;
mod env;
pub mod episode;
mod error;
mod exercise;
pub mod expert;
pub mod kitchen;
mod laser;
mod mesh;
mod observation;
pub mod render;
mod robot;
pub mod scene;
pub mod servo;
mod sim_state;
pub mod tasks;

pub use action::{ACTION_DIM, ACTION_NAMES, Action, GRASP_ENTRY, RESET_ENTRY};
pub use contacts::RobotContact;
pub use env::{CONTROL_HZ, Env, EnvConfig, StepOutcome};
pub use error::{SimError, SimResult};
pub use exercise::exercise_action;
pub use kitchen::Layout;
pub use laser::{LaserConfig, cast_scene_ray};
pub use mesh::{Mesh, Visual};
pub use observation::{Observation, ObservationSpec, Proprioception};
pub use robot::{ARM_JOINTS, ActuatedJoint, MountFrame, ROBOT_GROUP, Robot, RobotDescription, SCENE_GROUP};
pub use scene::{Scene, SceneBuilder, SceneObject};
pub use sim_state::{ControllerState, SIM_STATE_VERSION, SimState};
pub use tasks::{LiftBowl, MOMART_TASKS, TASKS, Task, TaskContext, TaskSetup, task_by_name};

pub use controllers::{ArmConfig, BaseConfig, HeadConfig};
pub use rapier3d;

/// The project's `assets/` folder: `MOMART_ASSETS` if set, else the one in this source tree.
pub fn assets_dir() -> std::path::PathBuf {
    std::env::var_os("MOMART_ASSETS")
        .map(std::path::PathBuf::from)
        .unwrap_or_else(|| std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../assets"))
}
