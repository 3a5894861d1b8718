//! The HTTP side: sessions, their messages over HTTPS, health, metrics and the admin endpoints.
//!
//! | method and path | who | what |
//! |---|---|---|
//! | `GET /`, `/style.css`, `/src/*.js` | anyone | the operator's page |
//! | `GET /healthz` | anyone | `ok` |
//! | `GET /metrics` | anyone | Prometheus text |
//! | `GET /api/tasks` | anyone | the tasks and layouts a session can pick |
//! | `POST /api/sessions` | operator | `{task, layout, operator}` or `{invite, task?, layout?}` → `{id, token}`; 503 when full |
//! | `POST /api/sessions/{id}/control`, `/events` | the session's token | one protocol message (the HTTPS twin of the data channels) |
//! | `GET /api/sessions/{id}/events` | the session's token | server events since the last call |
//! | `DELETE /api/sessions/{id}` | the session's token | end it (its open episode is finished) |
//! | `GET /api/admin/sessions`, `DELETE /api/admin/sessions/{id}` | admin token | list, end |
//! | `POST /api/admin/invites`, `GET /api/admin/invites` | admin token | `{operator, task?, layout?, uses?}` → `{code, path}`; list |
//! | `GET /api/admin/episodes`, `GET /api/admin/episodes/{file}` | admin token | list, download |
//!
//! Tokens go in `Authorization: Bearer TOKEN`.

use std::collections::HashMap;
use std::path::PathBuf;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex};

use axum::Json;
use axum::Router;
use axum::body::Bytes;
use axum::extract::{DefaultBodyLimit, Path, State};
use axum::http::{HeaderMap, StatusCode, header};
use axum::response::{IntoResponse, Response};
use axum::routing::{delete, get, post};
use serde::{Deserialize, Serialize};

use crate::link::{IceServer, LinkError, LinkSettings, LinkState, WebRtcLink};
use crate::metrics::{Gauges, Totals};
use crate::protocol::MAX_MESSAGE_BYTES;
use crate::runner::{Inbound, SessionRunner, VideoConfig};
use crate::session::{Session, SessionConfig};
use crate::teleop::MapperConfig;
use momart_sim::Layout;
use momart_sim::render::CameraIntrinsics;

/// Largest WebRTC offer (SDP with two video sections and data channels is a few KiB).
const MAX_OFFER_BYTES: usize = 64 * 1024;

/// Longest operator name.
const MAX_OPERATOR_CHARS: usize = 64;

/// One running session as the server knows it.
struct Entry {
    token: String,
    operator: String,
    task: String,
    layout: Layout,
    runner: SessionRunner,
}

/// What the handlers are set up with.
#[derive(Clone, Debug)]
pub struct AppOptions {
    /// Where episodes are recorded.
    pub episodes_dir: PathBuf,
    /// Most sessions at once.
    pub max_sessions: usize,
    /// Token of the admin endpoints.
    pub admin_token: String,
    /// A shorter episode limit than the tasks' horizons.
    pub max_steps: Option<u32>,
    /// What operators are shown.
    pub video: VideoConfig,
    /// How WebRTC links are made.
    pub link: LinkSettings,
}

impl AppOptions {
    /// The defaults: 6 sessions, a 640x480 head view and a 240x180 wrist view.
    pub fn new(episodes_dir: PathBuf, admin_token: String) -> Self {
        Self {
            episodes_dir,
            max_sessions: 6,
            admin_token,
            max_steps: None,
            video: VideoConfig {
                head: CameraIntrinsics::fetch_head(640, 480),
                wrist: Some(CameraIntrinsics::fetch_head(240, 180)),
            },
            link: LinkSettings::default(),
        }
    }
}

/// Shared state of the handlers.
pub struct AppState {
    sessions: Mutex<HashMap<String, Entry>>,
    options: AppOptions,
    next_seed: AtomicU64,
    refused: AtomicU64,
    invites: Mutex<HashMap<String, Invite>>,
    /// Figures of the sessions that ended.
    retired: Mutex<Totals>,
}

