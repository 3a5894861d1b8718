//! What can go wrong with an episode file. Every error names the file.

use std::path::PathBuf;

/// An error reading, writing or recovering an episode file.
#[derive(Debug, thiserror::Error)]
pub enum EpisodeError {
    /// The operating system refused (a full disk, an unwritable folder, a missing file).
    #[error("{action} {path}: {source}")]
    Io {
        /// What was being done ("cannot create", "cannot write", ...).
        action: &'static str,
        /// The file.
        path: PathBuf,
        /// The OS error.
        source: std::io::Error,
    },
    /// A finished episode of this name exists; it is never overwritten.
    #[error("{path} already exists; a finished episode is never overwritten")]
    Exists {
        /// The file.
        path: PathBuf,
    },
    /// The file is not an MCAP file, or an MCAP file that is not a momart episode.
    #[error("{path} is not a momart episode: {reason}")]
    Foreign {
        /// The file.
        path: PathBuf,
        /// What was found instead.
        reason: String,
    },
    /// The file ends early: it was cut off after it was finished, or is a crashed writer's.
    #[error("{path} is truncated ({reason}); if a writer crashed, `momart-sim recover` restores what it wrote")]
    Truncated {
        /// The file.
        path: PathBuf,
        /// What is missing.
        reason: String,
    },
    /// The file is a `.partial` one: its writer never finished it.
    #[error("{path} is a partial episode (its writer did not finish it); run `momart-sim recover` on it")]
    Partial {
        /// The file.
        path: PathBuf,
    },
    /// The file was written by a newer momart.
    #[error("{path} has episode format version {found}; this momart reads up to version {supported}")]
    NewerFormat {
        /// The file.
        path: PathBuf,
        /// The file's format version.
        found: u32,
        /// The newest version this build reads.
        supported: u32,
    },
    /// The file is a momart episode but a record in it is damaged or inconsistent.
    #[error("{path} is corrupt: {reason}")]
    Corrupt {
        /// The file.
        path: PathBuf,
        /// What is wrong.
        reason: String,
    },
    /// The writer was used wrongly (for example a step recorded out of order).
    #[error("episode {path}: {reason}")]
    Usage {
        /// The file.
        path: PathBuf,
        /// What was wrong.
        reason: String,
    },
    /// The simulator refused something (for example a state of another task).
    #[error("episode {path}: {source}")]
    Sim {
        /// The file.
        path: PathBuf,
        /// The simulator's error.
        source: crate::SimError,
    },
}

/// Result with [`EpisodeError`].
pub type EpisodeResult<T> = Result<T, EpisodeError>;

impl EpisodeError {
    /// An MCAP error on `path`, as the kind of error it is.
    pub(crate) fn mcap(path: &std::path::Path, action: &'static str, error: mcap::McapError) -> Self {
        match error {
            mcap::McapError::Io(source) => Self::Io { action, path: path.to_owned(), source },
            other => Self::Corrupt { path: path.to_owned(), reason: other.to_string() },
        }
    }

    pub(crate) fn io(path: &std::path::Path, action: &'static str, source: std::io::Error) -> Self {
        Self::Io { action, path: path.to_owned(), source }
    }

    pub(crate) fn corrupt(path: &std::path::Path, reason: impl Into<String>) -> Self {
        Self::Corrupt { path: path.to_owned(), reason: reason.into() }
    }
}
