//! The messages between the operator's page and the server, version [`PROTOCOL_VERSION`].
//!
//! Two WebRTC data channels carry them as JSON: `control` (unordered, no retransmits: the latest
//! phone pose and joystick, numbered so that the newest wins) and `events` (reliable, ordered:
//! buttons and episode commands from the client, task progress and telemetry from the server).
//! Decoding checks size, version and every number, and says what is wrong; it never panics.

mod control;
mod event;

pub use control::{ControlMessage, PhoneSample};
pub use event::{ClientEvent, Contact, ServerEvent};

/// Version of the message schema; a client states it in every message.
pub const PROTOCOL_VERSION: u32 = 1;

/// The largest message accepted on either channel (bytes). A control message is about 200.
pub const MAX_MESSAGE_BYTES: usize = 4096;

/// Why a message was refused.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ProtocolError {
    /// Longer than [`MAX_MESSAGE_BYTES`].
    #[error("message of {0} bytes is over the {MAX_MESSAGE_BYTES}-byte limit")]
    TooLarge(usize),
    /// Not JSON of the expected shape (including unknown message types).
    #[error("malformed message: {0}")]
    Malformed(String),
    /// Another protocol version.
    #[error("protocol version {found} is not the server's {PROTOCOL_VERSION}")]
    Version {
        /// The client's version.
        found: u32,
    },
    /// A number is NaN, infinite or out of its range.
    #[error("{field} = {value} is out of range ({range})")]
    OutOfRange {
        /// Which field.
        field: &'static str,
        /// Its value.
        value: f64,
        /// The allowed range, in words.
        range: &'static str,
    },
}

pub(crate) fn parse<T: serde::de::DeserializeOwned>(bytes: &[u8]) -> Result<T, ProtocolError> {
    if bytes.len() > MAX_MESSAGE_BYTES {
        return Err(ProtocolError::TooLarge(bytes.len()));
    }
    serde_json::from_slice(bytes).map_err(|e| ProtocolError::Malformed(e.to_string()))
}

pub(crate) fn check_version(v: u32) -> Result<(), ProtocolError> {
    if v == PROTOCOL_VERSION { Ok(()) } else { Err(ProtocolError::Version { found: v }) }
}

/// Checks that every entry is finite and within `[lo, hi]`.
pub(crate) fn check_range(
    field: &'static str,
    values: &[f32],
    lo: f32,
    hi: f32,
    range: &'static str,
) -> Result<(), ProtocolError> {
    match values.iter().find(|v| !(v.is_finite() && **v >= lo && **v <= hi)) {
        Some(v) => Err(ProtocolError::OutOfRange { field, value: f64::from(*v), range }),
        None => Ok(()),
    }
}
