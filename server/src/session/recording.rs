//! The episode a session is recording, with the operator's raw input of each step.

use std::path::PathBuf;

use momart_sim::episode::{EpisodeError, EpisodeWriter, Source};
use momart_sim::{Action, Env, Observation, StepOutcome};

use super::{SessionConfig, SessionError};

/// Discarded episodes are moved here, inside the episodes folder: kept, out of the dataset.
pub const DISCARDED_DIR: &str = "discarded";

pub(super) struct Recording {
    writer: EpisodeWriter,
    discarded_path: PathBuf,
    /// What the operator sent since the last step, exactly as received.
    controls: Vec<serde_json::Value>,
    events: Vec<serde_json::Value>,
}

impl Recording {
    pub(super) fn start(
        config: &SessionConfig,
        env: &Env,
        source: Source,
        observation: &Observation,
    ) -> Result<Self, EpisodeError> {
        let ms = std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).map_or(0, |d| d.as_millis());
        let operator: String = config
            .operator
            .chars()
            .map(|c| if c.is_ascii_alphanumeric() || c == '-' || c == '_' { c } else { '_' })
            .collect();
        let name = format!("{}-{}-{operator}-{ms}-{:06}.mcap", config.task, config.layout, env.seed());
        let path = config.episodes_dir.join(&name);
        let discarded_path = config.episodes_dir.join(DISCARDED_DIR).join(&name);
        let writer = EpisodeWriter::create(&path, env, source, observation)?;
        Ok(Self { writer, discarded_path, controls: Vec::new(), events: Vec::new() })
    }

    pub(super) fn note_control(&mut self, bytes: &[u8]) {
        // Only messages the decoder accepted get here, so they are JSON.
        if let Ok(v) = serde_json::from_slice(bytes) {
            self.controls.push(v);
        }
    }

    pub(super) fn note_event(&mut self, bytes: &[u8]) {
        if let Ok(v) = serde_json::from_slice(bytes) {
            self.events.push(v);
        }
    }

    pub(super) fn record(&mut self, env: &Env, action: &Action, outcome: &StepOutcome) -> Result<(), EpisodeError> {
        let input = (!self.controls.is_empty() || !self.events.is_empty()).then(|| {
            serde_json::json!({
                "control": std::mem::take(&mut self.controls),
                "events": std::mem::take(&mut self.events),
            })
        });
        self.writer.record(env, action, input.as_ref(), outcome)
    }

    pub(super) fn finish(self, env: &Env, success: bool, discard: bool) -> Result<PathBuf, SessionError> {
        let path = self.writer.finish(env, success)?;
        if !discard {
            return Ok(path);
        }
        std::fs::rename(&path, &self.discarded_path).map_err(|source| SessionError::Io {
            action: "cannot move the discarded episode to",
            path: self.discarded_path.clone(),
            source,
        })?;
        Ok(self.discarded_path)
    }
}
