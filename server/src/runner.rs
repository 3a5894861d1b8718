//! Runs a [`Session`] on its own thread at 20 Hz, fed by a bounded inbox.

use std::collections::VecDeque;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::mpsc::{Receiver, SyncSender, TrySendError, sync_channel};
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use crate::protocol::ServerEvent;
use crate::session::{Session, SessionCounters};

/// Messages waiting for the session thread; more are refused (the sender is told).
const INBOX: usize = 256;
/// Server events kept for a client that does not collect them; the oldest are dropped.
const OUTBOX: usize = 1024;
/// One tick.
pub const TICK: Duration = Duration::from_millis(50);

/// Something for the session thread.
#[derive(Debug)]
pub enum Inbound {
    /// A `control` message, raw.
    Control(Vec<u8>),
    /// An `events` message, raw.
    Event(Vec<u8>),
}

/// What the server keeps of a running session.
pub struct SessionRunner {
    inbox: SyncSender<(Inbound, Instant)>,
    outbox: Arc<Mutex<VecDeque<ServerEvent>>>,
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
    /// Sum of the tick durations (µs).
    pub tick_micros: AtomicU64,
    /// The session's counters at the last tick.
    pub counters: Mutex<SessionCounters>,
    /// Whether an episode is being recorded.
    pub recording: AtomicBool,
    /// The last error that stopped a recording, for the admin.
    pub last_error: Mutex<Option<String>>,
    /// When the last message arrived (or the session started).
    pub last_message: Mutex<Option<Instant>>,
}

impl RunnerStats {
    /// How long the session has heard nothing from its operator.
    pub fn idle_for(&self, now: Instant) -> Duration {
        self.last_message.lock().ok().and_then(|t| *t).map_or(Duration::ZERO, |t| now.saturating_duration_since(t))
    }
}

impl SessionRunner {
    /// Starts `session` on its own thread.
    pub fn start(session: Session, name: String) -> std::io::Result<Self> {
        let (inbox, rx) = sync_channel(INBOX);
        let outbox = Arc::new(Mutex::new(VecDeque::new()));
        let stop = Arc::new(AtomicBool::new(false));
        let stats = Arc::new(RunnerStats { last_message: Mutex::new(Some(Instant::now())), ..Default::default() });
        let thread = {
            let (outbox, stop, stats) = (outbox.clone(), stop.clone(), stats.clone());
            std::thread::Builder::new().name(name).spawn(move || run(session, rx, outbox, stop, stats))?
        };
        Ok(Self { inbox, outbox, stop, stats, thread: Some(thread) })
    }

    /// Queues a message; `false` when the inbox is full or the session has ended.
    pub fn send(&self, message: Inbound) -> bool {
        match self.inbox.try_send((message, Instant::now())) {
            Ok(()) => true,
            Err(TrySendError::Full(_) | TrySendError::Disconnected(_)) => false,
        }
    }

    /// Server events since the last call.
    pub fn take_events(&self) -> Vec<ServerEvent> {
        self.outbox.lock().map(|mut o| o.drain(..).collect()).unwrap_or_default()
    }

    /// Live figures.
    pub fn stats(&self) -> &RunnerStats {
        &self.stats
    }

    /// Stops the thread, which finishes an open episode, and waits for it.
    pub fn stop(self) {
        // Dropping does it.
    }
}

impl Drop for SessionRunner {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        if let Some(thread) = self.thread.take() {
            let _ = thread.join();
        }
    }
}

fn run(
    mut session: Session,
    rx: Receiver<(Inbound, Instant)>,
    outbox: Arc<Mutex<VecDeque<ServerEvent>>>,
    stop: Arc<AtomicBool>,
    stats: Arc<RunnerStats>,
) {
    let mut deadline = Instant::now() + TICK;
    while !stop.load(Ordering::Relaxed) {
        while let Ok((message, at)) = rx.try_recv() {
            if let Ok(mut last) = stats.last_message.lock() {
                *last = Some(at);
            }
            let result = match message {
                Inbound::Control(bytes) => session.on_control(&bytes, at).map_err(|e| e.to_string()),
                Inbound::Event(bytes) => session.on_event(&bytes).map_err(|e| e.to_string()),
            };
            if let Err(e) = result {
                tracing::debug!(error = %e, "refused a message");
            }
        }
        let started = Instant::now();
        if started > deadline + TICK {
            stats.deadline_misses.fetch_add(1, Ordering::Relaxed);
            deadline = started;
        }
        if let Err(e) = session.tick(started) {
            tracing::error!(error = %e, "a session's recording stopped");
            if let Ok(mut last) = stats.last_error.lock() {
                *last = Some(e.to_string());
            }
        }
        stats.ticks.fetch_add(1, Ordering::Relaxed);
        stats.tick_micros.fetch_add(started.elapsed().as_micros() as u64, Ordering::Relaxed);
        stats.recording.store(session.recording(), Ordering::Relaxed);
        if let Ok(mut c) = stats.counters.lock() {
            *c = session.counters();
        }
        if let Ok(mut o) = outbox.lock() {
            o.extend(session.drain_events());
            let excess = o.len().saturating_sub(OUTBOX);
            o.drain(..excess);
        }
        deadline += TICK;
        std::thread::sleep(deadline.saturating_duration_since(Instant::now()));
    }
    if let Err(e) = session.close() {
        tracing::error!(error = %e, "could not finish a session's last episode");
    }
}
