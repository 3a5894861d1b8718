//! Operator input to the 10-D action: the one place that decides what a phone movement or a
//! joystick drag does to the robot.

mod joystick;
mod mapper;
mod phone;

pub use joystick::HourglassJoystick;
pub use mapper::{DEAD_MAN_TIMEOUT, InputMapper, MapperConfig};
pub use phone::{PhoneConfig, PhoneTracker};
