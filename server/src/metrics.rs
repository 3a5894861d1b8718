//! `/metrics` in Prometheus text format. Counters cover every session the server ran: a session
//! that ends adds its last figures to the retired totals, so no counter ever goes down.

use std::fmt::Write as _;
use std::sync::atomic::Ordering;

use crate::link::OperatorLink;
use crate::runner::{RunnerStats, SessionRunner};

/// Counted figures of one or more sessions.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Totals {
    /// 20 Hz ticks run.
    pub ticks: u64,
    /// Ticks that started over a tick late.
    pub deadline_misses: u64,
    /// Time in ticks (step, record, render), µs.
    pub tick_micros: u64,
    /// Renders of the operator's views.
    pub renders: u64,
    /// Time rendering them, µs.
    pub render_micros: u64,
    /// Frames encoded.
    pub frames_encoded: u64,
    /// Time encoding, µs.
    pub encode_micros: u64,
    /// Frames replaced before the encoder got to them.
    pub frames_stale: u64,
    /// Encoded bytes.
    pub video_bytes: u64,
    /// Frames sent over links.
    pub frames_sent: u64,
    /// Frames a link could not take.
    pub frames_dropped: u64,
    /// Server events a link could not take.
    pub events_dropped: u64,
    /// Data-channel messages refused unread (over the size limit, unknown channel).
    pub messages_refused: u64,
    /// Episodes kept.
    pub episodes_kept: u64,
    /// Episodes discarded by operators.
    pub episodes_discarded: u64,
    /// Operator messages refused.
    pub bad_messages: u64,
    /// Link messages dropped at a full inbox.
    pub inbox_full: u64,
}

impl Totals {
    /// The figures of one running session, with those of its links.
    pub fn of(runner: &SessionRunner) -> Self {
        Self::of_stopped(runner.stats(), runner.link().as_deref())
    }

    /// The figures of a session from its stats and its last link.
    pub fn of_stopped(s: &RunnerStats, link: Option<&dyn OperatorLink>) -> Self {
        let counters = s.counters.lock().map(|c| *c).unwrap_or_default();
        let mut link = link.map(|l| l.counters()).unwrap_or_default();
        if let Ok(earlier) = s.earlier_links.lock() {
            link.add(&earlier);
        }
        let video = |f: fn(&crate::media::VideoStats) -> u64| s.video.iter().map(|v| f(v)).sum::<u64>();
        Self {
            ticks: s.ticks.load(Ordering::Relaxed),
            deadline_misses: s.deadline_misses.load(Ordering::Relaxed),
            tick_micros: s.tick_micros.load(Ordering::Relaxed),
            renders: s.renders.load(Ordering::Relaxed),
            render_micros: s.render_micros.load(Ordering::Relaxed),
            frames_encoded: video(|v| v.frames_encoded.load(Ordering::Relaxed)),
            encode_micros: video(|v| v.encode_micros.load(Ordering::Relaxed)),
            frames_stale: video(|v| v.frames_dropped.load(Ordering::Relaxed)),
            video_bytes: video(|v| v.bytes.load(Ordering::Relaxed)),
            frames_sent: link.frames_sent,
            frames_dropped: link.frames_dropped,
            events_dropped: link.events_dropped,
            messages_refused: link.messages_refused,
            episodes_kept: counters.episodes_kept,
            episodes_discarded: counters.episodes_discarded,
            bad_messages: counters.bad_messages,
            inbox_full: s.inbox_full.load(Ordering::Relaxed),
        }
    }

    /// Adds `other`'s figures.
    pub fn add(&mut self, other: &Totals) {
        let Totals {
            ticks,
            deadline_misses,
            tick_micros,
            renders,
            render_micros,
            frames_encoded,
            encode_micros,
            frames_stale,
            video_bytes,
            frames_sent,
            frames_dropped,
            events_dropped,
            messages_refused,
            episodes_kept,
            episodes_discarded,
            bad_messages,
            inbox_full,
        } = other;
        self.ticks += ticks;
        self.deadline_misses += deadline_misses;
        self.tick_micros += tick_micros;
        self.renders += renders;
        self.render_micros += render_micros;
        self.frames_encoded += frames_encoded;
        self.encode_micros += encode_micros;
        self.frames_stale += frames_stale;
        self.video_bytes += video_bytes;
        self.frames_sent += frames_sent;
        self.frames_dropped += frames_dropped;
        self.events_dropped += events_dropped;
        self.messages_refused += messages_refused;
        self.episodes_kept += episodes_kept;
        self.episodes_discarded += episodes_discarded;
        self.bad_messages += bad_messages;
        self.inbox_full += inbox_full;
    }
}

