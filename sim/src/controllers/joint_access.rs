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

/// A position servo on one joint. Every physics substep a setpoint moves toward the target at
/// `gain * (target - setpoint)`, clipped to the joint's velocity limit (the iGibson controller's
/// `2 * (q_target - q)` law, as a trajectory), and the joint motor tracks that setpoint and its
/// velocity as a stiff, critically damped spring, within the joint's effort limit.
///
/// A pure velocity motor would act as a damper and let the arm sag under gravity; tracking a
/// moving setpoint holds the arm where it is sent, and still yields to contacts within the
/// effort limit.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct JointServo {
    /// Where the joint is being sent.
    pub target: f32,
    /// The trajectory point the motor tracks now.
    pub setpoint: f32,
    /// Proportional gain of the trajectory (1/s).
    pub gain: f32,
}

/// Motor stiffness (acceleration-based, 1/s^2): a 100 rad/s spring, holding within millimetres
/// against gravity.
const MOTOR_STIFFNESS: f32 = 1.0e4;
/// Critical damping for [`MOTOR_STIFFNESS`].
const MOTOR_DAMPING: f32 = 200.0;

impl JointServo {
    /// A servo holding the joint at `q`.
    pub fn holding(q: f32, gain: f32) -> Self {
        Self { target: q, setpoint: q, gain }
    }

    /// Sends the joint to a new target, continuing from the current setpoint.
    pub fn retarget(&mut self, target: f32, gain: f32) {
        self.target = target;
        self.gain = gain;
    }

    /// Advances the setpoint by `dt` and sets the joint's motor for the next physics substep.
    pub fn apply(&mut self, multibody: &mut Multibody, joint: &ActuatedJoint, dt: f32) {
        let velocity = (self.gain * (self.target - self.setpoint)).clamp(-joint.max_velocity, joint.max_velocity);
        self.setpoint += velocity * dt;
        if let Some(link) = multibody.link_mut(joint.link_id) {
            link.joint
                .data
                .set_motor(joint.axis, self.setpoint, velocity, MOTOR_STIFFNESS, MOTOR_DAMPING)
                .set_motor_max_force(joint.axis, joint.effort);
        }
    }
}
