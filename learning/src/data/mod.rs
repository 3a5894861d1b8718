//! Training data: the episode cache ([`DatasetCache`]), the policies' sequence sampler
//! ([`SequenceSampler`]) and the detector's (step, goal) pairs ([`GoalPairSampler`]).

mod cache;
mod goal_pairs;
mod sequences;
mod step_order;

pub use cache::{
    CACHE_VERSION, CacheHeader, CacheSelection, CachedEpisode, CachedKey, DatasetCache, LABEL_KEYS, build_cache,
};
pub use goal_pairs::{GoalPairSampler, GoalPairs};
pub use sequences::{Batch, SequenceSampler, split_by_episode};
pub use step_order::{StepOrder, key_values};

use std::path::PathBuf;

/// What can go wrong with training data.
#[derive(Debug, thiserror::Error)]
pub enum DataError {
    /// The dataset folder or an episode in it could not be read.
    #[error(transparent)]
    Dataset(#[from] momart_sim::dataset::DatasetError),
    /// An episode could not be read.
    #[error(transparent)]
    Episode(#[from] momart_sim::episode::EpisodeError),
    /// A file could not be read or written.
    #[error("{action} {path}: {source}")]
    Io {
        /// What was being done.
        action: &'static str,
        /// The file.
        path: PathBuf,
        /// The OS error.
        source: std::io::Error,
    },
    /// The cache file is not one, is damaged, or was cut short.
    #[error("{path}: {reason}")]
    BadCache {
        /// The file.
        path: PathBuf,
        /// In words.
        reason: String,
    },
    /// The request does not fit the data (an unknown key, episodes that differ, no episodes).
    #[error("{0}")]
    Usage(String),
}

/// A result of this module.
pub type DataResult<T> = Result<T, DataError>;
