//! One video track's encoder on its own thread, fed through a one-frame mailbox: a frame that
//! was not encoded before the next one arrived is replaced (and counted), so latency never
//! builds up behind a slow encoder.

use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Condvar, Mutex};
use std::thread::JoinHandle;
use std::time::Instant;

use super::h264_encoder::{EncodeError, EncodedFrame, EncoderSettings, H264Encoder};

/// Where encoded frames go, with the instant their picture was taken.
pub type FrameSink = Box<dyn FnMut(EncodedFrame, Instant) + Send>;

/// Live figures of one stream, for `/metrics`.
#[derive(Debug, Default)]
pub struct VideoStats {
    /// Frames handed to the stream.
    pub frames_in: AtomicU64,
    /// Frames encoded and passed on.
    pub frames_encoded: AtomicU64,
    /// Frames replaced by a newer one before the encoder got to them.
    pub frames_dropped: AtomicU64,
    /// Keyframes produced.
    pub keyframes: AtomicU64,
    /// Sum of the encode times (µs).
    pub encode_micros: AtomicU64,
    /// Encoded bytes.
    pub bytes: AtomicU64,
}

#[derive(Default)]
struct Mailbox {
    frame: Option<(Vec<u8>, Instant)>,
    keyframe_requested: bool,
    stopping: bool,
}

struct Shared {
    mailbox: Mutex<Mailbox>,
    wake: Condvar,
}

/// A running encoder thread.
pub struct VideoStream {
    shared: Arc<Shared>,
    stats: Arc<VideoStats>,
    thread: Option<JoinHandle<()>>,
}

impl VideoStream {
    /// Starts an encoder for `settings` whose frames go to `sink`.
    pub fn start(name: String, settings: EncoderSettings, mut sink: FrameSink) -> Result<Self, EncodeError> {
        let mut encoder = H264Encoder::new(settings)?;
        let shared = Arc::new(Shared { mailbox: Mutex::new(Mailbox::default()), wake: Condvar::new() });
        let stats = Arc::new(VideoStats::default());
        let thread = {
            let (shared, stats) = (shared.clone(), stats.clone());
            std::thread::Builder::new()
                .name(name)
                .spawn(move || {
                    while let Some((rgb, captured, keyframe)) = next_frame(&shared) {
                        if keyframe {
                            encoder.request_keyframe();
                        }
                        let started = Instant::now();
                        match encoder.encode(&rgb) {
                            Ok(frame) => {
                                stats.encode_micros.fetch_add(started.elapsed().as_micros() as u64, Ordering::Relaxed);
                                stats.frames_encoded.fetch_add(1, Ordering::Relaxed);
                                stats.keyframes.fetch_add(u64::from(frame.keyframe), Ordering::Relaxed);
                                stats.bytes.fetch_add(frame.data.len() as u64, Ordering::Relaxed);
                                sink(frame, captured);
                            }
                            Err(e) => tracing::error!(error = %e, "a video frame could not be encoded"),
                        }
                    }
                })
                .map_err(EncodeError::Thread)?
        };
        Ok(Self { shared, stats, thread: Some(thread) })
    }

    /// Hands over a frame taken at `captured`, replacing one still waiting.
    pub fn push(&self, rgb: Vec<u8>, captured: Instant) {
        self.stats.frames_in.fetch_add(1, Ordering::Relaxed);
        if let Ok(mut mailbox) = self.shared.mailbox.lock()
            && mailbox.frame.replace((rgb, captured)).is_some()
        {
            self.stats.frames_dropped.fetch_add(1, Ordering::Relaxed);
        }
        self.shared.wake.notify_one();
    }

    /// Makes the next encoded frame a keyframe.
    pub fn request_keyframe(&self) {
        if let Ok(mut mailbox) = self.shared.mailbox.lock() {
            mailbox.keyframe_requested = true;
        }
    }

    /// Live figures.
    pub fn stats(&self) -> &Arc<VideoStats> {
        &self.stats
    }
}

/// Waits for the next frame; `None` once the stream is stopping.
fn next_frame(shared: &Shared) -> Option<(Vec<u8>, Instant, bool)> {
    let mut mailbox = shared.mailbox.lock().ok()?;
    loop {
        if mailbox.stopping {
            return None;
        }
        if let Some((rgb, captured)) = mailbox.frame.take() {
            let keyframe = std::mem::take(&mut mailbox.keyframe_requested);
            return Some((rgb, captured, keyframe));
        }
        mailbox = shared.wake.wait(mailbox).ok()?;
    }
}

impl Drop for VideoStream {
    fn drop(&mut self) {
        if let Ok(mut mailbox) = self.shared.mailbox.lock() {
            mailbox.stopping = true;
        }
        self.shared.wake.notify_one();
        if let Some(thread) = self.thread.take() {
            let _ = thread.join();
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::sync::mpsc;

    #[test]
    fn frames_are_encoded_in_order_and_a_keyframe_request_is_honoured() {
        let (tx, rx) = mpsc::channel();
        let settings = EncoderSettings::for_view(64, 48);
        let stream = VideoStream::start(
            "test-encoder".into(),
            settings,
            Box::new(move |f, _| {
                let _ = tx.send(f.keyframe);
            }),
        )
        .expect("stream");
        let frame = vec![100u8; 64 * 48 * 3];
        stream.push(frame.clone(), Instant::now());
        assert_eq!(rx.recv_timeout(std::time::Duration::from_secs(5)), Ok(true), "the first frame is a keyframe");
        stream.push(frame.clone(), Instant::now());
        assert_eq!(rx.recv_timeout(std::time::Duration::from_secs(5)), Ok(false));
        stream.request_keyframe();
        stream.push(frame, Instant::now());
        assert_eq!(rx.recv_timeout(std::time::Duration::from_secs(5)), Ok(true), "the requested keyframe");
        let stats = stream.stats();
        assert_eq!(stats.frames_in.load(Ordering::Relaxed), 3);
    }

    #[test]
    fn a_frame_waiting_behind_a_busy_encoder_is_replaced_not_queued() {
        let (tx, rx) = mpsc::channel::<()>();
        let (gate_tx, gate_rx) = mpsc::channel::<()>();
        let settings = EncoderSettings::for_view(64, 48);
        // The sink blocks until the test lets it go: the encoder is "busy".
        let stream = VideoStream::start(
            "test-encoder".into(),
            settings,
            Box::new(move |_, _| {
                let _ = tx.send(());
                let _ = gate_rx.recv();
            }),
        )
        .expect("stream");
        let frame = vec![50u8; 64 * 48 * 3];
        stream.push(frame.clone(), Instant::now());
        rx.recv_timeout(std::time::Duration::from_secs(5)).expect("first frame");
        for _ in 0..5 {
            stream.push(frame.clone(), Instant::now());
        }
        gate_tx.send(()).expect("release");
        rx.recv_timeout(std::time::Duration::from_secs(5)).expect("the newest frame");
        gate_tx.send(()).expect("release");
        assert!(rx.recv_timeout(std::time::Duration::from_millis(300)).is_err(), "only the newest frame is encoded");
        assert_eq!(stream.stats().frames_dropped.load(Ordering::Relaxed), 4);
        assert_eq!(stream.stats().frames_encoded.load(Ordering::Relaxed), 2);
    }
}
