//! The one environment that the server, the dataset tools and the training rollouts drive.

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rapier3d::prelude::*;
use serde::{Deserialize, Serialize};

use crate::action::Action;
use crate::controllers::{
    ArmConfig, ArmController, BaseConfig, BaseController, GripperController, HeadConfig, HeadController,
    joint_position, robot_multibody,
};
use crate::error::{SimError, SimResult};
use crate::kitchen::Layout;
use crate::laser::LaserConfig;
use crate::observation::{Observation, ObservationSpec, Proprioception};
use crate::render::{CameraIntrinsics, DrawItem, Rasterizer, Renderer, RgbdFrame};
use crate::robot::{Robot, RobotDescription};
use crate::scene::Scene;
use crate::sim_state::{ControllerState, SIM_STATE_VERSION, SimState};
use crate::tasks::{Task, TaskContext, task_by_name};

/// Control rate of the paper: one action every 50 ms.
pub const CONTROL_HZ: f32 = 20.0;

/// Settings of an [`Env`].
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct EnvConfig {
    /// Task name (see [`crate::TASKS`]).
    pub task: String,
    /// Kitchen layout.
    pub layout: Layout,
    /// Physics substeps per 20 Hz action. 4 gives an 80 Hz physics rate: the reduced-coordinate
    /// arm, its implicit motors and its contacts with furniture are stable there (every test
    /// passes at 80 and 120 Hz), at a third of the cost of the paper's 240 Hz (see
    /// ARCHITECTURE.md).
    pub substeps: u32,
    /// Which observations each step produces.
    pub observe: ObservationSpec,
    /// Head and wrist camera model for observations (default 120x90, 60 degrees).
    pub camera: CameraIntrinsics,
    /// The operator's view of the head camera, for streaming (default 640x480).
    pub operator_view: CameraIntrinsics,
    /// Base controller.
    pub base: BaseConfig,
    /// Arm controller.
    pub arm: ArmConfig,
    /// Head controller.
    pub head: HeadConfig,
    /// Laser scanner.
    pub laser: LaserConfig,
}

impl EnvConfig {
    /// Defaults for a task.
    pub fn new(task: &str) -> Self {
        Self {
            task: task.to_owned(),
            layout: Layout::Standard,
            substeps: 4,
            observe: ObservationSpec::ALL,
            camera: CameraIntrinsics::fetch_head(120, 90),
            operator_view: CameraIntrinsics::fetch_head(640, 480),
            base: BaseConfig::default(),
            arm: ArmConfig::default(),
            head: HeadConfig::default(),
            laser: LaserConfig::default(),
        }
    }
}

/// What one step reports besides the observation.
#[derive(Clone, Debug, PartialEq)]
pub struct StepOutcome {
    /// Observations after the step.
    pub observation: Observation,
    /// Steps taken since the reset.
    pub step: u32,
    /// Stages first reached in this step.
    pub new_stages: Vec<&'static str>,
    /// All stages reached so far.
    pub stages_reached: Vec<&'static str>,
    /// Whether the task is solved.
    pub success: bool,
    /// Whether the episode is over: solved, or at the task's horizon.
    pub done: bool,
}

/// One episode's live state.
struct Episode {
    world: PhysicsWorld,
    robot: Robot,
    scene: Scene,
    controllers: ControllerState,
    seed: u64,
    step: u32,
    stages_reached: Vec<bool>,
}

/// The simulated Fetch in its scene.
///
/// ```no_run
/// use momart_sim::{Action, Env, EnvConfig};
/// let mut env = Env::new(EnvConfig::new("lift-bowl"), 7)?;
/// let outcome = env.step(&Action::new([0.5, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, -1.0, -1.0])?)?;
/// println!("{} stages, digest {}", outcome.stages_reached.len(), env.digest());
/// # Ok::<(), momart_sim::SimError>(())
/// ```
pub struct Env {
    config: EnvConfig,
    task: Box<dyn Task>,
    description: RobotDescription,
    renderer: Box<dyn Renderer + Send>,
    episode: Episode,
}

impl Env {
    /// An environment reset with `seed`, rendering on the CPU.
    pub fn new(config: EnvConfig, seed: u64) -> SimResult<Self> {
        let task = task_by_name(&config.task)?;
        let description = RobotDescription::fetch()?;
        let episode = Self::build_episode(&config, task.as_ref(), &description, seed)?;
        Ok(Self { config, task, description, renderer: Box::new(Rasterizer::new()), episode })
    }

