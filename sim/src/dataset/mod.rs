//! Datasets: folders of episode files, with an index; collecting them with the scripted experts,
//! replaying and verifying them, and exporting them for other trainers.

mod collect;
mod index;
mod observation_keys;
mod replay;
mod robomimic;

pub use collect::{CollectPlan, Collected, CollectedEpisode, collect, episode_file_name};
pub use index::{DatasetIndex, DatasetSummary, INDEX_FILE, IndexEntry, build_index, read_index, write_index};
pub use observation_keys::{
    CAMERA_KEYS, KeyArray, KeyType, KeyValues, action_array, live_observation_arrays, observation_arrays, taught_array,
};
pub use replay::{Mismatch, ReplayReport, render_replay, verify_replay};
pub use robomimic::{DEPTH_RANGE_M, ROBOMIMIC_ENV_TYPE, RobomimicExport, RobomimicOptions, export_robomimic};

use std::path::PathBuf;

use crate::SimError;
use crate::episode::EpisodeError;

/// What can go wrong with a dataset.
#[derive(Debug, thiserror::Error)]
pub enum DatasetError {
    /// An episode file could not be read or written.
    #[error(transparent)]
    Episode(#[from] EpisodeError),
    /// The simulator refused.
    #[error(transparent)]
    Sim(#[from] SimError),
    /// A dataset file or folder could not be read or written.
    #[error("{action} {path}: {source}")]
    Io {
        /// What was being done.
        action: &'static str,
        /// The file or folder.
        path: PathBuf,
        /// The OS error.
        source: std::io::Error,
    },
    /// A dataset file is damaged.
    #[error("{path}: {reason}")]
    Invalid {
        /// The file.
        path: PathBuf,
        /// What is wrong.
        reason: String,
    },
}

/// Result with [`DatasetError`].
pub type DatasetResult<T> = Result<T, DatasetError>;

impl DatasetError {
    pub(crate) fn io(path: &std::path::Path, action: &'static str, source: std::io::Error) -> Self {
        Self::Io { action, path: path.to_owned(), source }
    }
}
