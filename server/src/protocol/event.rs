//! The `events` channel: buttons and episode commands from the page; task progress and telemetry
//! from the server.

use serde::{Deserialize, Serialize};

use super::{PROTOCOL_VERSION, ProtocolError, check_version, parse};

/// What the operator's page asks for.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(tag = "type", rename_all = "snake_case", deny_unknown_fields)]
pub enum ClientEvent {
    /// Close an open gripper, open a closed one.
    GraspToggle,
    /// Move the arm back to its default pose.
    ArmReset,
    /// Start recording a new episode.
    EpisodeStart,
    /// End the episode and keep it.
    EpisodeFinish,
    /// End the episode and mark it discarded (it is kept on disk, never silently deleted).
    EpisodeDiscard,
    /// A round-trip probe; the server answers with [`ServerEvent::Pong`] carrying `id`.
    Ping {
        /// Chosen by the page.
        id: u64,
    },
}

#[derive(Deserialize)]
struct Envelope {
    v: u32,
    #[serde(flatten)]
    event: ClientEvent,
}

impl ClientEvent {
    /// Decodes and checks an `events` message from the page: `{"v": 1, "type": "grasp_toggle"}`.
    pub fn decode(bytes: &[u8]) -> Result<Self, ProtocolError> {
        let envelope: Envelope = parse(bytes)?;
        check_version(envelope.v)?;
        Ok(envelope.event)
    }
}

/// The robot touching the scene.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Contact {
    /// The robot's link.
    pub robot_part: String,
    /// What it touched.
    pub object: String,
    /// How hard: the contact impulse over the last step (N s).
    pub impulse: f32,
}

/// What the server tells the page.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(tag = "type", rename_all = "snake_case")]
pub enum ServerEvent {
    /// The session's task.
    Task {
        /// Task name.
        name: String,
        /// Kitchen layout.
        layout: String,
        /// Its stages, in order.
        stages: Vec<String>,
        /// Steps before the episode times out.
        horizon: u32,
    },
    /// A stage was reached.
    Stage {
        /// The stage.
        name: String,
        /// At this step.
        step: u32,
    },
    /// The task was solved; the episode is finished and kept.
    Success {
        /// At this step.
        step: u32,
    },
    /// Once a second: where the episode is.
    Status {
        /// Steps so far.
        step: u32,
        /// Simulated seconds so far.
        elapsed_s: f32,
        /// Whether an episode is being recorded.
        recording: bool,
        /// The gripper is closed.
        grasping: bool,
        /// The base in the kitchen: x, y (m) and heading (rad).
        base: [f32; 3],
        /// The hand in the base frame (m).
        hand: [f32; 3],
        /// The hand's orientation in the base frame, `(x, y, z, w)`.
        hand_rotation: [f32; 4],
    },
    /// Link health.
    Latency {
        /// The last ping's round trip (ms).
        rtt_ms: f32,
        /// Age of the last video frame when it left the server (ms).
        frame_age_ms: f32,
    },
    /// The robot's contacts with the scene in the last step.
    Contacts {
        /// Each touching pair.
        contacts: Vec<Contact>,
    },
    /// The answer to [`ClientEvent::Ping`].
    Pong {
        /// The ping's id.
        id: u64,
    },
    /// Something the operator must know (a full disk, a refused message).
    Error {
        /// In words.
        message: String,
    },
}

impl ServerEvent {
    /// The message as sent: `{"v": 1, "type": ..., ...}`.
    pub fn encode(&self) -> Vec<u8> {
        let mut value = serde_json::to_value(self).unwrap_or_default();
        if let Some(map) = value.as_object_mut() {
            map.insert("v".into(), PROTOCOL_VERSION.into());
        }
        serde_json::to_vec(&value).unwrap_or_default()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn client_events_decode_and_unknown_ones_are_refused() {
        assert_eq!(ClientEvent::decode(br#"{"v":1,"type":"grasp_toggle"}"#), Ok(ClientEvent::GraspToggle));
        assert_eq!(ClientEvent::decode(br#"{"v":1,"type":"ping","id":4}"#), Ok(ClientEvent::Ping { id: 4 }));
        let e = ClientEvent::decode(br#"{"v":1,"type":"self_destruct"}"#).expect_err("unknown");
        assert!(e.to_string().contains("unknown variant"), "{e}");
        let e = ClientEvent::decode(br#"{"v":3,"type":"arm_reset"}"#).expect_err("version");
        assert_eq!(e, ProtocolError::Version { found: 3 });
    }

    #[test]
    fn server_events_carry_the_version_and_their_type() {
        let bytes = ServerEvent::Stage { name: "bowl grasped".into(), step: 120 }.encode();
        let value: serde_json::Value = serde_json::from_slice(&bytes).expect("json");
        assert_eq!(value, serde_json::json!({"v": 1, "type": "stage", "name": "bowl grasped", "step": 120}));
    }
}