    /// Starts a new episode. The same seed always gives the same episode.
    pub fn reset(&mut self, seed: u64) -> SimResult<Observation> {
        self.episode = Self::build_episode(&self.config, self.task.as_ref(), &self.description, seed)?;
        Ok(self.observe())
    }

    fn build_episode(
        config: &EnvConfig,
        task: &dyn Task,
        description: &RobotDescription,
        seed: u64,
    ) -> SimResult<Episode> {
        let mut world = PhysicsWorld::new();
        world.gravity = Vector::new(0.0, 0.0, -9.81);
        world.integration_parameters.dt = 1.0 / (CONTROL_HZ * config.substeps.max(1) as f32);
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let setup = task.build(&mut world, config.layout, &mut rng);
        let robot = Robot::spawn(description, &mut world)?;
        let controllers = ControllerState {
            base: BaseController::default(),
            arm: ArmController::new(&config.arm),
            head: HeadController::new(&config.head),
            gripper: GripperController::default(),
        };
        set_initial_joints(&mut world, &robot, &setup.robot_pose, &config.arm.default_pose, config.head.default_tilt);
        let stages_reached = vec![false; task.stages().len()];
        Ok(Episode { world, robot, scene: setup.scene, controllers, seed, step: 0, stages_reached })
    }

    /// Validates a raw action (from a policy or the network) and applies it. A refused action
    /// changes nothing.
    pub fn step_slice(&mut self, raw: &[f32]) -> SimResult<StepOutcome> {
        let action = Action::from_slice(raw)?;
        self.step(&action)
    }

    /// Applies one action for 50 ms of simulated time.
    pub fn step(&mut self, action: &Action) -> SimResult<StepOutcome> {
        let config = &self.config;
        let ep = &mut self.episode;
        let c = &mut ep.controllers;

        let [v_lin, v_ang] = action.base();
        c.base.set_command(&config.base, v_lin, v_ang);
        let base_pose = *ep.world.bodies[ep.robot.base].position();
        let camera_in_base =
            base_pose.inverse_transform_point(ep.robot.head_camera.world_pose(&ep.world.bodies).translation);
        c.arm.control_step(&config.arm, &ep.robot, &ep.world, action, camera_in_base);
        c.head.control_step(&config.head, &ep.robot, &ep.world, &config.camera);
        c.gripper.control_step(&mut ep.world, action.grasp());

        let dt = ep.world.integration_parameters.dt;
        for _ in 0..config.substeps.max(1) {
            c.base.apply(&config.base, &ep.robot, &mut ep.world, dt);
            c.arm.apply(&ep.robot, &mut ep.world);
            c.head.apply(&ep.robot, &mut ep.world);
            c.gripper.apply(&ep.robot, &mut ep.world);
            ep.world.step();
        }
        c.gripper.update_grasp(&ep.robot, &mut ep.world);
        ep.step += 1;

        let (flags, success) = self.evaluate();
        let ep = &mut self.episode;
        let names = self.task.stages();
        let mut new_stages = Vec::new();
        for (i, (reached, now)) in ep.stages_reached.iter_mut().zip(flags).enumerate() {
            if now && !*reached {
                *reached = true;
                new_stages.push(names[i]);
            }
        }
        let stages_reached = names.iter().zip(&ep.stages_reached).filter(|(_, r)| **r).map(|(n, _)| *n).collect();
        let step = ep.step;
        let done = success || step >= self.task.horizon();
        Ok(StepOutcome { observation: self.observe(), step, new_stages, stages_reached, success, done })
    }

    /// The task's judgement of the current state, not latched: which stages hold now, and whether
    /// it is solved.
    pub fn evaluate(&self) -> (Vec<bool>, bool) {
        let ep = &self.episode;
        let ctx = TaskContext {
            world: &ep.world,
            scene: &ep.scene,
            robot: &ep.robot,
            held: ep.controllers.gripper.attached.map(|a| a.object),
        };
        (self.task.stage_flags(&ctx), self.task.is_success(&ctx))
    }

