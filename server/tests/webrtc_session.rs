//! The real server (router on a loopback socket) and a real WebRTC peer (webrtc-rs as the page):
//! the answer negotiates H264, frames of both tracks arrive and decode to the configured sizes,
//! joystick messages move the base and a grasp toggle closes the gripper (both seen in the
//! telemetry), a keyframe request is answered, a second offer resumes the same episode, and the
//! finished episode is a valid file.

use std::collections::HashMap;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use bytes::{Bytes, BytesMut};
use momart_server::app::{AppOptions, AppState, router};
use momart_server::link::LinkSettings;
use momart_server::runner::VideoConfig;
use momart_sim::render::CameraIntrinsics;
use rtc::data_channel::RTCDataChannelInit;
use rtc::interceptor::Registry;
use rtc::peer_connection::configuration::RTCConfigurationBuilder;
use rtc::peer_connection::configuration::interceptor_registry::register_default_interceptors;
use rtc::peer_connection::configuration::media_engine::{MIME_TYPE_H264, MediaEngine};
use rtc::peer_connection::sdp::RTCSessionDescription;
use rtc::rtcp::payload_feedbacks::picture_loss_indication::PictureLossIndication;
use rtc::rtp::codec::h264::H264Packet;
use rtc::rtp::packetizer::Depacketizer as _;
use rtc::rtp_transceiver::rtp_sender::{RTCPFeedback, RTCRtpCodec, RTCRtpCodecParameters, RtpCodecKind};
use rtc::rtp_transceiver::{RTCRtpTransceiverDirection, RTCRtpTransceiverInit};
use webrtc::data_channel::{DataChannel, DataChannelEvent};
use webrtc::media_stream::track_remote::{TrackRemote, TrackRemoteEvent};
use webrtc::peer_connection::{
    PeerConnection, PeerConnectionBuilder, PeerConnectionEventHandler, RTCIceGatheringState,
};

const HEAD: (u32, u32) = (320, 240);
const WRIST: (u32, u32) = (160, 120);

/// What the test page saw.
#[derive(Default)]
struct Seen {
    /// Decoded frames and their sizes, per track id.
    frames: HashMap<String, Vec<(usize, usize)>>,
    /// Keyframes received, per track id.
    keyframes: HashMap<String, usize>,
    /// Server events, decoded.
    events: Vec<serde_json::Value>,
}

struct Page {
    seen: Arc<Mutex<Seen>>,
    gathered: Arc<tokio::sync::Notify>,
    tracks: Arc<Mutex<Vec<Arc<dyn TrackRemote>>>>,
}

#[async_trait::async_trait]
impl PeerConnectionEventHandler for Page {
    async fn on_ice_gathering_state_change(&self, state: RTCIceGatheringState) {
        if state == RTCIceGatheringState::Complete {
            self.gathered.notify_one();
        }
    }

    async fn on_track(&self, track: Arc<dyn TrackRemote>) {
        self.tracks.lock().expect("tracks").push(track.clone());
        let seen = self.seen.clone();
        tokio::spawn(async move {
            let id = track.track_id().await;
            let mut depacketizer = H264Packet::default();
            let mut access_unit = BytesMut::new();
            let mut decoder = openh264::decoder::Decoder::new().expect("decoder");
            while let Some(event) = track.poll().await {
                let TrackRemoteEvent::OnRtpPacket(packet) = event else { continue };
                if let Ok(nal) = depacketizer.depacketize(&packet.payload) {
                    access_unit.extend_from_slice(&nal);
                }
                if !packet.header.marker {
                    continue;
                }
                let unit: Bytes = std::mem::take(&mut access_unit).freeze();
                let keyframe = openh264::nal_units(&unit).any(|n| {
                    let start = n.iter().position(|&b| b == 1).map_or(0, |p| p + 1);
                    n.get(start).is_some_and(|b| b & 0x1f == 5)
                });
                let decoded = decoder.decode(&unit).ok().flatten().map(|yuv| {
                    use openh264::formats::YUVSource as _;
                    yuv.dimensions()
                });
                let mut seen = seen.lock().expect("seen");
                if keyframe {
                    *seen.keyframes.entry(id.clone()).or_default() += 1;
                }
                if let Some(size) = decoded {
                    seen.frames.entry(id.clone()).or_default().push(size);
                }
            }
        });
    }
}