impl AppState {
    /// State for a server set up with `options`.
    pub fn new(options: AppOptions) -> Self {
        Self {
            sessions: Mutex::new(HashMap::new()),
            options,
            next_seed: AtomicU64::new(seed_now()),
            refused: AtomicU64::new(0),
            invites: Mutex::new(HashMap::new()),
            retired: Mutex::new(Totals::default()),
        }
    }

    /// Ends the sessions that heard nothing from their operator for `grace` (the page was closed
    /// and did not come back), finishing their episodes; returns how many. A page that comes back
    /// within `grace` finds its session and episode where it left them.
    pub fn end_idle(&self, grace: std::time::Duration) -> usize {
        let now = std::time::Instant::now();
        let idle: Vec<Entry> = self
            .sessions
            .lock()
            .map(|mut sessions| {
                let ids: Vec<String> = sessions
                    .iter()
                    .filter(|(_, e)| e.runner.stats().idle_for(now) > grace)
                    .map(|(id, _)| id.clone())
                    .collect();
                ids.iter().filter_map(|id| sessions.remove(id)).collect()
            })
            .unwrap_or_default();
        let n = idle.len();
        for entry in idle {
            tracing::info!(operator = %entry.operator, "ending a session its operator left");
            self.retire(entry);
        }
        n
    }

    /// Ends every session, finishing their open episodes (graceful shutdown).
    pub fn close_all(&self) {
        let entries: Vec<Entry> =
            self.sessions.lock().map(|mut s| s.drain().map(|(_, e)| e).collect()).unwrap_or_default();
        for entry in entries {
            self.retire(entry);
        }
    }

    /// Stops a session (finishing its episode) and keeps its figures for `/metrics`.
    fn retire(&self, entry: Entry) {
        let stats = entry.runner.stats_handle();
        let link = entry.runner.link();
        entry.runner.stop();
        let last = Totals::of_stopped(&stats, link.as_deref());
        if let Ok(mut retired) = self.retired.lock() {
            retired.add(&last);
        }
    }
}

fn seed_now() -> u64 {
    std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).map_or(0, |d| d.as_secs()) * 1000
}

fn random_token() -> String {
    crate::random_hex(32)
}

/// An operator name is 1 to [`MAX_OPERATOR_CHARS`] printable characters.
fn check_operator(name: &str) -> Result<(), Response> {
    if name.is_empty() || name.chars().count() > MAX_OPERATOR_CHARS || name.chars().any(char::is_control) {
        return Err(error(
            StatusCode::BAD_REQUEST,
            format!("an operator name is 1 to {MAX_OPERATOR_CHARS} printable characters"),
        ));
    }
    Ok(())
}

/// The router.
pub fn router(state: Arc<AppState>) -> Router {
    Router::new()
        .route("/healthz", get(|| async { "ok" }))
        .route("/metrics", get(metrics))
        .route("/api/tasks", get(tasks))
        .route("/api/sessions", post(create_session))
        .route("/api/sessions/{id}", delete(end_session))
        .route("/api/sessions/{id}/offer", post(offer).layer(DefaultBodyLimit::max(MAX_OFFER_BYTES)))
        .route("/api/sessions/{id}/control", post(control))
        .route("/api/sessions/{id}/events", post(client_event).get(server_events))
        .route("/api/admin/sessions", get(admin_sessions))
        .route("/api/admin/sessions/{id}", delete(admin_end_session))
        .route("/api/admin/invites", post(admin_invite).get(admin_invites))
        .route("/api/admin/episodes", get(admin_episodes))
        .route("/api/admin/episodes/{file}", get(admin_download))
        .fallback(crate::web_client::serve)
        .layer(DefaultBodyLimit::max(MAX_MESSAGE_BYTES))
        .with_state(state)
}

/// An error answer: a status and a sentence.
fn error(status: StatusCode, message: impl Into<String>) -> Response {
    (status, Json(serde_json::json!({ "error": message.into() }))).into_response()
}

fn bearer(headers: &HeaderMap) -> Option<&str> {
    headers.get(header::AUTHORIZATION)?.to_str().ok()?.strip_prefix("Bearer ")
}

