//! What the policy and the detector trainers share about a run's folder: refusing to start over a
//! run, the metrics log (rewritten on resume to hold exactly the epochs of the weights on disk),
//! the best checkpoint of discarded epochs, the epoch seeds and the progress bar.

use std::io::Write as _;
use std::path::{Path, PathBuf};

use serde::Serialize;
use serde::de::DeserializeOwned;

use super::adam::Adam;
use super::checkpoint::{best_dir, epoch_dir, saved_epochs};
use crate::model::Parameters;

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

/// Where a run's epochs begin: after the last saved one when resuming, else at 1.
pub struct RunStart<M> {
    /// The first epoch to train.
    pub first_epoch: usize,
    /// The metrics of the epochs before it.
    pub metrics: Vec<M>,
    /// The metrics log, holding exactly those epochs.
    pub log: MetricsLog,
}

/// What both trainers do before their first epoch. Resuming (`resume` and `saved` epochs):
/// `same_run(dir)` checks that the last checkpoint folder was this run's, then its weights and
/// Adam's moments are loaded, a best checkpoint of discarded epochs is dropped (`epoch_of` reads
/// a folder's epoch) and the metrics of the kept epochs are read. Starting afresh with `init`:
/// that checkpoint's weights are loaded. Then the log and `config.toml` are (re)written.
#[allow(clippy::too_many_arguments)]
pub fn begin_epochs<M: EpochRecord>(
    out: &Path,
    saved: &[usize],
    resume: bool,
    init: Option<&Path>,
    params: &Parameters,
    adam: &mut Adam,
    config_toml: &str,
    same_run: impl FnOnce(&Path) -> anyhow::Result<()>,
    epoch_of: impl Fn(&Path) -> Option<usize>,
    on_note: &mut dyn FnMut(&str),
) -> anyhow::Result<RunStart<M>> {
    let (mut first_epoch, mut metrics) = (1, Vec::new());
    if resume && let Some(&last) = saved.last() {
        let dir = epoch_dir(out, last);
        same_run(&dir)?;
        drop_later_best(out, last, epoch_of)?;
        params.load(&dir.join("model.safetensors"))?;
        adam.load(&dir.join("optimizer.safetensors"))?;
        first_epoch = last + 1;
        metrics = MetricsLog::read(out, last, on_note)?;
        on_note(&format!("resuming after epoch {last} from {}", dir.display()));
    } else if let Some(dir) = init {
        params.load(&dir.join("model.safetensors"))?;
        on_note(&format!("fine-tuning {}", dir.display()));
    }
    let log = MetricsLog::create(out, &metrics)?;
    std::fs::write(out.join("config.toml"), config_toml)?;
    Ok(RunStart { first_epoch, metrics, log })
}

/// Removes the best checkpoint when it is of an epoch after `last`: it belongs to the epochs a
/// resume from `last` discards. `epoch_of` reads a checkpoint folder's epoch.
fn drop_later_best(out: &Path, last: usize, epoch_of: impl Fn(&Path) -> Option<usize>) -> anyhow::Result<()> {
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
