//! A WebRTC peer that offers what the operator's page offers (two receive-only H264 video
//! sections, the `control` and `events` data channels) and records what arrives: for the
//! integration tests and the load benchmark, where no browser runs. Signaling is the caller's:
//! [`EmulatedPage::start`] gives the offer, [`EmulatedPage::accept`] takes the answer.

use std::collections::HashMap;
use std::sync::{Arc, Mutex};
use std::time::Duration;

use bytes::{Bytes, BytesMut};
use rtc::data_channel::RTCDataChannelInit;
use rtc::interceptor::Registry;
use rtc::peer_connection::configuration::RTCConfigurationBuilder;
use rtc::peer_connection::configuration::interceptor_registry::register_default_interceptors;
use rtc::peer_connection::configuration::media_engine::MediaEngine;
use rtc::peer_connection::sdp::RTCSessionDescription;
use rtc::rtcp::payload_feedbacks::picture_loss_indication::PictureLossIndication;
use rtc::rtp::codec::h264::H264Packet;
use rtc::rtp::packetizer::Depacketizer as _;
use rtc::rtp_transceiver::rtp_sender::{RTCRtpCodecParameters, RtpCodecKind};
use rtc::rtp_transceiver::{RTCRtpTransceiverDirection, RTCRtpTransceiverInit};
use webrtc::data_channel::{DataChannel, DataChannelEvent};
use webrtc::media_stream::track_remote::{TrackRemote, TrackRemoteEvent};
use webrtc::peer_connection::{
    PeerConnection, PeerConnectionBuilder, PeerConnectionEventHandler, RTCIceGatheringState,
};

use super::LinkError;
use super::webrtc_link::h264;

/// What the page received.
#[derive(Clone, Debug, Default)]
pub struct PageSeen {
    /// Access units (frames) received, per track id.
    pub frames: HashMap<String, usize>,
    /// Frames decoded and their sizes, per track id (when decoding).
    pub decoded: HashMap<String, Vec<(usize, usize)>>,
    /// Keyframes received, per track id.
    pub keyframes: HashMap<String, usize>,
    /// Server events, as JSON.
    pub events: Vec<serde_json::Value>,
}

impl PageSeen {
    /// The last event of `kind` (`"status"`, `"latency"`, ...).
    pub fn last(&self, kind: &str) -> Option<&serde_json::Value> {
        self.events.iter().rev().find(|e| e["type"] == kind)
    }
}

struct Page {
    seen: Arc<Mutex<PageSeen>>,
    gathered: Arc<tokio::sync::Notify>,
    tracks: Arc<Mutex<Vec<Arc<dyn TrackRemote>>>>,
    decode: bool,
}

#[async_trait::async_trait]
impl PeerConnectionEventHandler for Page {
    async fn on_ice_gathering_state_change(&self, state: RTCIceGatheringState) {
        if state == RTCIceGatheringState::Complete {
            self.gathered.notify_one();
        }
    }

    async fn on_track(&self, track: Arc<dyn TrackRemote>) {
        if let Ok(mut tracks) = self.tracks.lock() {
            tracks.push(track.clone());
        }
        tokio::spawn(receive_video(track, self.seen.clone(), self.decode));
    }
}

/// Reassembles access units from RTP, counts them and (optionally) decodes them.
async fn receive_video(track: Arc<dyn TrackRemote>, seen: Arc<Mutex<PageSeen>>, decode: bool) {
    let id = track.track_id().await;
    let mut depacketizer = H264Packet::default();
    let mut unit = BytesMut::new();
    let mut decoder = if decode { openh264::decoder::Decoder::new().ok() } else { None };
    while let Some(event) = track.poll().await {
        let TrackRemoteEvent::OnRtpPacket(packet) = event else { continue };
        if let Ok(nal) = depacketizer.depacketize(&packet.payload) {
            unit.extend_from_slice(&nal);
        }
        if !packet.header.marker {
            continue;
        }
        let frame: Bytes = std::mem::take(&mut unit).freeze();
        let keyframe = openh264::nal_units(&frame).any(|n| {
            let header = n.iter().position(|&b| b == 1).map_or(0, |p| p + 1);
            n.get(header).is_some_and(|b| b & 0x1f == 5)
        });
        let size = decoder.as_mut().and_then(|d| {
            use openh264::formats::YUVSource as _;
            d.decode(&frame).ok().flatten().map(|yuv| yuv.dimensions())
        });
        let Ok(mut seen) = seen.lock() else { return };
        *seen.frames.entry(id.clone()).or_default() += 1;
        if keyframe {
            *seen.keyframes.entry(id.clone()).or_default() += 1;
        }
        if let Some(size) = size {
            seen.decoded.entry(id.clone()).or_default().push(size);
        }
    }
}

/// The emulated page's peer connection.
pub struct EmulatedPage {
    pc: Arc<dyn PeerConnection>,
    control: Arc<dyn DataChannel>,
    events: Arc<dyn DataChannel>,
    seen: Arc<Mutex<PageSeen>>,
    tracks: Arc<Mutex<Vec<Arc<dyn TrackRemote>>>>,
    open: Arc<tokio::sync::Notify>,
}