/// Compares tokens in time independent of where they differ.
fn same_token(a: &str, b: &str) -> bool {
    a.len() == b.len() && a.bytes().zip(b.bytes()).fold(0u8, |acc, (x, y)| acc | (x ^ y)) == 0
}

#[derive(Serialize)]
struct TaskList {
    tasks: Vec<&'static str>,
    layouts: Vec<String>,
}

async fn tasks() -> Json<TaskList> {
    Json(TaskList {
        tasks: momart_sim::MOMART_TASKS.to_vec(),
        layouts: Layout::ALL.iter().map(|l| l.to_string()).collect(),
    })
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct NewSession {
    #[serde(default)]
    task: Option<String>,
    #[serde(default)]
    layout: Option<String>,
    #[serde(default)]
    operator: Option<String>,
    /// An invite code from the admin: it names the operator (and may fix task and layout).
    #[serde(default)]
    invite: Option<String>,
}

/// An invitation the admin made for one operator.
#[derive(Clone, Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct Invite {
    operator: String,
    #[serde(default)]
    task: Option<String>,
    #[serde(default)]
    layout: Option<String>,
    /// Sessions it can still open.
    #[serde(default = "one")]
    uses: u32,
}

fn one() -> u32 {
    1
}

#[derive(Serialize)]
struct SessionCreated {
    id: String,
    token: String,
    /// The STUN/TURN servers the page's peer connection should use.
    ice_servers: Vec<IceServer>,
}

async fn create_session(State(state): State<Arc<AppState>>, body: Bytes) -> Response {
    let mut request: NewSession = match serde_json::from_slice(&body) {
        Ok(r) => r,
        Err(e) => {
            return error(
                StatusCode::BAD_REQUEST,
                format!("a session request is {{task, layout, operator}} or {{invite, task, layout}}: {e}"),
            );
        }
    };
    // Before an invite is used up: a full server must not cost the operator their invite.
    let full = state.sessions.lock().map_or(true, |s| s.len() >= state.options.max_sessions);
    if full {
        state.refused.fetch_add(1, Ordering::Relaxed);
        return error(
            StatusCode::SERVICE_UNAVAILABLE,
            format!("the server is full ({} sessions); try again later", state.options.max_sessions),
        );
    }
    if let Some(code) = &request.invite {
        let invite = state.invites.lock().ok().and_then(|mut invites| {
            let invite = invites.get_mut(code).filter(|i| i.uses > 0)?;
            invite.uses -= 1;
            Some(invite.clone())
        });
        let Some(invite) = invite else { return error(StatusCode::FORBIDDEN, "this invite is unknown or used up") };
        request.operator = Some(invite.operator);
        request.task = invite.task.or(request.task);
        request.layout = invite.layout.or(request.layout);
    }
    let Some(task) = request.task else { return error(StatusCode::BAD_REQUEST, "a session needs a task") };
    if !momart_sim::MOMART_TASKS.contains(&task.as_str()) {
        let known = momart_sim::MOMART_TASKS.join(", ");
        return error(StatusCode::BAD_REQUEST, format!("unknown task `{task}`; the tasks are: {known}"));
    }
    let layout = match request.layout.as_deref().unwrap_or("standard").parse::<Layout>() {
        Ok(l) => l,
        Err(e) => return error(StatusCode::BAD_REQUEST, e.to_string()),
    };
    let operator = request.operator.unwrap_or_default().trim().to_owned();
    if let Err(r) = check_operator(&operator) {
        return r;
    }
    let config = SessionConfig {
        task: task.clone(),
        layout,
        operator: operator.clone(),
        episodes_dir: state.options.episodes_dir.clone(),
        first_seed: state.next_seed.fetch_add(1000, Ordering::Relaxed),
        max_steps: state.options.max_steps,
        mapper: MapperConfig::default(),
        view: state.options.video.head,
    };
    // Building the Env takes a few milliseconds of CPU: not on the async workers.
    let session = match tokio::task::spawn_blocking(move || Session::new(config)).await {
        Ok(Ok(s)) => s,
        Ok(Err(e)) => return error(StatusCode::INTERNAL_SERVER_ERROR, format!("cannot start a session: {e}")),
        Err(e) => return error(StatusCode::INTERNAL_SERVER_ERROR, format!("cannot start a session: {e}")),
    };
    let id = random_token()[..16].to_owned();
    let token = random_token();
    let runner = match SessionRunner::start(session, format!("session-{id}"), state.options.video) {
        Ok(r) => r,
        Err(e) => return error(StatusCode::INTERNAL_SERVER_ERROR, format!("cannot start a session: {e}")),
    };
    let entry = Entry { token: token.clone(), operator, task, layout, runner };
    match state.sessions.lock() {
        Ok(mut sessions) if sessions.len() < state.options.max_sessions => {
            sessions.insert(id.clone(), entry);
        }
        _ => {
            state.refused.fetch_add(1, Ordering::Relaxed);
            return error(StatusCode::SERVICE_UNAVAILABLE, "the server is full; try again later");
        }
    }
    tracing::info!(%id, "session started");
    let ice_servers = state.options.link.ice_servers.clone();
    (StatusCode::CREATED, Json(SessionCreated { id, token, ice_servers })).into_response()
}

