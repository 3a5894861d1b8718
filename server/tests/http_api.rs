//! The HTTP endpoints, through the router (no network), and the real binary's graceful shutdown.

use std::sync::Arc;
use std::time::Duration;

use axum::body::Body;
use axum::http::{Request, StatusCode};
use momart_server::app::{AppOptions, AppState, router};
use tower::ServiceExt as _;

fn app(dir: &std::path::Path, max_sessions: usize) -> (axum::Router, Arc<AppState>) {
    let mut options = AppOptions::new(dir.join("episodes"), "admin-secret".into());
    options.max_sessions = max_sessions;
    options.max_steps = Some(40);
    let state = Arc::new(AppState::new(options));
    (router(state.clone()), state)
}

async fn call(
    app: &axum::Router,
    method: &str,
    uri: &str,
    token: Option<&str>,
    body: &str,
) -> (StatusCode, serde_json::Value) {
    let mut request = Request::builder().method(method).uri(uri);
    if let Some(t) = token {
        request = request.header("authorization", format!("Bearer {t}"));
    }
    let response =
        app.clone().oneshot(request.body(Body::from(body.to_owned())).expect("request")).await.expect("answer");
    let status = response.status();
    let bytes = axum::body::to_bytes(response.into_body(), 1 << 20).await.expect("body");
    (status, serde_json::from_slice(&bytes).unwrap_or(serde_json::Value::Null))
}