    /// Observations of the current state, as configured.
    pub fn observe(&mut self) -> Observation {
        let mut obs = Observation { proprio: self.proprioception(), ..Default::default() };
        let spec = self.config.observe;
        if spec.cameras {
            let ep = &self.episode;
            let head = ep.robot.head_camera.world_pose(&ep.world.bodies);
            let wrist = ep.robot.wrist_camera.world_pose(&ep.world.bodies);
            let camera = self.config.camera;
            self.render_views(&mut [(camera, head, &mut obs.head), (camera, wrist, &mut obs.wrist)]);
        }
        if spec.laser {
            let ep = &self.episode;
            let base_pose = *ep.world.bodies[ep.robot.base].position();
            self.config.laser.scan(&ep.world, &ep.robot.laser, &base_pose, &mut obs.scan);
        }
        obs
    }

    /// The robot's proprioception now.
    pub fn proprioception(&self) -> Proprioception {
        let ep = &self.episode;
        let multibody = robot_multibody(&ep.world, &ep.robot);
        let ee = ArmController::end_effector_in_base(&ep.robot, &ep.world);
        let base = &ep.world.bodies[ep.robot.base];
        let forward = base.position().rotation * Vector::X;
        Proprioception {
            head_joints: [
                joint_position(multibody, &ep.robot.head_pan),
                joint_position(multibody, &ep.robot.head_tilt),
            ],
            grasped: ep.controllers.gripper.is_grasping(),
            ee_position: ee.translation.to_array(),
            ee_quaternion: ee.rotation.to_array(),
            base_velocity: [base.linvel().dot(forward), base.angvel().z],
        }
    }

    /// The operator's view of the head camera, at [`EnvConfig::operator_view`] size.
    pub fn render_operator_view(&mut self, out: &mut RgbdFrame) {
        let pose = self.episode.robot.head_camera.world_pose(&self.episode.world.bodies);
        let k = self.config.operator_view;
        self.render_views(&mut [(k, pose, out)]);
    }

    /// Renders the scene and robot from any camera pose (link convention: x forward, z up).
    pub fn render_view(&mut self, intrinsics: &CameraIntrinsics, camera_pose: Pose, out: &mut RgbdFrame) {
        self.render_views(&mut [(*intrinsics, camera_pose, out)]);
    }

    /// Renders several views of the same instant, posing the meshes once for all of them.
    fn render_views(&mut self, views: &mut [(CameraIntrinsics, Pose, &mut RgbdFrame)]) {
        let Self { renderer, episode: ep, .. } = self;
        let items: Vec<DrawItem<'_>> = ep
            .robot
            .visuals
            .iter()
            .chain(&ep.scene.visuals)
            .map(|v| DrawItem { pose: ep.world.bodies[v.body].position() * v.local, mesh: &v.mesh, color: v.color })
            .collect();
        for (k, pose, out) in views.iter_mut() {
            renderer.render(k, *pose, &items, out);
        }
    }

    /// A full snapshot of the episode.
    pub fn save_state(&self) -> SimResult<SimState> {
        let ep = &self.episode;
        Ok(SimState {
            version: SIM_STATE_VERSION,
            task: self.config.task.clone(),
            layout: self.config.layout,
            seed: ep.seed,
            step: ep.step,
            stages_reached: ep.stages_reached.clone(),
            controllers: ep.controllers.clone(),
            physics: postcard::to_stdvec(&ep.world).map_err(|e| SimError::InvalidState(e.to_string()))?,
        })
    }

    /// Continues from a snapshot taken by [`Env::save_state`] of an Env of the same task.
    pub fn restore(&mut self, state: &SimState) -> SimResult<()> {
        if state.version != SIM_STATE_VERSION {
            return Err(SimError::InvalidState(format!("state version {} is not {SIM_STATE_VERSION}", state.version)));
        }
        if state.task != self.config.task {
            return Err(SimError::InvalidState(format!(
                "state of task `{}` given to an env of task `{}`",
                state.task, self.config.task
            )));
        }
        if state.layout != self.config.layout {
            return Err(SimError::InvalidState(format!(
                "state of the {} layout given to an env of the {} layout",
                state.layout, self.config.layout
            )));
        }
        if state.stages_reached.len() != self.task.stages().len() {
            return Err(SimError::InvalidState("stage count does not match the task".into()));
        }
        let world: PhysicsWorld =
            postcard::from_bytes(&state.physics).map_err(|e| SimError::InvalidState(e.to_string()))?;
        // The robot and scene handles come from the same deterministic build as the original.
        let mut episode = Self::build_episode(&self.config, self.task.as_ref(), &self.description, state.seed)?;
        episode.world = world;
        episode.world.integration_parameters.dt = 1.0 / (CONTROL_HZ * self.config.substeps.max(1) as f32);
        episode.controllers = state.controllers.clone();
        episode.step = state.step;
        episode.stages_reached = state.stages_reached.clone();
        self.episode = episode;
        Ok(())
    }