/// Runs `f` on the session `id` if `headers` carry its token.
fn with_session<T>(
    state: &AppState,
    id: &str,
    headers: &HeaderMap,
    f: impl FnOnce(&Entry) -> T,
) -> Result<T, Response> {
    let sessions = state.sessions.lock().map_err(|_| error(StatusCode::INTERNAL_SERVER_ERROR, "poisoned"))?;
    let entry = sessions.get(id).ok_or_else(|| error(StatusCode::NOT_FOUND, format!("no session {id}")))?;
    match bearer(headers) {
        Some(t) if same_token(t, &entry.token) => Ok(f(entry)),
        Some(_) => Err(error(StatusCode::FORBIDDEN, "wrong session token")),
        None => Err(error(StatusCode::UNAUTHORIZED, "this needs the session's token (Authorization: Bearer)")),
    }
}

fn queued(sent: bool) -> Response {
    if sent {
        StatusCode::NO_CONTENT.into_response()
    } else {
        error(StatusCode::TOO_MANY_REQUESTS, "the session is busy; message dropped")
    }
}

/// Queues one protocol message for the session `id`.
fn forward(state: &AppState, id: &str, headers: &HeaderMap, message: Inbound) -> Response {
    match with_session(state, id, headers, |e| e.runner.send(message)) {
        Ok(sent) => queued(sent),
        Err(r) => r,
    }
}

async fn control(
    State(state): State<Arc<AppState>>,
    Path(id): Path<String>,
    headers: HeaderMap,
    body: Bytes,
) -> Response {
    forward(&state, &id, &headers, Inbound::Control(body.to_vec()))
}

async fn client_event(
    State(state): State<Arc<AppState>>,
    Path(id): Path<String>,
    headers: HeaderMap,
    body: Bytes,
) -> Response {
    forward(&state, &id, &headers, Inbound::Event(body.to_vec()))
}

async fn server_events(State(state): State<Arc<AppState>>, Path(id): Path<String>, headers: HeaderMap) -> Response {
    match with_session(&state, &id, &headers, |e| e.runner.take_events()) {
        Ok(events) => {
            let encoded: Vec<serde_json::Value> =
                events.iter().filter_map(|e| serde_json::from_slice(&e.encode()).ok()).collect();
            Json(encoded).into_response()
        }
        Err(r) => r,
    }
}

