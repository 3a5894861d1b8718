//! Runs a [`Session`] on its own thread at 20 Hz, fed by a bounded inbox. While an operator's
//! link is connected it renders the operator's views each tick and hands them to the video
//! encoders (each on its own thread); server events go to the link and to an outbox that the
//! HTTPS twin of the events channel reads.

use std::collections::VecDeque;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::mpsc::{Receiver, SyncSender, TrySendError, sync_channel};
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use momart_sim::render::{CameraIntrinsics, RgbdFrame};

use crate::link::{LinkCounters, LinkHandler, LinkState, OperatorLink, VideoTrack};
use crate::media::{EncodeError, EncoderSettings, VideoStats, VideoStream};
use crate::protocol::ServerEvent;
use crate::session::{Session, SessionCounters};

/// Messages waiting for the session thread; more are refused (the sender is told).
const INBOX: usize = 256;
/// Server events kept for a client that does not collect them; the oldest are dropped.
const OUTBOX: usize = 1024;
/// One tick.
pub const TICK: Duration = Duration::from_millis(50);
/// Ticks between two `latency` events.
const LATENCY_EVERY: u64 = 20;

/// Something for the session thread.
#[derive(Debug)]
pub enum Inbound {
    /// A `control` message, raw.
    Control(Vec<u8>),
    /// An `events` message, raw.
    Event(Vec<u8>),
}

/// What the operator is shown.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct VideoConfig {
    /// The head camera's view (its size is the head track's).
    pub head: CameraIntrinsics,
    /// The wrist camera's view, or none.
    pub wrist: Option<CameraIntrinsics>,
}

/// The link the session streams to, replaced when the page reconnects.
type LinkSlot = Arc<Mutex<Option<Arc<dyn OperatorLink>>>>;

/// What the server keeps of a running session.
pub struct SessionRunner {
    inbox: SyncSender<(Inbound, Instant)>,
    outbox: Arc<Mutex<VecDeque<ServerEvent>>>,
    link: LinkSlot,
    keyframes: Arc<[AtomicBool; 2]>,
    stop: Arc<AtomicBool>,
    stats: Arc<RunnerStats>,
    thread: Option<JoinHandle<()>>,
}

/// Live figures of a session thread, for `/metrics`.
#[derive(Debug, Default)]
pub struct RunnerStats {
    /// Ticks run.
    pub ticks: AtomicU64,
    /// Ticks that started later than one tick after their deadline.
    pub deadline_misses: AtomicU64,
    /// Sum of the tick durations (µs), rendering included.
    pub tick_micros: AtomicU64,
    /// Sum of the time spent rendering the operator's views (µs).
    pub render_micros: AtomicU64,
    /// Ticks whose views were rendered.
    pub renders: AtomicU64,
    /// Messages from the link dropped because the inbox was full.
    pub inbox_full: AtomicU64,
    /// The session's counters at the last tick.
    pub counters: Mutex<SessionCounters>,
    /// Whether an episode is being recorded.
    pub recording: AtomicBool,
    /// The last error that stopped a recording, for the admin.
    pub last_error: Mutex<Option<String>>,
    /// When the last message arrived (or the session started).
    pub last_message: Mutex<Option<Instant>>,
    /// The encoders' figures, head first.
    pub video: Vec<Arc<VideoStats>>,
    /// What the links this session had before its current one counted.
    pub earlier_links: Mutex<LinkCounters>,
}

impl RunnerStats {
    /// How long the session has heard nothing from its operator.
    pub fn idle_for(&self, now: Instant) -> Duration {
        self.last_message.lock().ok().and_then(|t| *t).map_or(Duration::ZERO, |t| now.saturating_duration_since(t))
    }
}

/// Hands a link's messages to the session thread.
struct Inlet {
    inbox: SyncSender<(Inbound, Instant)>,
    keyframes: Arc<[AtomicBool; 2]>,
    stats: Arc<RunnerStats>,
}

impl Inlet {
    fn send(&self, message: Inbound) {
        if self.inbox.try_send((message, Instant::now())).is_err() {
            self.stats.inbox_full.fetch_add(1, Ordering::Relaxed);
        }
    }
}

impl LinkHandler for Inlet {
    fn on_control(&self, bytes: Vec<u8>) {
        self.send(Inbound::Control(bytes));
    }

    fn on_event(&self, bytes: Vec<u8>) {
        self.send(Inbound::Event(bytes));
    }

    fn on_keyframe_request(&self, track: VideoTrack) {
        self.keyframes[track as usize].store(true, Ordering::Relaxed);
    }
}

