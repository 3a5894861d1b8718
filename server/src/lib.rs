//! `momart-server`: teleoperation of the simulated Fetch from a phone browser.
//!
//! Built so far: the operator's message protocol ([`protocol`]: versioned, size-limited, every
//! number checked) and the mapping from operator input to the paper's 10-D action ([`teleop`]:
//! phone motion with clutch and gain, the hourglass joystick, grasp and arm reset, the dead-man
//! stop). The HTTP server, WebRTC media and sessions come next (issue 5).

pub mod protocol;
pub mod teleop;
