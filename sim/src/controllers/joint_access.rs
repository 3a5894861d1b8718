//! Reading joint coordinates from the robot multibody and servoing its joint motors.

use rapier3d::prelude::*;
use serde::{Deserialize, Serialize};

use crate::robot::{ActuatedJoint, Robot};

/// The robot's multibody.
pub fn robot_multibody<'a>(world: &'a PhysicsWorld, robot: &Robot) -> &'a Multibody {
    let link = world.multibody_joints.rigid_body_link(robot.base).expect("the robot base is a multibody root");
    world.multibody_joints.get_multibody(link.multibody).expect("the robot multibody exists")
}

/// The robot's multibody, mutable.
pub fn robot_multibody_mut<'a>(multibodies: &'a mut MultibodyJointSet, robot: &Robot) -> &'a mut Multibody {
    let index = multibodies.rigid_body_link(robot.base).expect("the robot base is a multibody root").multibody;
    multibodies.get_multibody_mut(index).expect("the robot multibody exists")
}

fn axis_index(axis: JointAxis) -> usize {
    match axis {
        JointAxis::LinX => 0,
        _ => 3,
    }
}

/// A joint's position (m or rad).
pub fn joint_position(multibody: &Multibody, joint: &ActuatedJoint) -> f32 {
    multibody.link(joint.link_id).map(|l| l.joint().coords()[axis_index(joint.axis)]).unwrap_or(0.0)
}

/// A joint's velocity (m/s or rad/s).
pub fn joint_velocity(multibody: &Multibody, joint: &ActuatedJoint) -> f32 {
    multibody.generalized_velocity()[joint.dof]
}

/// A position servo on one joint: every physics substep the motor is given the velocity
/// `gain * (target - q)`, clipped to the joint's velocity limit, with the joint's effort limit as
/// its maximum force. This is the iGibson controller's `2 * (q_target - q)` law, run at physics
/// rate so that tracking is smooth.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct JointServo {
    /// Position target.
    pub target: f32,
    /// Proportional gain (1/s).
    pub gain: f32,
}

/// How strongly a motor enforces its velocity: large enough to hold the arm against gravity
/// within the effort limit, small enough to stay stable at the physics rate.
const MOTOR_VELOCITY_FACTOR: f32 = 200.0;

impl JointServo {
    /// A servo holding `target`.
    pub fn new(target: f32, gain: f32) -> Self {
        Self { target, gain }
    }

    /// Sets the joint's motor for the next physics substep.
    pub fn apply(&self, multibody: &mut Multibody, joint: &ActuatedJoint) {
        let q = joint_position(multibody, joint);
        let velocity = (self.gain * (self.target - q)).clamp(-joint.max_velocity, joint.max_velocity);
        if let Some(link) = multibody.link_mut(joint.link_id) {
            link.joint
                .data
                .set_motor_velocity(joint.axis, velocity, MOTOR_VELOCITY_FACTOR)
                .set_motor_max_force(joint.axis, joint.effort);
        }
    }
}