impl SessionRunner {
    /// Starts `session` on its own thread, with encoders for `video`.
    pub fn start(session: Session, name: String, video: VideoConfig) -> Result<Self, RunnerError> {
        let (inbox, rx) = sync_channel(INBOX);
        let outbox = Arc::new(Mutex::new(VecDeque::new()));
        let stop = Arc::new(AtomicBool::new(false));
        let link: LinkSlot = Arc::new(Mutex::new(None));
        let keyframes = Arc::new([AtomicBool::new(false), AtomicBool::new(false)]);
        let mut views = vec![(VideoTrack::Head, video.head)];
        views.extend(video.wrist.map(|k| (VideoTrack::Wrist, k)));
        let mut streams = Vec::new();
        for (track, k) in views {
            let link = link.clone();
            let sink = Box::new(move |frame, captured| {
                let current = link.lock().ok().and_then(|l| l.clone());
                if let Some(l) = current {
                    l.send_video(track, frame, captured);
                }
            });
            let stream = VideoStream::start(
                format!("{name}-{}", track.id()),
                EncoderSettings::for_view(k.width, k.height),
                sink,
            )?;
            streams.push((track, k, stream));
        }
        let stats = Arc::new(RunnerStats {
            last_message: Mutex::new(Some(Instant::now())),
            video: streams.iter().map(|(_, _, s)| s.stats().clone()).collect(),
            ..Default::default()
        });
        let thread = {
            let worker = Worker {
                session,
                rx,
                outbox: outbox.clone(),
                link: link.clone(),
                keyframes: keyframes.clone(),
                greeted: None,
                stop: stop.clone(),
                stats: stats.clone(),
                streams,
            };
            std::thread::Builder::new().name(name).spawn(move || worker.run()).map_err(RunnerError::Thread)?
        };
        Ok(Self { inbox, outbox, link, keyframes, stop, stats, thread: Some(thread) })
    }

    /// Queues a message; `false` when the inbox is full or the session has ended.
    pub fn send(&self, message: Inbound) -> bool {
        match self.inbox.try_send((message, Instant::now())) {
            Ok(()) => true,
            Err(TrySendError::Full(_) | TrySendError::Disconnected(_)) => false,
        }
    }

    /// What a new link should hand its messages to.
    pub fn link_handler(&self) -> Arc<dyn LinkHandler> {
        Arc::new(Inlet { inbox: self.inbox.clone(), keyframes: self.keyframes.clone(), stats: self.stats.clone() })
    }

    /// Makes `link` the session's link, closing the one it replaces (the page reconnected).
    pub fn attach(&self, link: Arc<dyn OperatorLink>) {
        let old = self.link.lock().ok().and_then(|mut slot| slot.replace(link));
        if let Some(old) = old {
            old.close();
            if let Ok(mut earlier) = self.stats.earlier_links.lock() {
                earlier.add(&old.counters());
            }
        }
    }

    /// The current link.
    pub fn link(&self) -> Option<Arc<dyn OperatorLink>> {
        self.link.lock().ok().and_then(|l| l.clone())
    }

    /// Server events since the last call.
    pub fn take_events(&self) -> Vec<ServerEvent> {
        self.outbox.lock().map(|mut o| o.drain(..).collect()).unwrap_or_default()
    }

    /// Live figures.
    pub fn stats(&self) -> &RunnerStats {
        &self.stats
    }

    /// Live figures, kept after the runner stops.
    pub fn stats_handle(&self) -> Arc<RunnerStats> {
        self.stats.clone()
    }

    /// Stops the thread, which finishes an open episode, and waits for it.
    pub fn stop(self) {
        // Dropping does it.
    }
}

/// Why a session could not start.
#[derive(Debug, thiserror::Error)]
pub enum RunnerError {
    /// An encoder could not be made.
    #[error(transparent)]
    Encoder(#[from] EncodeError),
    /// The thread could not be started.
    #[error("cannot start a session thread: {0}")]
    Thread(std::io::Error),
}

impl Drop for SessionRunner {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        if let Some(thread) = self.thread.take() {
            let _ = thread.join();
        }
        if let Some(link) = self.link() {
            link.close();
        }
    }
}