/// WebRTC signaling: the page's offer in, the server's answer out. A new offer for a session
/// that has a link replaces it (the page reconnected): the session and its episode go on.
async fn offer(
    State(state): State<Arc<AppState>>,
    Path(id): Path<String>,
    headers: HeaderMap,
    body: Bytes,
) -> Response {
    let handler = match with_session(&state, &id, &headers, |e| e.runner.link_handler()) {
        Ok(h) => h,
        Err(r) => return r,
    };
    match WebRtcLink::answer(&body, &state.options.link, handler).await {
        Ok((link, answer)) => {
            let attached = with_session(&state, &id, &headers, |e| e.runner.attach(link.clone()));
            if let Err(r) = attached {
                crate::link::OperatorLink::close(link.as_ref());
                return r;
            }
            tracing::info!(%id, "operator link negotiated");
            ([(header::CONTENT_TYPE, "application/json")], answer).into_response()
        }
        Err(e @ LinkError::BadOffer(_)) => error(StatusCode::BAD_REQUEST, e.to_string()),
        Err(e) => error(StatusCode::INTERNAL_SERVER_ERROR, format!("cannot answer the offer: {e}")),
    }
}

fn remove(state: &AppState, id: &str) -> Option<Entry> {
    state.sessions.lock().ok()?.remove(id)
}

async fn end_session(State(state): State<Arc<AppState>>, Path(id): Path<String>, headers: HeaderMap) -> Response {
    if let Err(r) = with_session(&state, &id, &headers, |_| ()) {
        return r;
    }
    stop_in_background(state.clone(), remove(&state, &id)).await
}

/// Stops a session's thread (finishing its episode) off the async workers.
async fn stop_in_background(state: Arc<AppState>, entry: Option<Entry>) -> Response {
    let Some(entry) = entry else { return error(StatusCode::NOT_FOUND, "no such session") };
    match tokio::task::spawn_blocking(move || state.retire(entry)).await {
        Ok(()) => StatusCode::NO_CONTENT.into_response(),
        Err(e) => error(StatusCode::INTERNAL_SERVER_ERROR, e.to_string()),
    }
}

fn admin(state: &AppState, headers: &HeaderMap) -> Result<(), Response> {
    match bearer(headers) {
        Some(t) if same_token(t, &state.options.admin_token) => Ok(()),
        Some(_) => Err(error(StatusCode::FORBIDDEN, "wrong admin token")),
        None => Err(error(StatusCode::UNAUTHORIZED, "this needs the admin token (Authorization: Bearer)")),
    }
}

#[derive(Serialize)]
struct SessionInfo {
    id: String,
    operator: String,
    task: String,
    layout: Layout,
    recording: bool,
    ticks: u64,
    episodes_kept: u64,
    bad_messages: u64,
    last_error: Option<String>,
}

async fn admin_sessions(State(state): State<Arc<AppState>>, headers: HeaderMap) -> Response {
    if let Err(r) = admin(&state, &headers) {
        return r;
    }
    let sessions = state.sessions.lock().map(|s| {
        s.iter()
            .map(|(id, e)| {
                let stats = e.runner.stats();
                let counters = stats.counters.lock().map(|c| *c).unwrap_or_default();
                SessionInfo {
                    id: id.clone(),
                    operator: e.operator.clone(),
                    task: e.task.clone(),
                    layout: e.layout,
                    recording: stats.recording.load(Ordering::Relaxed),
                    ticks: stats.ticks.load(Ordering::Relaxed),
                    episodes_kept: counters.episodes_kept,
                    bad_messages: counters.bad_messages,
                    last_error: stats.last_error.lock().ok().and_then(|e| e.clone()),
                }
            })
            .collect::<Vec<_>>()
    });
    Json(sessions.unwrap_or_default()).into_response()
}

async fn admin_end_session(State(state): State<Arc<AppState>>, Path(id): Path<String>, headers: HeaderMap) -> Response {
    if let Err(r) = admin(&state, &headers) {
        return r;
    }
    stop_in_background(state.clone(), remove(&state, &id)).await
}

#[derive(Serialize)]
struct InviteCreated {
    code: String,
    /// The page to open, relative to the server's address.
    path: String,
}

