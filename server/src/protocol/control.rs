//! The `control` channel: the phone's pose and the joystick, many times a second.

use serde::{Deserialize, Serialize};

use super::{ProtocolError, check_range, check_version, parse};

/// The phone's pose as its browser reports it.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct PhoneSample {
    /// Position in metres in the browser's tracking space (WebXR: x right, y up, z toward the
    /// operator), or `None` where only orientation is known (DeviceOrientation).
    pub position: Option<[f32; 3]>,
    /// Orientation quaternion `(x, y, z, w)` in the same space.
    pub orientation: [f32; 4],
    /// WebXR's `emulatedPosition`: tracking is lost and the position is a guess.
    #[serde(default)]
    pub emulated: bool,
}

/// One `control` message.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ControlMessage {
    /// [`super::PROTOCOL_VERSION`].
    pub v: u32,
    /// Increases with every message; an older one arriving late is dropped.
    pub seq: u64,
    /// The phone's pose, if the page tracks it.
    pub phone: Option<PhoneSample>,
    /// Whether the "move arm" clutch is held: the arm follows the phone only while it is.
    #[serde(default)]
    pub clutch: bool,
    /// The joystick's position, `(x right, y up)` in the unit disk, or `None` when not touched.
    pub joystick: Option<[f32; 2]>,
}

impl ControlMessage {
    /// Decodes and checks a `control` message.
    pub fn decode(bytes: &[u8]) -> Result<Self, ProtocolError> {
        let m: Self = parse(bytes)?;
        check_version(m.v)?;
        if let Some(phone) = &m.phone {
            if let Some(p) = &phone.position {
                check_range("phone.position", p, -100.0, 100.0, "finite, within 100 m")?;
            }
            check_range("phone.orientation", &phone.orientation, -1.0001, 1.0001, "a unit quaternion")?;
            let norm = phone.orientation.iter().map(|q| q * q).sum::<f32>().sqrt();
            if (norm - 1.0).abs() > 0.01 {
                return Err(ProtocolError::OutOfRange {
                    field: "phone.orientation",
                    value: f64::from(norm),
                    range: "a unit quaternion (norm 1)",
                });
            }
        }
        if let Some(j) = &m.joystick {
            check_range("joystick", j, -1.0, 1.0, "[-1, 1]")?;
        }
        Ok(m)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::protocol::MAX_MESSAGE_BYTES;

    #[test]
    fn a_well_formed_message_decodes() {
        let m = ControlMessage::decode(
            br#"{"v":1,"seq":7,"phone":{"position":[0,1.2,0],"orientation":[0,0,0,1]},"clutch":true,"joystick":[0.2,-0.5]}"#,
        )
        .expect("valid");
        assert_eq!(m.seq, 7);
        assert!(m.clutch);
        assert_eq!(m.joystick, Some([0.2, -0.5]));
        assert_eq!(m.phone.and_then(|p| p.position), Some([0.0, 1.2, 0.0]));
    }

    #[test]
    fn bad_messages_say_what_is_wrong() {
        let cases: [(&[u8], &str); 6] = [
            (br#"{"v":2,"seq":1,"phone":null,"joystick":null}"#, "protocol version 2"),
            (br#"{"v":1,"seq":1,"phone":null,"joystick":[1.5,0]}"#, "joystick = 1.5"),
            (
                br#"{"v":1,"seq":1,"phone":{"position":null,"orientation":[0,0,0,0.5]},"joystick":null}"#,
                "unit quaternion",
            ),
            (br#"{"v":1,"seq":1,"phone":null,"joystick":null,"extra":1}"#, "unknown field"),
            (b"not json", "malformed"),
            (br#"{"v":1,"seq":-1,"phone":null,"joystick":null}"#, "malformed"),
        ];
        for (bytes, expected) in cases {
            let e = ControlMessage::decode(bytes).expect_err("refused");
            assert!(e.to_string().contains(expected), "{e} should mention {expected}");
        }
        let big = vec![b' '; MAX_MESSAGE_BYTES + 1];
        assert_eq!(ControlMessage::decode(&big), Err(ProtocolError::TooLarge(MAX_MESSAGE_BYTES + 1)));
    }
}
