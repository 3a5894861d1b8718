//! The real server (router on a loopback socket) and a real WebRTC peer (webrtc-rs as the page):
//! the answer negotiates H264, frames of both tracks arrive and decode to the configured sizes,
//! joystick messages move the base and a grasp toggle closes the gripper (both seen in the
//! telemetry), a keyframe request is answered, a second offer resumes the same episode, and the
//! page going silent stops the base (dead-man), the finished episode is a valid file, and the
//! metrics count what was done.

use std::net::IpAddr;
use std::sync::Arc;
use std::time::{Duration, Instant};

use momart_server::app::{AppOptions, AppState, router};
use momart_server::link::{EmulatedPage, LinkSettings};
use momart_server::runner::VideoConfig;
use momart_sim::render::CameraIntrinsics;

const LOOPBACK: IpAddr = IpAddr::V4(std::net::Ipv4Addr::LOCALHOST);

const HEAD: (u32, u32) = (320, 240);
const WRIST: (u32, u32) = (160, 120);

/// The server's side of the test: the router on a loopback socket, plain HTTP.
struct Server {
    http: reqwest::Client,
    base: String,
}

impl Server {
    async fn post(&self, path: &str, token: Option<&str>, body: &str) -> (u16, String) {
        let mut request = self.http.post(format!("{}{path}", self.base)).body(body.to_owned());
        if let Some(t) = token {
            request = request.bearer_auth(t);
        }
        let response = request.send().await.expect("post");
        (response.status().as_u16(), response.text().await.expect("body"))
    }

    async fn get(&self, path: &str, token: Option<&str>) -> (u16, String) {
        let mut request = self.http.get(format!("{}{path}", self.base));
        if let Some(t) = token {
            request = request.bearer_auth(t);
        }
        let response = request.send().await.expect("get");
        (response.status().as_u16(), response.text().await.expect("body"))
    }

    async fn delete(&self, path: &str, token: &str) -> u16 {
        let response =
            self.http.delete(format!("{}{path}", self.base)).bearer_auth(token).send().await.expect("delete");
        response.status().as_u16()
    }

