//! The controllers that turn a 10-D [`Action`](crate::Action) into joint motor commands: base,
//! arm (inverse kinematics and reset), head tilt tracking, and the gripper with assisted grasp.

mod arm_controller;
mod base_controller;
mod gripper_controller;
mod head_controller;
mod joint_access;

pub use arm_controller::{ArmConfig, ArmController};
pub use base_controller::{BaseConfig, BaseController};
pub use gripper_controller::GripperController;
pub use head_controller::{HeadConfig, HeadController};
pub use joint_access::{JointServo, joint_position, joint_velocity, robot_multibody, robot_multibody_mut};
