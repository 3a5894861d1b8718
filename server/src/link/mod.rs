//! A session's connection to its operator's page. The session sees only [`OperatorLink`] and
//! [`LinkHandler`]; WebRTC (webrtc-rs, whose minor versions still break its API) lives in
//! [`webrtc_link`] (and in [`EmulatedPage`], the page's side for tests and benchmarks).

mod emulated_page;
mod keyframe_requests;
mod webrtc_link;

use std::time::{Duration, Instant};

pub use emulated_page::{EmulatedPage, PageSeen};
pub use webrtc_link::{IceServer, LinkError, LinkSettings, WebRtcLink};

use crate::media::EncodedFrame;

/// The operator's video tracks, in the order of the offer's video sections.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum VideoTrack {
    /// The head camera: what the operator drives by.
    Head,
    /// The wrist camera, smaller (operators in the paper wanted a wider view of the hand).
    Wrist,
}

impl VideoTrack {
    /// Both, in SDP order.
    pub const ALL: [VideoTrack; 2] = [VideoTrack::Head, VideoTrack::Wrist];

    /// Its track id in the SDP.
    pub fn id(self) -> &'static str {
        match self {
            VideoTrack::Head => "head",
            VideoTrack::Wrist => "wrist",
        }
    }
}

/// Where a link's link state is.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum LinkState {
    /// Negotiated, not yet connected.
    Connecting,
    /// Media and data flow.
    Connected,
    /// Lost or closed; the session waits for the page to reconnect with a new link.
    Closed,
}

/// What a link hands to its session. Called from the link's own tasks: never blocks.
pub trait LinkHandler: Send + Sync + 'static {
    /// A message on the `control` channel.
    fn on_control(&self, bytes: Vec<u8>);
    /// A message on the `events` channel.
    fn on_event(&self, bytes: Vec<u8>);
    /// The page asked for a keyframe (it lost packets or just started).
    fn on_keyframe_request(&self, track: VideoTrack);
}

/// What a session needs of the connection to its operator. Every method returns at once.
pub trait OperatorLink: Send + Sync {
    /// Sends an encoded frame taken at `captured`; one the link cannot take now is dropped.
    fn send_video(&self, track: VideoTrack, frame: EncodedFrame, captured: Instant);
    /// Sends a server event on the `events` channel (reliable, ordered).
    fn send_event(&self, message: Vec<u8>);
    /// Where the link is.
    fn state(&self) -> LinkState;
    /// Round trip time measured by the transport, when known.
    fn round_trip(&self) -> Option<Duration>;
    /// From the capture of the last frame sent to its leaving the server.
    fn frame_age(&self) -> Option<Duration>;
    /// Counters of the link.
    fn counters(&self) -> LinkCounters;
    /// Closes it (a newer link replaced it, or the session ended).
    fn close(&self);
}

/// What a link counted.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct LinkCounters {
    /// Video frames sent.
    pub frames_sent: u64,
    /// Video frames dropped because the link was not ready or was behind.
    pub frames_dropped: u64,
    /// Server events dropped (the events channel was not open or was full).
    pub events_dropped: u64,
    /// Data-channel messages refused before decoding (over the size limit, unknown channel).
    pub messages_refused: u64,
}

impl LinkCounters {
    /// Adds `other`'s counts.
    pub fn add(&mut self, other: &LinkCounters) {
        self.frames_sent += other.frames_sent;
        self.frames_dropped += other.frames_dropped;
        self.events_dropped += other.events_dropped;
        self.messages_refused += other.messages_refused;
    }
}