/// The session thread's state.
struct Worker {
    session: Session,
    rx: Receiver<(Inbound, Instant)>,
    outbox: Arc<Mutex<VecDeque<ServerEvent>>>,
    link: LinkSlot,
    keyframes: Arc<[AtomicBool; 2]>,
    /// The link last greeted (its address), so that each new one is greeted once.
    greeted: Option<usize>,
    stop: Arc<AtomicBool>,
    stats: Arc<RunnerStats>,
    streams: Vec<(VideoTrack, CameraIntrinsics, VideoStream)>,
}

impl Worker {
    fn run(mut self) {
        let mut deadline = Instant::now() + TICK;
        let (mut head, mut wrist) = (RgbdFrame::default(), RgbdFrame::default());
        while !self.stop.load(Ordering::Relaxed) {
            self.take_messages();
            let started = Instant::now();
            if started > deadline + TICK {
                self.stats.deadline_misses.fetch_add(1, Ordering::Relaxed);
                deadline = started;
            }
            if let Err(e) = self.session.tick(started) {
                tracing::error!(error = %e, "a session's recording stopped");
                if let Ok(mut last) = self.stats.last_error.lock() {
                    *last = Some(e.to_string());
                }
            }
            let stepped = Instant::now();
            let link = self.link.lock().ok().and_then(|l| l.clone());
            let connected = link.as_ref().is_some_and(|l| l.state() == LinkState::Connected);
            if connected {
                self.stream_views(&mut head, &mut wrist, stepped);
            }
            let ticks = self.stats.ticks.fetch_add(1, Ordering::Relaxed) + 1;
            self.stats.tick_micros.fetch_add(started.elapsed().as_micros() as u64, Ordering::Relaxed);
            self.stats.recording.store(self.session.recording(), Ordering::Relaxed);
            if let Ok(mut c) = self.stats.counters.lock() {
                *c = self.session.counters();
            }
            let mut events = self.session.drain_events();
            // Greet each link once, when it first shows up connected.
            let link_id = link.as_ref().map(|l| Arc::as_ptr(l) as *const () as usize);
            if connected && link_id != self.greeted {
                self.greeted = link_id;
                events.splice(0..0, self.session.greet_new_link());
            }
            if let Some(link) = link.as_ref().filter(|_| connected && ticks.is_multiple_of(LATENCY_EVERY)) {
                events.push(ServerEvent::Latency {
                    rtt_ms: link.round_trip().map_or(0.0, |d| d.as_secs_f32() * 1000.0),
                    frame_age_ms: link.frame_age().map_or(0.0, |d| d.as_secs_f32() * 1000.0),
                });
            }
            if let Some(link) = &link {
                for event in &events {
                    link.send_event(event.encode());
                }
            }
            if let Ok(mut o) = self.outbox.lock() {
                o.extend(events);
                let excess = o.len().saturating_sub(OUTBOX);
                o.drain(..excess);
            }
            deadline += TICK;
            std::thread::sleep(deadline.saturating_duration_since(Instant::now()));
        }
        // Encoders first, so no frame goes to a link being closed.
        self.streams.clear();
        if let Err(e) = self.session.close() {
            tracing::error!(error = %e, "could not finish a session's last episode");
        }
    }

    fn take_messages(&mut self) {
        while let Ok((message, at)) = self.rx.try_recv() {
            if let Ok(mut last) = self.stats.last_message.lock() {
                *last = Some(at);
            }
            let result = match message {
                Inbound::Control(bytes) => self.session.on_control(&bytes, at).map_err(|e| e.to_string()),
                Inbound::Event(bytes) => self.session.on_event(&bytes).map_err(|e| e.to_string()),
            };
            if let Err(e) = result {
                tracing::debug!(error = %e, "refused a message");
            }
        }
    }

    /// Renders the operator's views of the step that ended at `stepped` and hands them to the
    /// encoders.
    fn stream_views(&mut self, head: &mut RgbdFrame, wrist: &mut RgbdFrame, stepped: Instant) {
        let started = Instant::now();
        let wrist_k = self.streams.iter().find(|s| s.0 == VideoTrack::Wrist).map(|s| s.1);
        self.session.render_views(head, wrist_k.as_ref().map(|k| (k, &mut *wrist)));
        self.stats.render_micros.fetch_add(started.elapsed().as_micros() as u64, Ordering::Relaxed);
        self.stats.renders.fetch_add(1, Ordering::Relaxed);
        for (track, _, stream) in &self.streams {
            if self.keyframes[*track as usize].swap(false, Ordering::Relaxed) {
                stream.request_keyframe();
            }
            let frame = if *track == VideoTrack::Head { &head.rgb } else { &wrist.rgb };
            stream.push(frame.clone(), stepped);
        }
    }
}
