//! What the policy and the detector trainers share about a run's folder: refusing to start over a
//! run, the metrics log (rewritten on resume to hold exactly the epochs of the weights on disk),
//! the best checkpoint of discarded epochs, the epoch seeds and the progress bar.

use std::io::Write as _;
use std::path::{Path, PathBuf};

use serde::Serialize;
use serde::de::DeserializeOwned;

use super::checkpoint::{best_dir, saved_epochs};

/// The saved epochs of `out`; without `resume`, refuses an `out` that holds any.
pub fn start_run(out: &Path, resume: bool) -> anyhow::Result<Vec<usize>> {
    anyhow::ensure!(!out.as_os_str().is_empty(), "the config names no `out` folder");
    let saved = saved_epochs(out)?;
    if !resume && let Some(last) = saved.last() {
        anyhow::bail!(
            "{} already holds a run (epochs up to {last}): pass --resume, or choose another out",
            out.display()
        );
    }
    std::fs::create_dir_all(out)?;
    Ok(saved)
}

/// A metrics record: one line of `metrics.jsonl`.
pub trait EpochRecord: Serialize + DeserializeOwned {
    /// Its 1-based epoch.
    fn epoch(&self) -> usize;
}

/// `metrics.jsonl` of a run, one JSON line per epoch.
pub struct MetricsLog {
    file: std::fs::File,
}

impl MetricsLog {
    /// The log's path under `out`.
    pub fn path(out: &Path) -> PathBuf {
        out.join("metrics.jsonl")
    }

    /// The records of epochs up to `last` of an existing log; a line torn by a crash is skipped
    /// (its epoch is trained again), and `on_note` told.
    pub fn read<M: EpochRecord>(out: &Path, last: usize, on_note: &mut dyn FnMut(&str)) -> anyhow::Result<Vec<M>> {
        let path = Self::path(out);
        let mut records = Vec::new();
        if !path.exists() {
            return Ok(records);
        }
        for line in std::fs::read_to_string(&path)?.lines().filter(|l| !l.trim().is_empty()) {
            match serde_json::from_str::<M>(line) {
                Ok(m) if m.epoch() <= last => records.push(m),
                Ok(_) => {}
                Err(e) => on_note(&format!("{}: skipping a damaged line: {e}", path.display())),
            }
        }
        Ok(records)
    }

    /// A new log holding `records`.
    pub fn create<M: EpochRecord>(out: &Path, records: &[M]) -> anyhow::Result<Self> {
        let mut log = Self { file: std::fs::File::create(Self::path(out))? };
        for m in records {
            log.append(m)?;
        }
        Ok(log)
    }

    /// Appends one record, flushed.
    pub fn append<M: EpochRecord>(&mut self, record: &M) -> anyhow::Result<()> {
        writeln!(self.file, "{}", serde_json::to_string(record)?)?;
        self.file.flush()?;
        Ok(())
    }
}

/// Removes the best checkpoint when it is of an epoch after `last`: it belongs to the epochs a
/// resume from `last` discards. `epoch_of` reads a checkpoint folder's epoch.
pub fn drop_later_best(out: &Path, last: usize, epoch_of: impl Fn(&Path) -> Option<usize>) -> anyhow::Result<()> {
    let best = best_dir(out);
    if epoch_of(&best).is_some_and(|e| e > last) {
        std::fs::remove_dir_all(&best)?;
    }
    Ok(())
}

/// The seed of `stream` in `epoch` of a run seeded `seed`.
pub fn epoch_seed(seed: u64, epoch: usize, stream: u64) -> u64 {
    seed.wrapping_mul(0x9E37_79B9_7F4A_7C15) ^ (epoch as u64).wrapping_mul(0xD1B5_4A32_D192_ED03) ^ stream
}

/// An epoch's progress bar (hidden unless `show`).
pub fn epoch_bar(show: bool, steps: usize, epoch: usize, epochs: usize) -> anyhow::Result<indicatif::ProgressBar> {
    let bar = if show { indicatif::ProgressBar::new(steps as u64) } else { indicatif::ProgressBar::hidden() };
    bar.set_style(
        indicatif::ProgressStyle::with_template("epoch {prefix} {bar:30} {pos}/{len} {msg} [{elapsed} < {eta}]")
            .map_err(|e| anyhow::anyhow!("{e}"))?,
    );
    bar.set_prefix(format!("{epoch}/{epochs}"));
    Ok(bar)
}
