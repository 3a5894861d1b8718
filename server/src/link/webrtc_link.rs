//! [`OperatorLink`] over WebRTC (webrtc-rs 0.21): the page offers, the server answers (HTTPS POST
//! signaling, no trickle: the answer carries every candidate). The page creates both data
//! channels (`control`: unordered, no retransmits; `events`: reliable, ordered) and two
//! receive-only video sections (head, wrist) in its offer, so nothing is renegotiated.

use std::net::IpAddr;
use std::sync::atomic::{AtomicU8, AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use bytes::Bytes;
use rtc::interceptor::{Registry, Slot};
use rtc::media::Sample;
use rtc::media_stream::MediaStreamTrack;
use rtc::peer_connection::configuration::RTCConfigurationBuilder;
use rtc::peer_connection::configuration::interceptor_registry::register_default_interceptors;
use rtc::peer_connection::configuration::media_engine::{MIME_TYPE_H264, MediaEngine};
use rtc::peer_connection::configuration::setting_engine::SettingEngineBuilder;
use rtc::peer_connection::sdp::{RTCSdpType, RTCSessionDescription};
use rtc::peer_connection::transport::{RTCIceCandidateType, RTCIceServer};
use rtc::rtp_transceiver::PayloadType;
use rtc::rtp_transceiver::rtp_sender::{
    RTCPFeedback, RTCRtpCodec, RTCRtpCodecParameters, RTCRtpCodingParameters, RTCRtpEncodingParameters, RtpCodecKind,
};
use rtc::statistics::StatsSelector;
use webrtc::data_channel::{DataChannel, DataChannelEvent, RTCDataChannelState};
use webrtc::media_stream::track_local::static_sample::TrackLocalStaticSample;
use webrtc::media_stream::track_local::{TrackLocal, TrackLocalEvent};
use webrtc::peer_connection::{
    PeerConnection, PeerConnectionBuilder, PeerConnectionEventHandler, RTCIceGatheringState, RTCPeerConnectionState,
};
use webrtc::rtp_transceiver::RtpSender;

use super::keyframe_requests::KeyframeRequests;
use super::keyframe_requests::is_keyframe_request;
use super::{LinkCounters, LinkHandler, LinkState, OperatorLink, VideoTrack};
use crate::media::EncodedFrame;
use crate::protocol::MAX_MESSAGE_BYTES;

/// Longest an answer waits for its candidates.
const GATHER_TIMEOUT: Duration = Duration::from_secs(5);
/// Encoded frames waiting to be packetized; more are dropped (and a keyframe requested).
const VIDEO_QUEUE: usize = 4;
/// Server events waiting for the `events` channel.
const EVENT_QUEUE: usize = 256;
/// The H264 the page must accept: Constrained Baseline, packetization mode 1 (browsers match
/// the profile strictly).
const H264_FMTP: &str = "level-asymmetry-allowed=1;packetization-mode=1;profile-level-id=42e01f";
const H264_PAYLOAD_TYPE: PayloadType = 102;
/// One 20 Hz frame.
const FRAME_DURATION: Duration = Duration::from_millis(50);

/// A STUN or TURN server, for the page and the server alike.
#[derive(Clone, Debug, Default, PartialEq, Eq, serde::Serialize)]
pub struct IceServer {
    /// `stun:HOST:PORT` or `turn:HOST:PORT?transport=udp`.
    pub urls: Vec<String>,
    /// TURN user name.
    #[serde(skip_serializing_if = "String::is_empty")]
    pub username: String,
    /// TURN password.
    #[serde(skip_serializing_if = "String::is_empty")]
    pub credential: String,
}

/// How the server's side of every link is set up.
#[derive(Clone, Debug)]
pub struct LinkSettings {
    /// STUN/TURN servers (also handed to the page).
    pub ice_servers: Vec<IceServer>,
    /// The address media sockets bind (0.0.0.0: every interface but loopback).
    pub udp_ip: IpAddr,
    /// Addresses to announce instead of the interfaces' (a server behind 1:1 NAT).
    pub public_ips: Vec<String>,
}

impl Default for LinkSettings {
    fn default() -> Self {
        Self { ice_servers: Vec::new(), udp_ip: IpAddr::from([0, 0, 0, 0]), public_ips: Vec::new() }
    }
}

/// Why a link could not be made.
#[derive(Debug, thiserror::Error)]
pub enum LinkError {
    /// The offer is not `{"type": "offer", "sdp": "..."}`.
    #[error("the offer is not a WebRTC session description {{\"type\": \"offer\", \"sdp\": ...}}: {0}")]
    BadOffer(String),
    /// webrtc-rs refused (an offer without H264, a socket that cannot be bound, ...).
    #[error("WebRTC: {0}")]
    WebRtc(#[from] webrtc::error::Error),
    /// The candidates were not gathered in time.
    #[error("gathering network candidates took over {0:?}")]
    GatherTimeout(Duration),
}

#[derive(Default)]
struct Counters {
    frames_sent: AtomicU64,
    frames_dropped: AtomicU64,
    events_dropped: AtomicU64,
    messages_refused: AtomicU64,
}

/// What the link's tasks share.
struct Shared {
    state: AtomicU8,
    /// The peer connection is connected; the link is `Connected` once the `events` channel is
    /// open too (so the first events, the greeting, are not sent into a channel not yet open).
    transport_up: std::sync::atomic::AtomicBool,
    events_open: std::sync::atomic::AtomicBool,
    /// 0 while unknown.
    rtt_micros: AtomicU64,
    frame_age_micros: AtomicU64,
    counters: Counters,
    events_channel: Mutex<Option<Arc<dyn DataChannel>>>,
    handler: Arc<dyn LinkHandler>,
    gathered: tokio::sync::Notify,
}

impl Shared {
    fn state(&self) -> LinkState {
        match self.state.load(Ordering::Relaxed) {
            0 => LinkState::Connecting,
            1 => LinkState::Connected,
            _ => LinkState::Closed,
        }
    }

    /// `Connected` once both the transport and the `events` channel are up.
    fn connect_when_ready(&self) {
        let ready = self.transport_up.load(Ordering::Relaxed) && self.events_open.load(Ordering::Relaxed);
        if ready && self.state() == LinkState::Connecting {
            self.set_state(LinkState::Connected);
        }
    }

    fn set_state(&self, state: LinkState) {
        let before = self.state();
        self.state.store(
            match state {
                LinkState::Connecting => 0,
                LinkState::Connected => 1,
                LinkState::Closed => 2,
            },
            Ordering::Relaxed,
        );
        // Frames sent before the page could decode them are lost: start it on a keyframe.
        if before != LinkState::Connected && state == LinkState::Connected {
            for track in VideoTrack::ALL {
                self.handler.on_keyframe_request(track);
            }
        }
    }
}

struct Events(Arc<Shared>);

#[async_trait::async_trait]
impl PeerConnectionEventHandler for Events {
    async fn on_ice_gathering_state_change(&self, state: RTCIceGatheringState) {
        if state == RTCIceGatheringState::Complete {
            self.0.gathered.notify_one();
        }
    }

    async fn on_connection_state_change(&self, state: RTCPeerConnectionState) {
        tracing::debug!(%state, "operator link");
        match state {
            RTCPeerConnectionState::Connected => {
                self.0.transport_up.store(true, Ordering::Relaxed);
                self.0.connect_when_ready();
            }
            // ICE may come back from `disconnected`: pause the video until it does.
            RTCPeerConnectionState::Disconnected => {
                self.0.transport_up.store(false, Ordering::Relaxed);
                if self.0.state() == LinkState::Connected {
                    self.0.set_state(LinkState::Connecting);
                }
            }
            RTCPeerConnectionState::Failed | RTCPeerConnectionState::Closed => self.0.set_state(LinkState::Closed),
            _ => {}
        }
    }

    async fn on_data_channel(&self, channel: Arc<dyn DataChannel>) {
        let label = channel.label().await.unwrap_or_default();
        let shared = self.0.clone();
        if label == "events" {
            if let Ok(mut slot) = shared.events_channel.lock() {
                *slot = Some(channel.clone());
            }
            if channel.ready_state().await.is_ok_and(|s| s == RTCDataChannelState::Open) {
                shared.events_open.store(true, Ordering::Relaxed);
                shared.connect_when_ready();
            }
        }
        tokio::spawn(async move {
            while let Some(event) = channel.poll().await {
                match event {
                    DataChannelEvent::OnMessage(message) => {
                        if message.data.len() > MAX_MESSAGE_BYTES {
                            shared.counters.messages_refused.fetch_add(1, Ordering::Relaxed);
                            continue;
                        }
                        let bytes = message.data.to_vec();
                        match label.as_str() {
                            "control" => shared.handler.on_control(bytes),
                            "events" => shared.handler.on_event(bytes),
                            _ => {
                                shared.counters.messages_refused.fetch_add(1, Ordering::Relaxed);
                            }
                        }
                    }
                    DataChannelEvent::OnOpen if label == "events" => {
                        shared.events_open.store(true, Ordering::Relaxed);
                        shared.connect_when_ready();
                    }
                    DataChannelEvent::OnClose => break,
                    _ => {}
                }
            }
        });
    }
}

/// The server's end of one WebRTC connection to an operator's page.
pub struct WebRtcLink {
    pc: Arc<dyn PeerConnection>,
    /// The runtime the link's tasks run on: closing may be asked from any thread.
    runtime: tokio::runtime::Handle,
    shared: Arc<Shared>,
    video: tokio::sync::mpsc::Sender<(VideoTrack, EncodedFrame, Instant)>,
    events: tokio::sync::mpsc::Sender<Vec<u8>>,
}

pub(super) fn h264() -> RTCRtpCodec {
    let feedback = |typ: &str, parameter: &str| RTCPFeedback { typ: typ.into(), parameter: parameter.into() };
    RTCRtpCodec {
        mime_type: MIME_TYPE_H264.to_owned(),
        clock_rate: 90_000,
        channels: 0,
        sdp_fmtp_line: H264_FMTP.to_owned(),
        rtcp_feedback: vec![feedback("nack", ""), feedback("nack", "pli"), feedback("ccm", "fir")],
    }
}

impl WebRtcLink {
    /// Answers the page's `offer` (a JSON session description); returns the link and the answer
    /// (JSON) once its candidates are gathered. Messages and keyframe requests go to `handler`.
    pub async fn answer(
        offer: &[u8],
        settings: &LinkSettings,
        handler: Arc<dyn LinkHandler>,
    ) -> Result<(Arc<Self>, String), LinkError> {
        let offer: RTCSessionDescription =
            serde_json::from_slice(offer).map_err(|e| LinkError::BadOffer(e.to_string()))?;
        if offer.sdp_type != RTCSdpType::Offer {
            return Err(LinkError::BadOffer(format!("its type is {}", offer.sdp_type)));
        }
        let mut media = MediaEngine::default();
        media.register_codec(
            RTCRtpCodecParameters { rtp_codec: h264(), payload_type: H264_PAYLOAD_TYPE },
            RtpCodecKind::Video,
        )?;
        let registry = register_default_interceptors(Registry::new(), &mut media)?;
        // Last in the chain, so every interceptor has seen the RTCP before it is narrowed.
        let registry = registry.with(Slot::from(14_000), KeyframeRequests::default());
        let mut setting_engine = SettingEngineBuilder::new();
        if !settings.public_ips.is_empty() {
            setting_engine = setting_engine.with_nat_1to1_ips(settings.public_ips.clone(), RTCIceCandidateType::Host);
        }
        let setting_engine = setting_engine.build();
        let ice_servers = settings
            .ice_servers
            .iter()
            .map(|s| RTCIceServer {
                urls: s.urls.clone(),
                username: s.username.clone(),
                credential: s.credential.clone(),
            })
            .collect();
        let shared = Arc::new(Shared {
            state: AtomicU8::new(0),
            transport_up: Default::default(),
            events_open: Default::default(),
            rtt_micros: AtomicU64::new(0),
            frame_age_micros: AtomicU64::new(0),
            counters: Counters::default(),
            events_channel: Mutex::new(None),
            handler,
            gathered: tokio::sync::Notify::new(),
        });
        let pc = PeerConnectionBuilder::new()
            .with_configuration(RTCConfigurationBuilder::new().with_ice_servers(ice_servers).build())
            .with_media_engine(media)
            .with_setting_engine(setting_engine)
            .with_interceptor_registry(registry)
            .with_handler(Arc::new(Events(shared.clone())))
            .with_udp_addrs(vec![format!("{}:0", settings.udp_ip)])
            .build()
            .await?;
        let pc: Arc<dyn PeerConnection> = Arc::new(pc);
        // Closed unless the link is made (an error below, or the request was dropped).
        let mut guard = CloseOnDrop(Some(pc.clone()));
        pc.set_remote_description(offer).await?;
        let mut tracks = Vec::new();
        for track in VideoTrack::ALL {
            let ssrc = rand::random::<u32>();
            let local = Arc::new(TrackLocalStaticSample::new(
                Instant::now(),
                MediaStreamTrack::new(
                    "momart".to_owned(),
                    track.id().to_owned(),
                    track.id().to_owned(),
                    RtpCodecKind::Video,
                    vec![RTCRtpEncodingParameters {
                        rtp_coding_parameters: RTCRtpCodingParameters { ssrc: Some(ssrc), ..Default::default() },
                        codec: h264(),
                        ..Default::default()
                    }],
                ),
            )?);
            let sender = pc.add_track(local.clone() as Arc<dyn TrackLocal>).await?;
            tracks.push((track, local, sender, ssrc));
        }
        let answer = pc.create_answer(None).await?;
        pc.set_local_description(answer).await?;
        if tokio::time::timeout(GATHER_TIMEOUT, shared.gathered.notified()).await.is_err() {
            // An unreachable STUN/TURN server: answer with the candidates gathered so far.
            tracing::warn!("candidate gathering took over {GATHER_TIMEOUT:?}; answering with what was gathered");
        }
        let answer = pc.local_description().await.ok_or_else(|| LinkError::BadOffer("no answer was made".into()))?;
        let answer = serde_json::to_string(&answer).map_err(|e| LinkError::BadOffer(e.to_string()))?;

        let (video, video_rx) = tokio::sync::mpsc::channel(VIDEO_QUEUE);
        let (events, events_rx) = tokio::sync::mpsc::channel(EVENT_QUEUE);
        for (track, local, _, _) in &tracks {
            tokio::spawn(forward_keyframe_requests(*track, local.clone(), shared.clone()));
        }
        tokio::spawn(write_video(tracks, video_rx, shared.clone()));
        tokio::spawn(write_events(events_rx, shared.clone()));
        tokio::spawn(measure_round_trip(Arc::downgrade(&pc), shared.clone()));
        let runtime = tokio::runtime::Handle::current();
        guard.0 = None;
        Ok((Arc::new(Self { pc, runtime, shared, video, events }), answer))
    }
}

/// Closes a peer connection that never became a link.
struct CloseOnDrop(Option<Arc<dyn PeerConnection>>);

impl Drop for CloseOnDrop {
    fn drop(&mut self) {
        if let (Some(pc), Ok(runtime)) = (self.0.take(), tokio::runtime::Handle::try_current()) {
            runtime.spawn(async move {
                let _ = pc.close().await;
            });
        }
    }
}

type Track = (VideoTrack, Arc<TrackLocalStaticSample>, Arc<dyn RtpSender>, u32);

async fn forward_keyframe_requests(track: VideoTrack, local: Arc<TrackLocalStaticSample>, shared: Arc<Shared>) {
    while let Some(event) = local.poll().await {
        let TrackLocalEvent::OnRtcpPacket(packets) = event else { continue };
        if packets.iter().any(|p| is_keyframe_request(p.as_ref())) {
            shared.handler.on_keyframe_request(track);
        }
        if shared.state() == LinkState::Closed {
            break;
        }
    }
}

async fn write_video(
    tracks: Vec<Track>,
    mut frames: tokio::sync::mpsc::Receiver<(VideoTrack, EncodedFrame, Instant)>,
    shared: Arc<Shared>,
) {
    // The payload type is the offerer's: read it from each sender once negotiated.
    let mut payload_types: Vec<Option<PayloadType>> = vec![None; tracks.len()];
    // Each sample lasts until the next one was taken, so RTP time follows the simulation's.
    let mut last_captured: Vec<Option<Instant>> = vec![None; tracks.len()];
    while let Some((which, frame, captured)) = frames.recv().await {
        let Some(i) = tracks.iter().position(|t| t.0 == which) else { continue };
        let (_, local, sender, ssrc) = &tracks[i];
        if payload_types[i].is_none() {
            payload_types[i] = sender
                .get_parameters()
                .await
                .ok()
                .and_then(|p| p.rtp_parameters.codecs.first().map(|c| c.payload_type));
        }
        let Some(payload_type) = payload_types[i] else {
            shared.counters.frames_dropped.fetch_add(1, Ordering::Relaxed);
            continue;
        };
        let duration = last_captured[i]
            .map_or(FRAME_DURATION, |last| captured.saturating_duration_since(last))
            .clamp(Duration::from_millis(1), Duration::from_secs(1));
        last_captured[i] = Some(captured);
        let sample = Sample { data: Bytes::from(frame.data), duration, ..Sample::new(Instant::now()) };
        match local.sample_writer(*ssrc, payload_type).write_sample(&sample).await {
            Ok(()) => {
                shared.counters.frames_sent.fetch_add(1, Ordering::Relaxed);
                shared.frame_age_micros.store(captured.elapsed().as_micros() as u64, Ordering::Relaxed);
            }
            Err(e) => {
                shared.counters.frames_dropped.fetch_add(1, Ordering::Relaxed);
                tracing::debug!(error = %e, "a video frame was not sent");
            }
        }
    }
}

async fn write_events(mut events: tokio::sync::mpsc::Receiver<Vec<u8>>, shared: Arc<Shared>) {
    while let Some(message) = events.recv().await {
        let channel = shared.events_channel.lock().ok().and_then(|c| c.clone());
        let Some(channel) = channel else {
            shared.counters.events_dropped.fetch_add(1, Ordering::Relaxed);
            continue;
        };
        let text = String::from_utf8_lossy(&message);
        if channel.send_text(&text).await.is_err() {
            shared.counters.events_dropped.fetch_add(1, Ordering::Relaxed);
        }
    }
}

/// Reads the transport's round trip (STUN consent checks) once a second.
async fn measure_round_trip(pc: std::sync::Weak<dyn PeerConnection>, shared: Arc<Shared>) {
    let mut every = tokio::time::interval(Duration::from_secs(1));
    loop {
        every.tick().await;
        let Some(pc) = pc.upgrade() else { return };
        if shared.state() == LinkState::Closed {
            return;
        }
        let report = pc.get_stats(Instant::now(), StatsSelector::None).await;
        let rtt = report
            .candidate_pairs()
            .filter(|p| p.nominated && p.current_round_trip_time > 0.0)
            .map(|p| p.current_round_trip_time)
            .next();
        if let Some(rtt) = rtt {
            shared.rtt_micros.store((rtt * 1e6).max(1.0) as u64, Ordering::Relaxed);
        }
    }
}

impl OperatorLink for WebRtcLink {
    fn send_video(&self, track: VideoTrack, frame: EncodedFrame, captured: Instant) {
        if self.shared.state() != LinkState::Connected {
            return;
        }
        if self.video.try_send((track, frame, captured)).is_err() {
            // A lost P-frame breaks the picture until the next keyframe: ask for one now.
            self.shared.counters.frames_dropped.fetch_add(1, Ordering::Relaxed);
            self.shared.handler.on_keyframe_request(track);
        }
    }

    fn send_event(&self, message: Vec<u8>) {
        if self.events.try_send(message).is_err() {
            self.shared.counters.events_dropped.fetch_add(1, Ordering::Relaxed);
        }
    }

    fn state(&self) -> LinkState {
        self.shared.state()
    }

    fn round_trip(&self) -> Option<Duration> {
        let micros = self.shared.rtt_micros.load(Ordering::Relaxed);
        (micros > 0).then(|| Duration::from_micros(micros))
    }

    fn frame_age(&self) -> Option<Duration> {
        let micros = self.shared.frame_age_micros.load(Ordering::Relaxed);
        (self.shared.counters.frames_sent.load(Ordering::Relaxed) > 0).then(|| Duration::from_micros(micros))
    }

    fn counters(&self) -> LinkCounters {
        let c = &self.shared.counters;
        LinkCounters {
            frames_sent: c.frames_sent.load(Ordering::Relaxed),
            frames_dropped: c.frames_dropped.load(Ordering::Relaxed),
            events_dropped: c.events_dropped.load(Ordering::Relaxed),
            messages_refused: c.messages_refused.load(Ordering::Relaxed),
        }
    }

    fn close(&self) {
        self.shared.set_state(LinkState::Closed);
        let pc = self.pc.clone();
        self.runtime.spawn(async move {
            let _ = pc.close().await;
        });
    }
}

impl Drop for WebRtcLink {
    fn drop(&mut self) {
        if self.shared.state() != LinkState::Closed {
            self.close();
        }
    }
}