fn h264() -> RTCRtpCodecParameters {
    let fb = |typ: &str, parameter: &str| RTCPFeedback { typ: typ.into(), parameter: parameter.into() };
    RTCRtpCodecParameters {
        rtp_codec: RTCRtpCodec {
            mime_type: MIME_TYPE_H264.to_owned(),
            clock_rate: 90_000,
            channels: 0,
            sdp_fmtp_line: "level-asymmetry-allowed=1;packetization-mode=1;profile-level-id=42e01f".into(),
            rtcp_feedback: vec![fb("nack", ""), fb("nack", "pli"), fb("ccm", "fir")],
        },
        payload_type: 96,
        ..Default::default()
    }
}

/// A peer that offers what the phone page offers: two receive-only video sections and the two
/// data channels.
struct TestPeer {
    pc: Arc<dyn PeerConnection>,
    control: Arc<dyn DataChannel>,
    events: Arc<dyn DataChannel>,
    seen: Arc<Mutex<Seen>>,
    tracks: Arc<Mutex<Vec<Arc<dyn TrackRemote>>>>,
}

impl TestPeer {
    async fn connect(http: &reqwest_like::Client, base: &str, id: &str, token: &str) -> Self {
        let mut media = MediaEngine::default();
        media.register_codec(h264(), RtpCodecKind::Video).expect("codec");
        let registry = register_default_interceptors(Registry::new(), &mut media).expect("interceptors");
        let seen = Arc::new(Mutex::new(Seen::default()));
        let gathered = Arc::new(tokio::sync::Notify::new());
        let tracks = Arc::new(Mutex::new(Vec::new()));
        let page = Page { seen: seen.clone(), gathered: gathered.clone(), tracks: tracks.clone() };
        let pc = PeerConnectionBuilder::new()
            .with_configuration(RTCConfigurationBuilder::new().build())
            .with_media_engine(media)
            .with_interceptor_registry(registry)
            .with_handler(Arc::new(page))
            .with_udp_addrs(vec!["127.0.0.1:0"])
            .build()
            .await
            .expect("peer");
        let pc: Arc<dyn PeerConnection> = Arc::new(pc);
        let control = pc
            .create_data_channel(
                "control",
                Some(RTCDataChannelInit { ordered: false, max_retransmits: Some(0), ..Default::default() }),
            )
            .await
            .expect("control channel");
        let events = pc.create_data_channel("events", None).await.expect("events channel");
        for _ in 0..2 {
            let init = RTCRtpTransceiverInit { direction: RTCRtpTransceiverDirection::Recvonly, ..Default::default() };
            pc.add_transceiver_from_kind(RtpCodecKind::Video, Some(init)).await.expect("transceiver");
        }
        let offer = pc.create_offer(None).await.expect("offer");
        pc.set_local_description(offer).await.expect("local");
        tokio::time::timeout(Duration::from_secs(5), gathered.notified()).await.expect("gathered");
        let offer = pc.local_description().await.expect("offer");
        let (status, answer) = http
            .post(
                &format!("{base}/api/sessions/{id}/offer"),
                Some(token),
                &serde_json::to_string(&offer).expect("json"),
            )
            .await;
        assert_eq!(status, 200, "{answer}");
        assert!(answer.contains("H264"), "the answer negotiates H264: {answer}");
        let answer: RTCSessionDescription = serde_json::from_str(&answer).expect("answer");
        pc.set_remote_description(answer).await.expect("remote");
        let peer = Self { pc, control, events, seen, tracks };
        let events = peer.events.clone();
        let seen = peer.seen.clone();
        let (open_tx, open_rx) = tokio::sync::oneshot::channel();
        tokio::spawn(async move {
            let mut open_tx = Some(open_tx);
            while let Some(event) = events.poll().await {
                match event {
                    DataChannelEvent::OnOpen => {
                        if let Some(tx) = open_tx.take() {
                            let _ = tx.send(());
                        }
                    }
                    DataChannelEvent::OnMessage(m) => {
                        if let Ok(v) = serde_json::from_slice(&m.data) {
                            seen.lock().expect("seen").events.push(v);
                        }
                    }
                    _ => {}
                }
            }
        });
        tokio::time::timeout(Duration::from_secs(10), open_rx).await.expect("events channel opens").expect("open");
        peer
    }

