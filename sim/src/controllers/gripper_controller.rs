//! The parallel gripper, with assisted grasping.

use rapier3d::prelude::*;
use serde::{Deserialize, Serialize};

use super::joint_access::{JointServo, joint_position, robot_multibody, robot_multibody_mut};
use crate::robot::Robot;

/// Finger opening when open (m); closed is 0.
const OPEN: f32 = 0.05;
/// Finger servo gain (1/s); the finger velocity limit keeps closing to about a second.
const GAIN: f32 = 20.0;

/// An object held by assisted grasp: fixed to the gripper by a joint.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Attachment {
    /// The held body.
    pub object: RigidBodyHandle,
    /// The joint that holds it.
    pub joint: ImpulseJointHandle,
}

/// Gripper state: `grasp > 0` closes the fingers. Assisted grasp (as in the paper's simulator
/// family): when the closing fingers both touch the same dynamic object, it is fixed to the
/// gripper; opening releases it.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct GripperController {
    /// Whether the fingers are commanded closed.
    pub closed: bool,
    /// Servos on the left and right finger.
    pub fingers: [JointServo; 2],
    /// The object held, if any.
    pub attached: Option<Attachment>,
}

impl Default for GripperController {
    fn default() -> Self {
        Self { closed: false, fingers: [JointServo::holding(OPEN, GAIN); 2], attached: None }
    }
}

impl GripperController {
    /// Takes the grasp command; releases a held object when opening.
    pub fn control_step(&mut self, world: &mut PhysicsWorld, close: bool) {
        if close == self.closed {
            return;
        }
        self.closed = close;
        let target = if close { 0.0 } else { OPEN };
        self.fingers.iter_mut().for_each(|f| f.retarget(target, GAIN));
        if !close && let Some(held) = self.attached.take() {
            world.impulse_joints.remove(held.joint, true);
            world.bodies[held.object].wake_up(true);
        }
    }

    /// After the physics substeps of a step: attaches an object that both closing fingers touch.
    pub fn update_grasp(&mut self, robot: &Robot, world: &mut PhysicsWorld) {
        if !self.closed || self.attached.is_some() {
            return;
        }
        let touching = |finger: ColliderHandle| -> Vec<RigidBodyHandle> {
            world
                .narrow_phase
                .contact_pairs_with(finger)
                .filter(|pair| pair.has_any_active_contact())
                .filter_map(|pair| {
                    let other = if pair.collider1 == finger { pair.collider2 } else { pair.collider1 };
                    world.colliders.get(other).and_then(|c| c.parent())
                })
                .filter(|body| world.bodies.get(*body).is_some_and(|b| b.is_dynamic()))
                .filter(|body| !robot_owns(world, robot, *body))
                .collect()
        };
        let left = touching(robot.finger_colliders[0]);
        let right = touching(robot.finger_colliders[1]);
        let Some(&object) = left.iter().find(|b| right.contains(b)) else {
            return;
        };
        let gripper_pose = *world.bodies[robot.gripper].position();
        let object_pose = *world.bodies[object].position();
        let joint = FixedJointBuilder::new()
            .local_frame1(gripper_pose.inverse() * object_pose)
            .local_frame2(Pose::IDENTITY)
            .contacts_enabled(false);
        let handle = world.impulse_joints.insert(robot.gripper, object, joint, true);
        self.attached = Some(Attachment { object, joint: handle });
        // Hold the fingers where they closed on the object instead of squeezing through it.
        let multibody = robot_multibody(world, robot);
        for (servo, joint) in self.fingers.iter_mut().zip(&robot.fingers) {
            *servo = JointServo::holding(joint_position(multibody, joint), GAIN);
        }
    }

    /// Sets the finger motors for one physics substep.
    pub fn apply(&mut self, robot: &Robot, world: &mut PhysicsWorld) {
        let dt = world.integration_parameters.dt;
        let multibody = robot_multibody_mut(&mut world.multibody_joints, robot);
        for (servo, joint) in self.fingers.iter_mut().zip(&robot.fingers) {
            servo.apply(multibody, joint, dt);
        }
    }

    /// The left and right finger's opening (m, 0 closed to [`OPEN`]).
    pub fn finger_openings(robot: &Robot, world: &PhysicsWorld) -> [f32; 2] {
        let multibody = robot_multibody(world, robot);
        robot.fingers.each_ref().map(|finger| joint_position(multibody, finger))
    }

    /// Whether an object is held.
    pub fn is_grasping(&self) -> bool {
        self.attached.is_some()
    }
}

fn robot_owns(world: &PhysicsWorld, robot: &Robot, body: RigidBodyHandle) -> bool {
    world
        .multibody_joints
        .rigid_body_link(body)
        .is_some_and(|l| world.multibody_joints.rigid_body_link(robot.base).is_some_and(|r| r.multibody == l.multibody))
}