/// Gauges: the state now.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Gauges {
    /// Sessions running.
    pub sessions: usize,
    /// Sessions recording an episode.
    pub recording: usize,
    /// Sessions with a connected link.
    pub connected: usize,
    /// Mean age of the last frame sent, over connected links (s).
    pub frame_age_seconds: f64,
    /// Mean transport round trip, over connected links (s).
    pub round_trip_seconds: f64,
    /// Sessions refused because the server was full (a counter).
    pub refused: u64,
}

/// The Prometheus text.
pub fn render(totals: &Totals, gauges: &Gauges) -> String {
    let mut out = String::new();
    let mut metric = |name: &str, kind: &str, help: &str, value: f64| {
        let _ = write!(out, "# HELP {name} {help}\n# TYPE {name} {kind}\n{name} {value}\n");
    };
    let t = totals;
    metric("momart_sessions", "gauge", "Operator sessions running.", gauges.sessions as f64);
    metric("momart_sessions_recording", "gauge", "Sessions recording an episode.", gauges.recording as f64);
    metric(
        "momart_sessions_connected",
        "gauge",
        "Sessions whose page is connected by WebRTC.",
        gauges.connected as f64,
    );
    metric(
        "momart_sessions_refused_total",
        "counter",
        "Sessions refused because the server was full.",
        gauges.refused as f64,
    );
    metric("momart_ticks_total", "counter", "20 Hz session ticks.", t.ticks as f64);
    metric("momart_tick_seconds_total", "counter", "Time in ticks: step, record, render.", t.tick_micros as f64 * 1e-6);
    metric("momart_deadline_misses_total", "counter", "Ticks that started over a tick late.", t.deadline_misses as f64);
    metric("momart_renders_total", "counter", "Renders of the operator's views.", t.renders as f64);
    metric(
        "momart_render_seconds_total",
        "counter",
        "Time rendering the operator's views.",
        t.render_micros as f64 * 1e-6,
    );
    metric("momart_frames_encoded_total", "counter", "H264 frames encoded.", t.frames_encoded as f64);
    metric("momart_encode_seconds_total", "counter", "Time encoding H264.", t.encode_micros as f64 * 1e-6);
    metric(
        "momart_frames_stale_total",
        "counter",
        "Frames replaced by a newer one before the encoder got to them.",
        t.frames_stale as f64,
    );
    metric("momart_video_bytes_total", "counter", "Encoded video bytes.", t.video_bytes as f64);
    metric("momart_frames_sent_total", "counter", "Video frames sent to pages.", t.frames_sent as f64);
    metric("momart_frames_dropped_total", "counter", "Video frames a link could not take.", t.frames_dropped as f64);
    metric(
        "momart_frame_age_seconds",
        "gauge",
        "Sim step to its frame leaving the server, mean over links.",
        gauges.frame_age_seconds,
    );
    metric("momart_round_trip_seconds", "gauge", "Transport round trip, mean over links.", gauges.round_trip_seconds);
    metric("momart_episodes_recorded_total", "counter", "Episodes finished and kept.", t.episodes_kept as f64);
    metric(
        "momart_episodes_discarded_total",
        "counter",
        "Episodes discarded by operators.",
        t.episodes_discarded as f64,
    );
    metric("momart_bad_messages_total", "counter", "Operator messages refused by the decoders.", t.bad_messages as f64);
    metric(
        "momart_link_messages_refused_total",
        "counter",
        "Data-channel messages refused unread (over 4 KiB, unknown channel).",
        t.messages_refused as f64,
    );
    metric("momart_events_dropped_total", "counter", "Server events a link could not take.", t.events_dropped as f64);
    metric(
        "momart_inbox_full_total",
        "counter",
        "Operator messages dropped at a full session inbox.",
        t.inbox_full as f64,
    );
    out
}
