//! `momart-server`: teleoperation of the simulated Fetch from a phone browser.
//!
//! Built so far: the operator's message protocol ([`protocol`]: versioned, size-limited, every
//! number checked) and the mapping from operator input to the paper's 10-D action ([`teleop`]:
//! phone motion with clutch and gain, the hourglass joystick, grasp and arm reset, the dead-man
//! stop), and the session ([`session`]: one operator's Env at 20 Hz, recording every episode with
//! the raw input, ending it on success or at the horizon). The HTTP server and WebRTC media come
//! next (issue 5).

pub mod protocol;
pub mod session;
pub mod teleop;
