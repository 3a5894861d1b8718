//! Differential-drive base control.

use rapier3d::prelude::*;
use serde::{Deserialize, Serialize};

use super::joint_access::{joint_position, robot_multibody_mut};

/// How tightly the planar joints follow the commanded velocity (acceleration-based damping, 1/s).
const BASE_MOTOR_FACTOR: f32 = 1000.0;
use crate::robot::Robot;

/// Base limits (`shared/reference/fetch-robot.md`).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct BaseConfig {
    /// Linear speed at `v_lin = 1` (m/s).
    pub max_linear: f32,
    /// Angular speed at `v_ang = 1` (rad/s): the navigation planner's limit.
    pub max_angular: f32,
    /// Linear acceleration limit (m/s^2).
    pub max_linear_accel: f32,
    /// Angular acceleration limit (rad/s^2).
    pub max_angular_accel: f32,
    /// Wheel separation (m).
    pub wheel_separation: f32,
    /// Wheel radius (m).
    pub wheel_radius: f32,
    /// Wheel speed limit (rad/s).
    pub max_wheel_speed: f32,
}

impl Default for BaseConfig {
    fn default() -> Self {
        Self {
            max_linear: 1.0,
            max_angular: 1.5,
            max_linear_accel: 0.75,
            max_angular_accel: 3.0,
            wheel_separation: 0.37476,
            wheel_radius: 0.0605,
            max_wheel_speed: 17.4,
        }
    }
}

/// Drives the base like a differential drive: the normalised `(v_lin, v_ang)` becomes wheel
/// speeds, clipped to the wheel limit (both scaled together so the path's curvature is kept),
/// ramped within the acceleration limits, and applied as the base body's planar velocity.
///
/// The base rides on planar joints (x, y, yaw) whose velocity motors have the effort limits of
/// the URDF: contacts stop it at walls and furniture, and it cannot tip over.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct BaseController {
    /// The velocity being applied now, `(v, w)` in m/s and rad/s.
    pub velocity: [f32; 2],
    /// The velocity commanded by the last action.
    pub command: [f32; 2],
}

impl BaseController {
    /// Takes a new normalised command.
    pub fn set_command(&mut self, config: &BaseConfig, v_lin: f32, v_ang: f32) {
        let mut v = v_lin * config.max_linear;
        let mut w = v_ang * config.max_angular;
        let wheel = |v: f32, w: f32| {
            let half = 0.5 * config.wheel_separation;
            [(v - w * half) / config.wheel_radius, (v + w * half) / config.wheel_radius]
        };
        let fastest = wheel(v, w).iter().fold(0.0f32, |m, s| m.max(s.abs()));
        if fastest > config.max_wheel_speed {
            let scale = config.max_wheel_speed / fastest;
            v *= scale;
            w *= scale;
        }
        self.command = [v, w];
    }

    /// Ramps toward the command and sets the base velocity for one substep of `dt`.
    pub fn apply(&mut self, config: &BaseConfig, robot: &Robot, world: &mut PhysicsWorld, dt: f32) {
        let ramp = |current: f32, target: f32, max_step: f32| current + (target - current).clamp(-max_step, max_step);
        self.velocity[0] = ramp(self.velocity[0], self.command[0], config.max_linear_accel * dt);
        self.velocity[1] = ramp(self.velocity[1], self.command[1], config.max_angular_accel * dt);

        let multibody = robot_multibody_mut(&mut world.multibody_joints, robot);
        let yaw = joint_position(multibody, &robot.planar[2]);
        let [v, w] = self.velocity;
        for (joint, velocity) in robot.planar.iter().zip([v * yaw.cos(), v * yaw.sin(), w]) {
            if let Some(link) = multibody.link_mut(joint.link_id) {
                link.joint
                    .data
                    .set_motor_velocity(joint.axis, velocity, BASE_MOTOR_FACTOR)
                    .set_motor_max_force(joint.axis, joint.effort);
            }
        }
    }
}
