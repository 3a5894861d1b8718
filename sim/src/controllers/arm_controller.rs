//! End-effector control by inverse kinematics over torso and arm, and the arm reset.

use rapier3d::math::DVector;
use rapier3d::prelude::*;
use serde::{Deserialize, Serialize};

use super::joint_access::{JointServo, joint_position, robot_multibody, robot_multibody_mut};
use crate::action::Action;
use crate::robot::Robot;

/// Arm controller settings (`shared/reference/fetch-robot.md`, iGibson's controller).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ArmConfig {
    /// End-effector translation per 20 Hz step at a delta of 1 (m).
    pub max_step_translation: f32,
    /// End-effector rotation per step at a delta of 1 (rad, axis-angle).
    pub max_step_rotation: f32,
    /// Centre of the workspace box in the base frame (x, y).
    pub workspace_centre: [f32; 2],
    /// Half extent of the workspace box in x and y (m).
    pub workspace_half_xy: f32,
    /// Height range of the workspace box in the base frame (m).
    pub workspace_z: [f32; 2],
    /// Margin kept between the target and the edge of the head camera's horizontal field of view.
    pub fov_margin: f32,
    /// How far the target may run ahead of the actual end effector (m) when the arm is blocked,
    /// so that it does not wind up behind an obstacle.
    pub max_lead: f32,
    /// Joint servo gain while tracking the IK solution (1/s).
    pub ik_gain: f32,
    /// Joint servo gain while resetting (1/s).
    pub reset_gain: f32,
    /// Default pose: torso then the 7 arm joints (iGibson's untucked "diagonal30").
    pub default_pose: [f32; 8],
    /// A reset is complete when every joint is this close to the default pose (rad or m).
    pub reset_tolerance: f32,
}

impl Default for ArmConfig {
    fn default() -> Self {
        Self {
            max_step_translation: 0.2,
            max_step_rotation: 0.5,
            workspace_centre: [0.25, 0.0],
            workspace_half_xy: 0.5,
            workspace_z: [0.2, 1.5],
            fov_margin: 5f32.to_radians(),
            max_lead: 0.2,
            ik_gain: 2.0,
            reset_gain: 2.0,
            default_pose: [0.385, -1.06595, -0.22184, 1.53448, 1.46076, -0.84995, 1.36904, 1.90996],
            reset_tolerance: 0.02,
        }
    }
}

/// The arm's controller state.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ArmController {
    /// Servo on the torso and each arm joint (torso first).
    pub servos: [JointServo; 8],
    /// The end-effector target in the base frame: translation and rotation (x, y, z, w).
    /// `None` until the first delta after a reset: it then starts from where the hand is.
    pub target: Option<([f32; 3], [f32; 4])>,
    /// Whether the last action asked for a reset.
    pub resetting: bool,
}

impl ArmController {
    /// A controller holding the default pose.
    pub fn new(config: &ArmConfig) -> Self {
        Self {
            servos: config.default_pose.map(|q| JointServo::holding(q, config.reset_gain)),
            target: None,
            resetting: false,
        }
    }

    /// The end-effector (`gripper_link`) pose in the base frame.
    pub fn end_effector_in_base(robot: &Robot, world: &PhysicsWorld) -> Pose {
        world.bodies[robot.base].position().inverse() * world.bodies[robot.gripper].position()
    }

    /// Where the hand is being sent, in the base frame: the target while there is one, else (after
    /// a reset, before the next delta) the hand's own pose.
    pub fn target_or_hand(&self, robot: &Robot, world: &PhysicsWorld) -> Pose {
        match self.target {
            Some((p, q)) => Pose::from_parts(Vector::from(p), Rotation::from_array(q)),
            None => Self::end_effector_in_base(robot, world),
        }
    }

    /// Whether every joint is within tolerance of the default pose.
    pub fn at_default_pose(config: &ArmConfig, robot: &Robot, world: &PhysicsWorld) -> bool {
        let multibody = robot_multibody(world, robot);
        robot
            .ik_joints()
            .zip(config.default_pose)
            .all(|(j, q)| (joint_position(multibody, j) - q).abs() <= config.reset_tolerance)
    }