async fn new_session(app: &axum::Router) -> (String, String) {
    let (status, body) =
        call(app, "POST", "/api/sessions", None, r#"{"task":"table-cleanup-to-sink","operator":"grace"}"#).await;
    assert_eq!(status, StatusCode::CREATED, "{body}");
    (body["id"].as_str().expect("id").to_owned(), body["token"].as_str().expect("token").to_owned())
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn an_operator_session_through_the_endpoints_records_an_episode() {
    let dir = tempfile::tempdir().expect("tmp");
    let (app, state) = app(dir.path(), 2);
    let (id, token) = new_session(&app).await;
    let events = format!("/api/sessions/{id}/events");
    assert_eq!(
        call(&app, "POST", &events, Some(&token), r#"{"v":1,"type":"episode_start"}"#).await.0,
        StatusCode::NO_CONTENT
    );
    for seq in 1..=20 {
        let body = format!(r#"{{"v":1,"seq":{seq},"phone":null,"joystick":[0.0,1.0]}}"#);
        let (status, _) = call(&app, "POST", &format!("/api/sessions/{id}/control"), Some(&token), &body).await;
        assert_eq!(status, StatusCode::NO_CONTENT);
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
    // The 40-step horizon of this server ends the episode; the page hears of it.
    tokio::time::sleep(Duration::from_millis(1500)).await;
    let (_, heard) = call(&app, "GET", &events, Some(&token), "").await;
    let types: Vec<&str> = heard.as_array().expect("events").iter().filter_map(|e| e["type"].as_str()).collect();
    assert_eq!(types.first(), Some(&"task"), "{heard}");
    assert!(
        heard.as_array().expect("events").iter().any(|e| e["type"] == "status" && e["recording"] == false),
        "{heard}"
    );

    let (status, index) = call(&app, "GET", "/api/admin/episodes", Some("admin-secret"), "").await;
    assert_eq!(status, StatusCode::OK);
    assert_eq!(index["summary"]["episodes"], 1, "{index}");
    let file = index["episodes"][0]["file"].as_str().expect("file").to_owned();
    assert_eq!(index["episodes"][0]["source"]["operator"], "grace");
    let response = app
        .clone()
        .oneshot(
            Request::get(format!("/api/admin/episodes/{file}"))
                .header("authorization", "Bearer admin-secret")
                .body(Body::empty())
                .expect("request"),
        )
        .await
        .expect("answer");
    assert_eq!(response.status(), StatusCode::OK);
    let bytes = axum::body::to_bytes(response.into_body(), 1 << 30).await.expect("body");
    assert!(bytes.starts_with(b"\x89MCAP0\r\n"));
    let (status, _) = call(&app, "GET", "/api/admin/episodes/..%2Fadmin-token", Some("admin-secret"), "").await;
    assert_eq!(status, StatusCode::BAD_REQUEST);

    let (status, _) = call(&app, "DELETE", &format!("/api/sessions/{id}"), Some(&token), "").await;
    assert_eq!(status, StatusCode::NO_CONTENT);
    tokio::task::spawn_blocking(move || state.close_all()).await.expect("closed");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn wrong_tokens_bad_requests_and_a_full_server_get_clear_answers() {
    let dir = tempfile::tempdir().expect("tmp");
    let (app, state) = app(dir.path(), 1);
    let (status, body) = call(&app, "POST", "/api/sessions", None, r#"{"task":"fly","operator":"x"}"#).await;
    assert!(
        status == StatusCode::BAD_REQUEST && body["error"].as_str().expect("error").contains("unknown task"),
        "{body}"
    );
    let (status, _) =
        call(&app, "POST", "/api/sessions", None, r#"{"task":"table-cleanup-to-sink","operator":""}"#).await;
    assert_eq!(status, StatusCode::BAD_REQUEST);
    let (status, _) = call(&app, "POST", "/api/sessions", None, "{not json").await;
    assert_eq!(status, StatusCode::BAD_REQUEST);

    let (id, token) = new_session(&app).await;
    let (status, body) =
        call(&app, "POST", "/api/sessions", None, r#"{"task":"table-cleanup-to-sink","operator":"late"}"#).await;
    assert!(
        status == StatusCode::SERVICE_UNAVAILABLE && body["error"].as_str().expect("error").contains("full"),
        "{body}"
    );

    let control = format!("/api/sessions/{id}/control");
    assert_eq!(call(&app, "POST", &control, Some("nope"), "{}").await.0, StatusCode::FORBIDDEN);
    assert_eq!(call(&app, "POST", &control, None, "{}").await.0, StatusCode::UNAUTHORIZED);
    assert_eq!(call(&app, "POST", "/api/sessions/unknown/control", Some(&token), "{}").await.0, StatusCode::NOT_FOUND);
    let huge = "x".repeat(100_000);
    assert_eq!(call(&app, "POST", &control, Some(&token), &huge).await.0, StatusCode::PAYLOAD_TOO_LARGE);
    assert_eq!(call(&app, "GET", "/api/admin/sessions", Some(&token), "").await.0, StatusCode::FORBIDDEN);
    let (status, sessions) = call(&app, "GET", "/api/admin/sessions", Some("admin-secret"), "").await;
    assert_eq!((status, sessions.as_array().map(Vec::len)), (StatusCode::OK, Some(1)));

    // A malformed message is refused by the session and counted, not fatal.
    assert_eq!(
        call(&app, "POST", &control, Some(&token), r#"{"v":1,"seq":1,"joystick":[7,0]}"#).await.0,
        StatusCode::NO_CONTENT
    );
    tokio::time::sleep(Duration::from_millis(200)).await;
    let (_, sessions) = call(&app, "GET", "/api/admin/sessions", Some("admin-secret"), "").await;
    assert_eq!(sessions[0]["bad_messages"], 1, "{sessions}");
    let metrics =
        app.clone().oneshot(Request::get("/metrics").body(Body::empty()).expect("request")).await.expect("answer");
    let text = String::from_utf8(axum::body::to_bytes(metrics.into_body(), 1 << 20).await.expect("body").to_vec())
        .expect("utf8");
    assert!(text.contains("momart_sessions 1") && text.contains("momart_sessions_refused_total 1"), "{text}");
    tokio::task::spawn_blocking(move || state.close_all()).await.expect("closed");
}

#[test]
fn ctrl_c_finishes_the_open_episodes() {
    a_stop_signal_finishes_the_open_episodes("INT");
}

#[test]
fn sigterm_finishes_the_open_episodes() {
    a_stop_signal_finishes_the_open_episodes("TERM");
}

fn a_stop_signal_finishes_the_open_episodes(signal: &str) {
    let dir = tempfile::tempdir().expect("tmp");
    let listener = std::net::TcpListener::bind("127.0.0.1:0").expect("a free port");
    let port = listener.local_addr().expect("addr").port();
    drop(listener);
    let mut server = std::process::Command::new(env!("CARGO_BIN_EXE_momart-server"))
        .args(["--bind", &format!("127.0.0.1:{port}"), "--tls", "off", "--data-dir"])
        .arg(dir.path())
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::null())
        .spawn()
        .expect("start the server");
    let request = |method: &str, path: &str, token: Option<&str>, body: &str| -> String {
        use std::io::{Read as _, Write as _};
        let mut stream = std::net::TcpStream::connect(("127.0.0.1", port)).expect("connect");
        let auth = token.map(|t| format!("Authorization: Bearer {t}\r\n")).unwrap_or_default();
        write!(
            stream,
            "{method} {path} HTTP/1.1\r\nHost: x\r\n{auth}Content-Length: {}\r\nConnection: close\r\n\r\n{body}",
            body.len()
        )
        .expect("send");
        let mut answer = String::new();
        stream.read_to_string(&mut answer).expect("read");
        answer
    };
    let started = std::time::Instant::now();
    while std::net::TcpStream::connect(("127.0.0.1", port)).is_err() {
        assert!(started.elapsed() < Duration::from_secs(30), "the server never listened");
        std::thread::sleep(Duration::from_millis(50));
    }
    let answer = request("POST", "/api/sessions", None, r#"{"task":"table-cleanup-to-sink","operator":"sig"}"#);
    let body: serde_json::Value = serde_json::from_str(answer.split("\r\n\r\n").nth(1).expect("body")).expect("json");
    let (id, token) = (body["id"].as_str().expect("id"), body["token"].as_str().expect("token"));
    request("POST", &format!("/api/sessions/{id}/events"), Some(token), r#"{"v":1,"type":"episode_start"}"#);
    std::thread::sleep(Duration::from_millis(500));
    // bash's own `kill`: a fresh machine may lack procps' /bin/kill.
    let kill = format!("kill -{signal} {}", server.id());
    let status = std::process::Command::new("bash").arg("-c").arg(kill).status().expect("kill");
    assert!(status.success());
    assert!(server.wait().expect("wait").success(), "a clean exit");
    let episodes = dir.path().join("episodes");
    let files: Vec<_> = std::fs::read_dir(&episodes).expect("list").filter_map(Result::ok).map(|e| e.path()).collect();
    let finished: Vec<_> = files.iter().filter(|p| p.extension().is_some_and(|x| x == "mcap")).collect();
    assert_eq!(finished.len(), 1, "{files:?}");
    let data = momart_sim::episode::read_episode(finished[0]).expect("a valid episode");
    assert!(data.actions.len() >= 5, "{} steps", data.actions.len());
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_session_its_operator_left_is_ended_after_the_grace_period_and_one_that_returns_is_not() {
    let dir = tempfile::tempdir().expect("tmp");
    let (app, state) = app(dir.path(), 2);
    let (left, left_token) = new_session(&app).await;
    let (stays, stays_token) = new_session(&app).await;
    for (id, token) in [(&left, &left_token), (&stays, &stays_token)] {
        call(&app, "POST", &format!("/api/sessions/{id}/events"), Some(token), r#"{"v":1,"type":"episode_start"}"#)
            .await;
    }
    for i in 0..8 {
        tokio::time::sleep(Duration::from_millis(100)).await;
        let ping = format!(r#"{{"v":1,"type":"ping","id":{i}}}"#);
        call(&app, "POST", &format!("/api/sessions/{stays}/events"), Some(&stays_token), &ping).await;
    }
    let reaper = state.clone();
    let ended = tokio::task::spawn_blocking(move || reaper.end_idle(Duration::from_millis(500))).await.expect("reap");
    assert_eq!(ended, 1);
    assert_eq!(
        call(&app, "GET", &format!("/api/sessions/{left}/events"), Some(&left_token), "").await.0,
        StatusCode::NOT_FOUND
    );
    assert_eq!(
        call(&app, "GET", &format!("/api/sessions/{stays}/events"), Some(&stays_token), "").await.0,
        StatusCode::OK
    );
    let finished = std::fs::read_dir(dir.path().join("episodes"))
        .expect("list")
        .filter_map(Result::ok)
        .filter(|e| e.path().extension().is_some_and(|x| x == "mcap"))
        .count();
    assert_eq!(finished, 1, "the left session's episode was finished");
    tokio::task::spawn_blocking(move || state.close_all()).await.expect("closed");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn an_invite_names_the_operator_and_is_used_up() {
    let dir = tempfile::tempdir().expect("tmp");
    let (app, state) = app(dir.path(), 4);
    let invite = r#"{"operator":"invited one","task":"table-cleanup-to-sink","uses":1}"#;
    assert_eq!(call(&app, "POST", "/api/admin/invites", None, invite).await.0, StatusCode::UNAUTHORIZED);
    let (status, created) = call(&app, "POST", "/api/admin/invites", Some("admin-secret"), invite).await;
    assert_eq!(status, StatusCode::CREATED, "{created}");
    let code = created["code"].as_str().expect("code").to_owned();
    assert_eq!(created["path"], format!("/?invite={code}"));
    let open = format!(r#"{{"invite":"{code}"}}"#);
    let (status, session) = call(&app, "POST", "/api/sessions", None, &open).await;
    assert_eq!(status, StatusCode::CREATED, "{session}");
    let (_, sessions) = call(&app, "GET", "/api/admin/sessions", Some("admin-secret"), "").await;
    assert_eq!(sessions[0]["operator"], "invited one");
    assert_eq!(sessions[0]["task"], "table-cleanup-to-sink");
    let (status, body) = call(&app, "POST", "/api/sessions", None, &open).await;
    assert!(status == StatusCode::FORBIDDEN && body["error"].as_str().expect("error").contains("used up"), "{body}");
    tokio::task::spawn_blocking(move || state.close_all()).await.expect("closed");
}
