//! Demonstrations on disk: one MCAP file per episode.
//!
//! Every episode, whoever drove it, is written by an [`EpisodeWriter`] and read back by
//! [`read_episode`] or [`read_metadata`]. The layout (topics, schemas, metadata) is documented in
//! `docs/episodes-and-datasets.md`; [`topics`] names every channel.
//!
//! A writer streams into `NAME.mcap.partial` and renames it to `NAME.mcap` only once the file is
//! complete and synced, so a file named `.mcap` is always whole. A `.partial` file left by a crash
//! is turned into a readable, clearly marked episode by [`recover_partial`].

mod error;
mod messages;
mod metadata;
mod reader;
mod recover;
mod stats;
pub mod topics;
mod writer;

pub use error::{EpisodeError, EpisodeResult};
pub use messages::{ARTICULATED_PARTS, ActionRecord, LowDimRecord, OperatorInputRecord, StageRecord};
pub use metadata::{EpisodeHeader, EpisodeMetadata, EpisodeOutcome, EpisodeStatus, Source};
pub use reader::{EpisodeData, read_episode, read_episode_without_cameras, read_metadata};
pub use recover::{Recovery, recover_partial};
pub use stats::{KeyStats, RunningStats, StatsSet};
pub use writer::{DEFAULT_STATE_STRIDE, EpisodeWriter};

/// Version of the episode layout, stored in every file. A reader refuses a newer one.
pub const FORMAT_VERSION: u32 = 1;

/// The extension of a finished episode.
pub const EPISODE_EXTENSION: &str = "mcap";

/// Appended to an episode's file name while it is being written.
pub const PARTIAL_SUFFIX: &str = ".partial";

/// The `.partial` name under which the episode `path` is written.
pub fn partial_path(path: &std::path::Path) -> std::path::PathBuf {
    let mut name = path.as_os_str().to_owned();
    name.push(PARTIAL_SUFFIX);
    name.into()
}

/// Log time of step `step` (ns since the episode started): the simulated clock at 20 Hz, so that
/// a viewer plays an episode back at its real speed.
pub fn step_time_ns(step: u32) -> u64 {
    u64::from(step) * (1e9 / f64::from(crate::CONTROL_HZ)) as u64
}

/// Whether a writer (in this process or another) is writing the partial file `partial` now. A
/// partial file nobody writes was left by a crash: [`recover_partial`] restores it.
pub fn is_being_written(partial: &std::path::Path) -> bool {
    std::fs::File::open(partial).is_ok_and(|f| matches!(f.try_lock(), Err(std::fs::TryLockError::WouldBlock)))
}