    /// Takes one 20 Hz command: either a reset, or normalised translation and rotation deltas.
    /// `head_camera_in_base` is the head camera's position, for keeping the target in view.
    pub fn control_step(
        &mut self,
        config: &ArmConfig,
        robot: &Robot,
        world: &PhysicsWorld,
        action: &Action,
        head_camera_in_base: Vector,
    ) {
        let (reset, translation, rotation) = (action.reset(), action.translation(), action.rotation());
        self.resetting = reset;
        if reset {
            self.target = None;
            for (servo, q) in self.servos.iter_mut().zip(config.default_pose) {
                servo.retarget(q, config.reset_gain);
            }
            return;
        }
        let moving = translation.iter().chain(rotation.iter()).any(|d| *d != 0.0);
        if self.target.is_none() && !moving {
            // Nothing asked yet: keep holding the current joint targets.
            return;
        }
        let actual = Self::end_effector_in_base(robot, world);
        let (mut position, mut orientation) = match self.target {
            Some((p, q)) => (Vector::from(p), Rotation::from_array(q)),
            None => (actual.translation, actual.rotation),
        };
        // Keep the target close to the hand so a blocked arm does not wind up.
        let lead = position - actual.translation;
        if lead.length() > config.max_lead {
            position = actual.translation + lead.normalize() * config.max_lead;
        }
        position += Vector::from(translation) * config.max_step_translation;
        let spin = Vector::from(rotation) * config.max_step_rotation;
        orientation = (Rotation::from_scaled_axis(spin) * orientation).normalize();
        position = clip_to_workspace(config, position, head_camera_in_base);
        self.target = Some((position.to_array(), orientation.to_array()));

        let target_world = world.bodies[robot.base].position() * Pose::from_parts(position, orientation);
        let solution = solve_ik(robot, world, &target_world);
        for (servo, q) in self.servos.iter_mut().zip(solution) {
            servo.retarget(q, config.ik_gain);
        }
    }

    /// Sets the joint motors for one physics substep.
    pub fn apply(&mut self, robot: &Robot, world: &mut PhysicsWorld) {
        let dt = world.integration_parameters.dt;
        let multibody = robot_multibody_mut(&mut world.multibody_joints, robot);
        for (servo, joint) in self.servos.iter_mut().zip(robot.ik_joints()) {
            servo.apply(multibody, joint, dt);
        }
    }
}

/// Clips a base-frame position to the workspace box and to the head camera's horizontal view.
fn clip_to_workspace(config: &ArmConfig, p: Vector, camera: Vector) -> Vector {
    let [cx, cy] = config.workspace_centre;
    let h = config.workspace_half_xy;
    let mut p = Vector::new(
        p.x.clamp(cx - h, cx + h),
        p.y.clamp(cy - h, cy + h),
        p.z.clamp(config.workspace_z[0], config.workspace_z[1]),
    );
    let half_fov = 30f32.to_radians() - config.fov_margin;
    let (dx, dy) = (p.x - camera.x, p.y - camera.y);
    let bearing = dy.atan2(dx);
    if bearing.abs() > half_fov {
        let r = (dx * dx + dy * dy).sqrt();
        let clipped = bearing.clamp(-half_fov, half_fov);
        p.x = camera.x + r * clipped.cos();
        p.y = camera.y + r * clipped.sin();
    }
    p
}

/// Damped least-squares IK for `gripper_link` over torso and arm, projected onto the joint
/// limits after every iteration (rapier's solver does not know limits). Returns joint positions,
/// torso first.
fn solve_ik(robot: &Robot, world: &PhysicsWorld, target: &Pose) -> [f32; 8] {
    const ITERATIONS: usize = 8;
    let multibody = robot_multibody(world, robot);
    let joints: Vec<_> = robot.ik_joints().collect();
    let movable: Vec<usize> = joints.iter().map(|j| j.link_id).collect();
    let options = InverseKinematicsOption {
        damping: 0.05,
        max_iters: 1,
        constrained_axes: JointAxesMask::all(),
        epsilon_linear: 1e-4,
        epsilon_angular: 1e-3,
    };
    let q: Vec<f32> = joints.iter().map(|j| joint_position(multibody, j)).collect();
    let mut displacement = DVector::zeros(multibody.ndofs());
    for _ in 0..ITERATIONS {
        multibody.inverse_kinematics(
            &world.bodies,
            robot.gripper_link_id,
            &options,
            target,
            |link| movable.contains(&link.link_id()),
            &mut displacement,
        );
        for (j, q) in joints.iter().zip(&q) {
            let [lo, hi] = j.limits;
            displacement[j.dof] = (q + displacement[j.dof]).clamp(lo, hi) - q;
        }
    }
    let mut out = [0.0; 8];
    for (i, (j, q)) in joints.iter().zip(&q).enumerate() {
        out[i] = q + displacement[j.dof];
    }
    out
}