    async fn event(&self, json: &str) {
        self.events.send_text(json).await.expect("send event");
    }

    async fn control(&self, json: &str) {
        self.control.send_text(json).await.expect("send control");
    }

    fn last_status(&self) -> Option<serde_json::Value> {
        self.seen.lock().expect("seen").events.iter().rev().find(|e| e["type"] == "status").cloned()
    }

    async fn close(&self) {
        let _ = self.pc.close().await;
    }
}

/// The little HTTP this test needs, over a plain TCP socket (the router runs without TLS here).
mod reqwest_like {
    use tokio::io::{AsyncReadExt as _, AsyncWriteExt as _};

    pub struct Client {
        pub addr: std::net::SocketAddr,
    }

    impl Client {
        pub async fn post(&self, path: &str, token: Option<&str>, body: &str) -> (u16, String) {
            self.request("POST", path, token, body).await
        }

        pub async fn get(&self, path: &str, token: Option<&str>) -> (u16, String) {
            self.request("GET", path, token, "").await
        }

        pub async fn request(&self, method: &str, url: &str, token: Option<&str>, body: &str) -> (u16, String) {
            let path = url.split_once("://").map_or(url, |(_, rest)| &rest[rest.find('/').unwrap_or(0)..]);
            let mut stream = tokio::net::TcpStream::connect(self.addr).await.expect("connect");
            let auth = token.map(|t| format!("Authorization: Bearer {t}\r\n")).unwrap_or_default();
            let request = format!(
                "{method} {path} HTTP/1.1\r\nHost: test\r\n{auth}Content-Type: application/json\r\nContent-Length: {}\r\nConnection: close\r\n\r\n{body}",
                body.len()
            );
            stream.write_all(request.as_bytes()).await.expect("write");
            let mut response = Vec::new();
            stream.read_to_end(&mut response).await.expect("read");
            let text = String::from_utf8_lossy(&response).into_owned();
            let status = text.split(' ').nth(1).and_then(|s| s.parse().ok()).unwrap_or(0);
            let body = text.split_once("\r\n\r\n").map(|(_, b)| b.to_owned()).unwrap_or_default();
            (status, body)
        }
    }
}

