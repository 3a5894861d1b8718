//! The head: pan held still, tilt following the end effector.

use rapier3d::prelude::*;
use serde::{Deserialize, Serialize};

use super::joint_access::{JointServo, robot_multibody_mut};
use crate::render::CameraIntrinsics;
use crate::robot::Robot;

/// Head tracking settings (iGibson's behaviour, `shared/reference/fetch-robot.md`).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct HeadConfig {
    /// Default tilt (rad, positive looks down).
    pub default_tilt: f32,
    /// The end effector may wander this far from the image centre, in normalised image y.
    pub dead_band: f32,
    /// The tilt target moves by this much when the end effector leaves the band (rad).
    pub tilt_step: f32,
    /// Servo gain (1/s): the smoothing of the tilt motion.
    pub gain: f32,
}

impl Default for HeadConfig {
    fn default() -> Self {
        Self { default_tilt: 0.45, dead_band: 0.4, tilt_step: 0.35, gain: 4.0 }
    }
}

/// Head controller state.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct HeadController {
    /// Pan servo, held at 0.
    pub pan: JointServo,
    /// Tilt servo.
    pub tilt: JointServo,
}

impl HeadController {
    /// Looking ahead and down at the default tilt.
    pub fn new(config: &HeadConfig) -> Self {
        Self { pan: JointServo::holding(0.0, config.gain), tilt: JointServo::holding(config.default_tilt, config.gain) }
    }

    /// Once per 20 Hz step: moves the tilt target when the end effector leaves the central band
    /// of the head image, and only once the previous move has been made (so that it does not
    /// run away while the head is still turning).
    pub fn control_step(
        &mut self,
        config: &HeadConfig,
        robot: &Robot,
        world: &PhysicsWorld,
        intrinsics: &CameraIntrinsics,
    ) {
        if (self.tilt.setpoint - self.tilt.target).abs() > 0.05 {
            return;
        }
        let camera = robot.head_camera.world_pose(&world.bodies);
        let hand = world.bodies[robot.gripper].translation();
        let p = camera.inverse_transform_point(hand);
        if p.x <= 0.05 {
            return;
        }
        // Normalised image y, +1 at the bottom edge: optical y is -link z.
        let [_, v] = intrinsics.project([-p.y, -p.z, p.x]);
        let half = intrinsics.height as f32 * 0.5;
        let y = (v - half) / half;
        if y.abs() > config.dead_band {
            let [lo, hi] = robot.head_tilt.limits;
            self.tilt.target = (self.tilt.target + config.tilt_step * y.signum()).clamp(lo, hi);
        }
    }

    /// Sets the head motors for one physics substep.
    pub fn apply(&mut self, robot: &Robot, world: &mut PhysicsWorld) {
        let dt = world.integration_parameters.dt;
        let multibody = robot_multibody_mut(&mut world.multibody_joints, robot);
        self.pan.apply(multibody, &robot.head_pan, dt);
        self.tilt.apply(multibody, &robot.head_tilt, dt);
    }
}