    /// A page connected to session `id`.
    async fn connect(&self, id: &str, token: &str) -> EmulatedPage {
        let (page, offer) = EmulatedPage::start(LOOPBACK, true).await.expect("page");
        let (status, answer) = self.post(&format!("/api/sessions/{id}/offer"), Some(token), &offer).await;
        assert_eq!(status, 200, "{answer}");
        assert!(answer.contains("H264"), "the answer negotiates H264: {answer}");
        page.accept(&answer, Duration::from_secs(10)).await.expect("the events channel opens");
        page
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
    options.link = LinkSettings { udp_ip: LOOPBACK, ..Default::default() };
    let state = Arc::new(AppState::new(options));
    let listener = tokio::net::TcpListener::bind("127.0.0.1:0").await.expect("bind");
    let addr = listener.local_addr().expect("addr");
    tokio::spawn(axum::serve(listener, router(state.clone())).into_future());
    let server = Server { http: reqwest::Client::new(), base: format!("http://{addr}") };

    let (status, body) =
        server.post("/api/sessions", None, r#"{"task":"table-cleanup-to-sink","operator":"ada"}"#).await;
    assert_eq!(status, 201, "{body}");
    let created: serde_json::Value = serde_json::from_str(&body).expect("json");
    let (id, token) =
        (created["id"].as_str().expect("id").to_owned(), created["token"].as_str().expect("token").to_owned());
    let offer_path = format!("/api/sessions/{id}/offer");

    // A bad offer and a wrong token are refused with a reason.
    let (status, body) = server.post(&offer_path, Some(&token), r#"{"type":"answer","sdp":""}"#).await;
    assert!(status == 400 && body.contains("offer"), "{status} {body}");
    let (status, body) = server.post(&offer_path, Some(&token), "not json").await;
    assert_eq!(status, 400, "{body}");
    assert_eq!(server.post(&offer_path, Some("wrong"), "{}").await.0, 403);
    assert_eq!(server.post(&offer_path, Some(&token), &"x".repeat(100_000)).await.0, 413, "an oversized offer");

    let page = server.connect(&id, &token).await;
    wait_until("decoded frames on both tracks", Duration::from_secs(20), || {
        let seen = page.seen();
        ["head", "wrist"].iter().all(|t| seen.decoded.get(*t).is_some_and(|f| f.len() >= 5))
    })
    .await;
    let seen = page.seen();
    assert_eq!(
        seen.last("task").map(|t| t["name"].clone()),
        Some("table-cleanup-to-sink".into()),
        "the page is greeted"
    );
    assert!(seen.decoded["head"].iter().all(|&s| s == (HEAD.0 as usize, HEAD.1 as usize)), "{:?}", seen.decoded);
    assert!(seen.decoded["wrist"].iter().all(|&s| s == (WRIST.0 as usize, WRIST.1 as usize)), "{:?}", seen.decoded);

    // A keyframe request (PLI) is answered with a keyframe.
    let keyframes = |page: &EmulatedPage| page.seen().keyframes.get("head").copied().unwrap_or(0);
    let before = keyframes(&page);
    page.request_keyframe("head").await.expect("pli");
    wait_until("a keyframe after the PLI", Duration::from_secs(5), || keyframes(&page) > before).await;

    // Bad data-channel messages are refused and counted, never applied.
    page.send_control(&"x".repeat(5000)).await.expect("oversized");
    page.send_control(r#"{"v":1,"seq":1,"joystick":[0.0,"NaN"]}"#).await.expect("bad number");
    page.send_event(r#"{"v":1,"type":"self_destruct"}"#).await.expect("unknown type");
    wait_until("the refusal told to the page", Duration::from_secs(5), || {
        page.seen().last("error").is_some_and(|e| e["message"].as_str().is_some_and(|m| m.contains("self_destruct")))
    })
    .await;

    // Drive: start an episode, push the joystick forward, toggle the grasp.
    page.send_event(r#"{"v":1,"type":"episode_start"}"#).await.expect("start");
    let mut seq = 0;
    for _ in 0..50 {
        seq += 1;
        page.send_control(&joystick(seq, 0.0, 1.0)).await.expect("control");
        if seq == 10 {
            page.send_event(r#"{"v":1,"type":"grasp_toggle"}"#).await.expect("grasp");
        }
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
    let status_after = |page: &EmulatedPage, step: u64| {
        page.seen().last("status").is_some_and(|s| s["recording"] == true && s["step"].as_u64() >= Some(step))
    };
    wait_until("a status while recording", Duration::from_secs(5), || status_after(&page, 40)).await;
    let seen = page.seen();
    let (first, status) =
        (seen.events.iter().find(|e| e["type"] == "status").expect("status"), seen.last("status").expect("status"));
    assert_eq!(status["grasping"], true, "{status}");
    assert_ne!(first["base"], status["base"], "the base moved");
    let latency = seen.last("latency").expect("a latency event");
    assert!(latency["frame_age_ms"].as_f64().is_some_and(|a| a > 0.0 && a < 1000.0), "{latency}");
    assert!(latency["rtt_ms"].as_f64().is_some_and(|a| a > 0.0 && a < 1000.0), "{latency}");

    // Dead-man: the joystick was held forward, then the page went silent.
    tokio::time::sleep(Duration::from_millis(1500)).await;
    let silent_from = page.seen().last("status").and_then(|s| s["step"].as_u64()).expect("step");
    wait_until("a later status", Duration::from_secs(3), || status_after(&page, silent_from + 1)).await;
    let silent_to = page.seen().last("status").and_then(|s| s["step"].as_u64()).expect("step");

    // The page's link drops and it comes back with a new offer: the same episode goes on.
    page.close().await;
    let page = server.connect(&id, &token).await;
    for _ in 0..10 {
        seq += 1;
        page.send_control(&joystick(seq, 0.0, 0.0)).await.expect("control");
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
    wait_until("a status after reconnecting", Duration::from_secs(5), || status_after(&page, silent_to + 1)).await;

    page.send_event(r#"{"v":1,"type":"episode_finish"}"#).await.expect("finish");
    wait_until("the episode to be finished", Duration::from_secs(5), || {
        page.seen().last("status").is_some_and(|s| s["recording"] == false)
    })
    .await;
    let (status, body) = server.get("/api/admin/episodes", Some("admin-secret")).await;
    assert_eq!(status, 200, "{body}");
    let index: serde_json::Value = serde_json::from_str(&body).expect("index");
    let episodes = index["episodes"].as_array().expect("episodes");
    assert_eq!(episodes.len(), 1, "one episode, across the reconnect: {index}");
    let file = dir.path().join("episodes").join(episodes[0]["file"].as_str().expect("file"));
    let data = momart_sim::episode::read_episode(&file).expect("a valid episode");
    assert!(data.actions.len() as u64 > silent_to, "{} steps", data.actions.len());
    let drove = data.actions.iter().filter(|a| a.action[0] > 0.5).count();
    assert!(drove > 20, "the joystick drove the base for {drove} steps");
    for a in data.actions.iter().filter(|a| (silent_from as u32..silent_to as u32).contains(&a.step)) {
        assert_eq!(
            &a.action[..2],
            &[0.0, 0.0],
            "the base is commanded still while the page is silent (step {})",
            a.step
        );
    }
    let moved = data.lowdim.last().expect("lowdim").base_pose[0] - data.lowdim[0].base_pose[0];
    let moved = moved.hypot(data.lowdim.last().expect("lowdim").base_pose[1] - data.lowdim[0].base_pose[1]);
    assert!(moved > 0.05, "the recorded base moved {moved} m");

    // The figures, and that ending the session takes none of them back.
    let metric = |text: &str, name: &str| -> f64 {
        text.lines()
            .find_map(|l| l.strip_prefix(&format!("{name} ")))
            .and_then(|v| v.parse().ok())
            .unwrap_or_else(|| panic!("no {name} in {text}"))
    };
    let (_, before) = server.get("/metrics", None).await;
    assert_eq!(metric(&before, "momart_sessions_connected"), 1.0, "{before}");
    for name in [
        "momart_frames_encoded_total",
        "momart_frames_sent_total",
        "momart_encode_seconds_total",
        "momart_render_seconds_total",
    ] {
        assert!(metric(&before, name) > 0.0, "{name}: {before}");
    }
    assert_eq!(server.delete(&format!("/api/sessions/{id}"), &token).await, 204);
    let (_, after) = server.get("/metrics", None).await;
    assert_eq!(metric(&after, "momart_sessions"), 0.0);
    assert_eq!(metric(&after, "momart_episodes_recorded_total"), 1.0, "{after}");
    assert!(metric(&after, "momart_frames_sent_total") >= metric(&before, "momart_frames_sent_total"));
    assert_eq!(metric(&after, "momart_link_messages_refused_total"), 1.0, "the oversized message: {after}");
    assert_eq!(metric(&after, "momart_bad_messages_total"), 2.0, "the bad number and the unknown type: {after}");
    page.close().await;
}