impl EmulatedPage {
    /// A page whose sockets bind `ip` (loopback in tests); returns it and its offer (JSON).
    /// With `decode`, frames are decoded too (a test checks their size; a load test need not).
    pub async fn start(ip: std::net::IpAddr, decode: bool) -> Result<(Self, String), LinkError> {
        let mut media = MediaEngine::default();
        media.register_codec(RTCRtpCodecParameters { rtp_codec: h264(), payload_type: 96 }, RtpCodecKind::Video)?;
        let registry = register_default_interceptors(Registry::new(), &mut media)?;
        let seen = Arc::new(Mutex::new(PageSeen::default()));
        let gathered = Arc::new(tokio::sync::Notify::new());
        let tracks = Arc::new(Mutex::new(Vec::new()));
        let page = Page { seen: seen.clone(), gathered: gathered.clone(), tracks: tracks.clone(), decode };
        let pc = PeerConnectionBuilder::new()
            .with_configuration(RTCConfigurationBuilder::new().build())
            .with_media_engine(media)
            .with_interceptor_registry(registry)
            .with_handler(Arc::new(page))
            .with_udp_addrs(vec![format!("{ip}:0")])
            .build()
            .await?;
        let pc: Arc<dyn PeerConnection> = Arc::new(pc);
        let unordered = RTCDataChannelInit { ordered: false, max_retransmits: Some(0), ..Default::default() };
        let control = pc.create_data_channel("control", Some(unordered)).await?;
        let events = pc.create_data_channel("events", None).await?;
        for _ in 0..2 {
            let init = RTCRtpTransceiverInit { direction: RTCRtpTransceiverDirection::Recvonly, ..Default::default() };
            pc.add_transceiver_from_kind(RtpCodecKind::Video, Some(init)).await?;
        }
        let offer = pc.create_offer(None).await?;
        pc.set_local_description(offer).await?;
        let gather = Duration::from_secs(5);
        tokio::time::timeout(gather, gathered.notified()).await.map_err(|_| LinkError::GatherTimeout(gather))?;
        let offer = pc.local_description().await.ok_or_else(|| LinkError::BadOffer("no offer was made".into()))?;
        let offer = serde_json::to_string(&offer).map_err(|e| LinkError::BadOffer(e.to_string()))?;
        let open = Arc::new(tokio::sync::Notify::new());
        tokio::spawn(receive_events(events.clone(), seen.clone(), open.clone()));
        Ok((Self { pc, control, events, seen, tracks, open }, offer))
    }

    /// Takes the server's answer (JSON) and waits until the `events` channel is open.
    pub async fn accept(&self, answer: &str, timeout: Duration) -> Result<(), LinkError> {
        let answer: RTCSessionDescription =
            serde_json::from_str(answer).map_err(|e| LinkError::BadOffer(format!("the answer: {e}")))?;
        let opened = self.open.notified();
        self.pc.set_remote_description(answer).await?;
        tokio::time::timeout(timeout, opened).await.map_err(|_| LinkError::GatherTimeout(timeout))
    }

    /// Sends on `events`.
    pub async fn send_event(&self, json: &str) -> Result<(), LinkError> {
        Ok(self.events.send_text(json).await?)
    }

    /// Sends on `control`.
    pub async fn send_control(&self, json: &str) -> Result<(), LinkError> {
        Ok(self.control.send_text(json).await?)
    }

    /// What arrived so far.
    pub fn seen(&self) -> PageSeen {
        self.seen.lock().map(|s| s.clone()).unwrap_or_default()
    }

    /// Sends a keyframe request (PLI) for the track `id`.
    pub async fn request_keyframe(&self, id: &str) -> Result<(), LinkError> {
        let tracks = self.tracks.lock().map(|t| t.clone()).unwrap_or_default();
        for track in tracks {
            if track.track_id().await == id {
                let ssrc = track.ssrcs().await.first().copied().unwrap_or_default();
                return Ok(track
                    .write_rtcp(vec![Box::new(PictureLossIndication { sender_ssrc: 0, media_ssrc: ssrc })])
                    .await?);
            }
        }
        Err(LinkError::BadOffer(format!("no track {id}")))
    }

    /// Hangs up.
    pub async fn close(&self) {
        let _ = self.pc.close().await;
    }
}

async fn receive_events(channel: Arc<dyn DataChannel>, seen: Arc<Mutex<PageSeen>>, open: Arc<tokio::sync::Notify>) {
    while let Some(event) = channel.poll().await {
        match event {
            DataChannelEvent::OnOpen => open.notify_one(),
            DataChannelEvent::OnMessage(m) => {
                if let (Ok(v), Ok(mut seen)) = (serde_json::from_slice(&m.data), seen.lock()) {
                    seen.events.push(v);
                }
            }
            DataChannelEvent::OnClose => return,
            _ => {}
        }
    }
}