async fn admin_invite(State(state): State<Arc<AppState>>, headers: HeaderMap, body: Bytes) -> Response {
    if let Err(r) = admin(&state, &headers) {
        return r;
    }
    let invite: Invite = match serde_json::from_slice(&body) {
        Ok(i) => i,
        Err(e) => return error(StatusCode::BAD_REQUEST, format!("an invite is {{operator, task, layout, uses}}: {e}")),
    };
    if let Err(r) = check_operator(invite.operator.trim()) {
        return r;
    }
    if let Some(task) = &invite.task
        && !momart_sim::MOMART_TASKS.contains(&task.as_str())
    {
        return error(StatusCode::BAD_REQUEST, format!("unknown task `{task}`"));
    }
    let code = random_token()[..20].to_owned();
    if let Ok(mut invites) = state.invites.lock() {
        invites.insert(code.clone(), invite);
    }
    let path = format!("/?invite={code}");
    (StatusCode::CREATED, Json(InviteCreated { code, path })).into_response()
}

async fn admin_invites(State(state): State<Arc<AppState>>, headers: HeaderMap) -> Response {
    if let Err(r) = admin(&state, &headers) {
        return r;
    }
    let invites: Vec<serde_json::Value> = state
        .invites
        .lock()
        .map(|i| i.iter().map(|(code, inv)| serde_json::json!({ "code": code, "invite": inv })).collect())
        .unwrap_or_default();
    Json(invites).into_response()
}

async fn admin_episodes(State(state): State<Arc<AppState>>, headers: HeaderMap) -> Response {
    if let Err(r) = admin(&state, &headers) {
        return r;
    }
    let dir = state.options.episodes_dir.clone();
    match tokio::task::spawn_blocking(move || momart_sim::dataset::build_index(&dir)).await {
        Ok(Ok(index)) => Json(index).into_response(),
        Ok(Err(e)) => error(StatusCode::INTERNAL_SERVER_ERROR, e.to_string()),
        Err(e) => error(StatusCode::INTERNAL_SERVER_ERROR, e.to_string()),
    }
}

async fn admin_download(State(state): State<Arc<AppState>>, Path(file): Path<String>, headers: HeaderMap) -> Response {
    if let Err(r) = admin(&state, &headers) {
        return r;
    }
    // Only a plain file name of a finished episode: no paths, no partial files.
    let valid = !file.contains(['/', '\\']) && !file.starts_with('.') && file.ends_with(".mcap");
    if !valid {
        return error(StatusCode::BAD_REQUEST, "an episode is named like NAME.mcap");
    }
    match tokio::fs::read(state.options.episodes_dir.join(&file)).await {
        Ok(bytes) => ([(header::CONTENT_TYPE, "application/x-mcap")], bytes).into_response(),
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => {
            error(StatusCode::NOT_FOUND, format!("no episode {file}"))
        }
        Err(e) => error(StatusCode::INTERNAL_SERVER_ERROR, format!("cannot read {file}: {e}")),
    }
}

async fn metrics(State(state): State<Arc<AppState>>) -> Response {
    let mut totals = state.retired.lock().map(|t| *t).unwrap_or_default();
    let mut gauges = Gauges { refused: state.refused.load(Ordering::Relaxed), ..Default::default() };
    let (mut ages, mut trips) = (Vec::new(), Vec::new());
    if let Ok(sessions) = state.sessions.lock() {
        gauges.sessions = sessions.len();
        for e in sessions.values() {
            totals.add(&Totals::of(&e.runner));
            gauges.recording += usize::from(e.runner.stats().recording.load(Ordering::Relaxed));
            if let Some(link) = e.runner.link().filter(|l| l.state() == LinkState::Connected) {
                gauges.connected += 1;
                ages.extend(link.frame_age().map(|d| d.as_secs_f64()));
                trips.extend(link.round_trip().map(|d| d.as_secs_f64()));
            }
        }
    }
    let mean = |v: &[f64]| if v.is_empty() { 0.0 } else { v.iter().sum::<f64>() / v.len() as f64 };
    gauges.frame_age_seconds = mean(&ages);
    gauges.round_trip_seconds = mean(&trips);
    ([(header::CONTENT_TYPE, "text/plain; version=0.0.4")], crate::metrics::render(&totals, &gauges)).into_response()
}