    /// A stable digest of the simulation state: every body's pose and velocity, every joint
    /// coordinate and velocity, the controllers and the step count, as exact bits. Two runs agree
    /// on it only if they agree on everything.
    pub fn digest(&self) -> String {
        let ep = &self.episode;
        let mut h = blake3::Hasher::new();
        h.update(&ep.step.to_le_bytes());
        let mut floats = |values: &[f32]| {
            for v in values {
                h.update(&v.to_bits().to_le_bytes());
            }
        };
        for (_, body) in ep.world.bodies.iter() {
            let p = body.position();
            floats(&p.translation.to_array());
            floats(&p.rotation.to_array());
            floats(&body.linvel().to_array());
            floats(&body.angvel().to_array());
        }
        for multibody in ep.world.multibody_joints.multibodies() {
            for link in multibody.links() {
                floats(link.joint().coords().as_slice());
            }
            floats(multibody.generalized_velocity().as_slice());
        }
        let controllers = postcard::to_stdvec(&ep.controllers).unwrap_or_default();
        h.update(&controllers);
        h.finalize().to_hex().to_string()
    }

    /// The configuration.
    pub fn config(&self) -> &EnvConfig {
        &self.config
    }

    /// The task.
    pub fn task(&self) -> &dyn Task {
        self.task.as_ref()
    }

    /// The physics world (privileged state, for experts, tests and tools).
    pub fn world(&self) -> &PhysicsWorld {
        &self.episode.world
    }

    /// The physics world, mutable: for tools and tests that perturb the scene. Whatever is changed
    /// becomes part of the state (and of the digest).
    pub fn world_mut(&mut self) -> &mut PhysicsWorld {
        &mut self.episode.world
    }

    /// The robot's handles.
    pub fn robot(&self) -> &Robot {
        &self.episode.robot
    }

    /// The scene.
    pub fn scene(&self) -> &Scene {
        &self.episode.scene
    }

    /// The controllers' state.
    pub fn controllers(&self) -> &ControllerState {
        &self.episode.controllers
    }

    /// The seed of the last reset.
    pub fn seed(&self) -> u64 {
        self.episode.seed
    }

    /// Steps since the reset.
    pub fn step_count(&self) -> u32 {
        self.episode.step
    }

    /// Whether every arm joint is within the reset tolerance of the default pose (where an arm
    /// reset ends: the error detector's `recover` waits for it).
    pub fn arm_at_default_pose(&self) -> bool {
        ArmController::at_default_pose(&self.config.arm, &self.episode.robot, &self.episode.world)
    }
}

/// Puts the base at its starting pose and the torso, arm and head at their defaults.
fn set_initial_joints(world: &mut PhysicsWorld, robot: &Robot, base: &Pose, arm_pose: &[f32; 8], head_tilt: f32) {
    let multibodies = &mut world.multibody_joints;
    let multibody = crate::controllers::robot_multibody_mut(multibodies, robot);
    let mut displacement = vec![0.0; multibody.ndofs()];
    for (joint, q) in robot.ik_joints().zip(arm_pose) {
        displacement[joint.dof] = *q;
    }
    displacement[robot.head_tilt.dof] = head_tilt;
    let heading = base.rotation * Vector::X;
    displacement[robot.planar[0].dof] = base.translation.x;
    displacement[robot.planar[1].dof] = base.translation.y;
    displacement[robot.planar[2].dof] = heading.y.atan2(heading.x);
    for finger in &robot.fingers {
        displacement[finger.dof] = 0.05;
    }
    multibody.apply_displacements(&displacement);
    multibody.forward_kinematics(&world.bodies, false);
    multibody.update_rigid_bodies(&mut world.bodies, true);
}