fn joystick(seq: u64, x: f32, y: f32) -> String {
    format!(r#"{{"v":1,"seq":{seq},"phone":null,"joystick":[{x},{y}]}}"#)
}

async fn wait_until(what: &str, timeout: Duration, mut done: impl FnMut() -> bool) {
    let start = Instant::now();
    while !done() {
        assert!(start.elapsed() < timeout, "timed out waiting for {what}");
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_webrtc_page_sees_the_robot_drives_it_and_the_episode_is_recorded() {
    let dir = tempfile::tempdir().expect("tmp");
    let mut options = AppOptions::new(dir.path().join("episodes"), "admin-secret".into());
    options.video = VideoConfig {
        head: CameraIntrinsics::fetch_head(HEAD.0, HEAD.1),
        wrist: Some(CameraIntrinsics::fetch_head(WRIST.0, WRIST.1)),
    };
    options.link = LinkSettings { udp_ip: "127.0.0.1".parse().expect("ip"), ..Default::default() };
    let state = Arc::new(AppState::new(options));
    let listener = tokio::net::TcpListener::bind("127.0.0.1:0").await.expect("bind");
    let addr = listener.local_addr().expect("addr");
    tokio::spawn(axum::serve(listener, router(state.clone())).into_future());
    let http = reqwest_like::Client { addr };
    let base = format!("http://{addr}");

    let (status, body) =
        http.post(&format!("{base}/api/sessions"), None, r#"{"task":"table-cleanup-to-sink","operator":"ada"}"#).await;
    assert_eq!(status, 201, "{body}");
    let created: serde_json::Value = serde_json::from_str(&body).expect("json");
    let (id, token) =
        (created["id"].as_str().expect("id").to_owned(), created["token"].as_str().expect("token").to_owned());

    // A bad offer is refused with a reason.
    let (status, body) =
        http.post(&format!("{base}/api/sessions/{id}/offer"), Some(&token), r#"{"type":"answer","sdp":""}"#).await;
    assert_eq!(status, 400, "{body}");
    let (status, _) = http.post(&format!("{base}/api/sessions/{id}/offer"), Some("wrong"), "{}").await;
    assert_eq!(status, 403);

    let peer = TestPeer::connect(&http, &base, &id, &token).await;
    wait_until("frames on both tracks", Duration::from_secs(20), || {
        let seen = peer.seen.lock().expect("seen");
        ["head", "wrist"].iter().all(|t| seen.frames.get(*t).is_some_and(|f| f.len() >= 5))
    })
    .await;
    {
        let seen = peer.seen.lock().expect("seen");
        assert!(
            seen.frames["head"].iter().all(|&s| s == (HEAD.0 as usize, HEAD.1 as usize)),
            "{:?}",
            seen.frames["head"]
        );
        assert!(seen.frames["wrist"].iter().all(|&s| s == (WRIST.0 as usize, WRIST.1 as usize)));
    }

    // A keyframe request (PLI) is answered with a keyframe.
    let keyframes_before = peer.seen.lock().expect("seen").keyframes.get("head").copied().unwrap_or(0);
    let head_track = {
        let tracks = peer.tracks.lock().expect("tracks").clone();
        let mut head = None;
        for t in tracks {
            if t.track_id().await == "head" {
                head = Some(t);
            }
        }
        head.expect("head track")
    };
    let ssrc = head_track.ssrcs().await[0];
    head_track
        .write_rtcp(vec![Box::new(PictureLossIndication { sender_ssrc: 0, media_ssrc: ssrc })])
        .await
        .expect("pli");
    wait_until("a keyframe after the PLI", Duration::from_secs(5), || {
        peer.seen.lock().expect("seen").keyframes.get("head").copied().unwrap_or(0) > keyframes_before
    })
    .await;

    // Drive: start an episode, push the joystick forward, toggle the grasp.
    peer.event(r#"{"v":1,"type":"episode_start"}"#).await;
    let mut seq = 0;
    for _ in 0..50 {
        seq += 1;
        peer.control(&joystick(seq, 0.0, 1.0)).await;
        if seq == 10 {
            peer.event(r#"{"v":1,"type":"grasp_toggle"}"#).await;
        }
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
    wait_until("a status while recording", Duration::from_secs(5), || {
        peer.last_status().is_some_and(|s| s["recording"] == true && s["step"].as_u64() >= Some(40))
    })
    .await;
    let status = peer.last_status().expect("status");
    let first = peer.seen.lock().expect("seen").events.iter().find(|e| e["type"] == "status").cloned().expect("status");
    assert_eq!(status["grasping"], true, "{status}");
    assert!(
        status["base"][0].as_f64() != first["base"][0].as_f64()
            || status["base"][1].as_f64() != first["base"][1].as_f64(),
        "the base moved: {first} -> {status}"
    );
    let latency = peer.seen.lock().expect("seen").events.iter().find(|e| e["type"] == "latency").cloned();
    let latency = latency.expect("a latency event");
    assert!(latency["frame_age_ms"].as_f64().is_some_and(|a| a > 0.0 && a < 1000.0), "{latency}");

    // Dead-man: the joystick was held forward, then the page went silent; the base stops.
    tokio::time::sleep(Duration::from_millis(1500)).await;
    let stopped = peer.last_status().expect("status");
    let step = stopped["step"].as_u64();
    wait_until("a later status", Duration::from_secs(3), || {
        peer.last_status().is_some_and(|s| s["step"].as_u64() > step)
    })
    .await;
    let later = peer.last_status().expect("status");
    let silent_steps = (stopped["step"].as_u64().expect("step") as u32)..(later["step"].as_u64().expect("step") as u32);

    // The page's link drops and it comes back with a new offer: the same episode goes on.
    let step_before = later["step"].as_u64().expect("step");
    peer.close().await;
    let peer = TestPeer::connect(&http, &base, &id, &token).await;
    for _ in 0..10 {
        seq += 1;
        peer.control(&joystick(seq, 0.0, 0.0)).await;
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
    wait_until("a status after reconnecting", Duration::from_secs(5), || {
        peer.last_status().is_some_and(|s| s["step"].as_u64() > Some(step_before))
    })
    .await;
    assert_eq!(peer.last_status().expect("status")["recording"], true, "the episode survived the reconnect");

    peer.event(r#"{"v":1,"type":"episode_finish"}"#).await;
    wait_until("the episode to be finished", Duration::from_secs(5), || {
        peer.last_status().is_some_and(|s| s["recording"] == false)
    })
    .await;
    let (status, body) = http.get(&format!("{base}/api/admin/episodes"), Some("admin-secret")).await;
    assert_eq!(status, 200, "{body}");
    let index: serde_json::Value = serde_json::from_str(&body).expect("index");
    let episodes = index["episodes"].as_array().expect("episodes");
    assert_eq!(episodes.len(), 1, "{index}");
    let file = dir.path().join("episodes").join(episodes[0]["file"].as_str().expect("file"));
    let data = momart_sim::episode::read_episode(&file).expect("a valid episode");
    assert!(data.actions.len() as u64 > step_before, "{} steps", data.actions.len());
    let drove = data.actions.iter().filter(|a| a.action[0] > 0.5).count();
    assert!(drove > 20, "the joystick drove the base for {drove} steps");
    for a in data.actions.iter().filter(|a| silent_steps.contains(&a.step)) {
        assert_eq!(
            &a.action[..2],
            &[0.0, 0.0],
            "the base is commanded still while the page is silent (step {})",
            a.step
        );
    }
    let moved = data.lowdim.last().expect("lowdim").base_pose[0] - data.lowdim[0].base_pose[0];
    assert!(moved.abs() > 0.05, "the recorded base moved {moved} m");
    {
        let seen = peer.seen.lock().expect("seen");
        eprintln!(
            "after reconnect: head frames {}, keyframes {:?}; {} steps recorded, base moved {moved:.2} m; {latency}",
            seen.frames.get("head").map_or(0, Vec::len),
            seen.keyframes,
            data.actions.len()
        );
    }
    // The figures, and that ending the session takes none of them back.
    let metric = |text: &str, name: &str| -> f64 {
        text.lines()
            .find_map(|l| l.strip_prefix(&format!("{name} ")))
            .and_then(|v| v.parse().ok())
            .unwrap_or_else(|| panic!("no {name} in {text}"))
    };
    let (_, before) = http.get(&format!("{base}/metrics"), None).await;
    assert_eq!(metric(&before, "momart_sessions_connected"), 1.0, "{before}");
    for name in [
        "momart_frames_encoded_total",
        "momart_frames_sent_total",
        "momart_encode_seconds_total",
        "momart_render_seconds_total",
    ] {
        assert!(metric(&before, name) > 0.0, "{name}: {before}");
    }
    let (status, _) = http.request("DELETE", &format!("{base}/api/sessions/{id}"), Some(&token), "").await;
    assert_eq!(status, 204);
    let (_, after) = http.get(&format!("{base}/metrics"), None).await;
    assert_eq!(metric(&after, "momart_sessions"), 0.0);
    assert_eq!(metric(&after, "momart_episodes_recorded_total"), 1.0, "{after}");
    assert!(metric(&after, "momart_frames_sent_total") >= metric(&before, "momart_frames_sent_total"));
    peer.close().await;
}
