//! The simulator's error type.

use std::path::PathBuf;

/// Everything that can go wrong in `momart-sim`.
#[derive(Debug, thiserror::Error)]
pub enum SimError {
    /// The action had the wrong number of entries.
    #[error("an action has {expected} entries, got {got}")]
    ActionLength {
        /// The required length (10).
        expected: usize,
        /// The length given.
        got: usize,
    },
    /// An action entry was NaN or infinite.
    #[error("action entry {index} ({name}) is not finite: {value}")]
    ActionNotFinite {
        /// Index of the entry in the 10-D action.
        index: usize,
        /// The entry's name.
        name: &'static str,
        /// The offending value.
        value: f32,
    },
    /// The robot description could not be read or parsed.
    #[error("cannot load the robot description {path}: {reason}")]
    RobotDescription {
        /// The URDF file.
        path: PathBuf,
        /// What went wrong.
        reason: String,
    },
    /// A frame, link or joint the simulator needs is missing from the robot description.
    #[error("the robot description has no {kind} named `{name}`")]
    MissingRobotPart {
        /// "link", "joint" or "frame".
        kind: &'static str,
        /// The name looked for.
        name: String,
    },
    /// A serialised `SimState` could not be decoded or does not belong to this simulator.
    #[error("invalid simulator state: {0}")]
    InvalidState(String),
    /// No task has this name.
    #[error("unknown task `{name}`; the tasks are: {known}")]
    UnknownTask {
        /// The name asked for.
        name: String,
        /// The known task names.
        known: String,
    },
    /// No kitchen layout has this name.
    #[error("unknown layout `{name}`; the layouts are: {known}")]
    UnknownLayout {
        /// The name asked for.
        name: String,
        /// The known layout names.
        known: String,
    },
    /// A demonstrator setting is out of its range.
    #[error("invalid demonstrator setting: {0}")]
    InvalidSetting(String),
}

/// Result with [`SimError`].
pub type SimResult<T> = Result<T, SimError>;
