//! A dataset folder's `index.json`: one entry per episode and the statistics for normalisation.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use super::{DatasetError, DatasetResult};
use crate::Layout;
use crate::episode::{self, EpisodeStatus, KeyStats, Source, StatsSet};
use crate::expert::ActionNoise;

/// The index's file name inside a dataset folder.
pub const INDEX_FILE: &str = "index.json";

/// One episode of the dataset.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct IndexEntry {
    /// File name inside the folder.
    pub file: String,
    /// Task name.
    pub task: String,
    /// Kitchen layout.
    pub layout: Layout,
    /// Reset seed.
    pub seed: u64,
    /// Who drove.
    pub source: Source,
    /// The execution noise a scripted demonstrator ran with, if any.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub action_noise: Option<ActionNoise>,
    /// The chance of a grasp missed on purpose its demonstrator ran with (0: none).
    #[serde(default, skip_serializing_if = "is_zero")]
    pub missed_grasps: f64,
    /// Finished or recovered.
    pub status: EpisodeStatus,
    /// Whether the task was solved.
    pub success: bool,
    /// Actions recorded.
    pub steps: u32,
    /// Stages reached.
    pub stages: Vec<String>,
    /// File size.
    pub bytes: u64,
}

/// Totals over the dataset.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct DatasetSummary {
    /// Readable episodes.
    pub episodes: usize,
    /// Successful episodes.
    pub successes: usize,
    /// `successes / episodes`.
    pub success_rate: f64,
    /// Actions over all episodes.
    pub total_steps: u64,
    /// Bytes over all episodes.
    pub total_bytes: u64,
    /// `.partial` files of crashed writers, not yet recovered, not counted above.
    pub partial_files: Vec<String>,
    /// `.partial` files being written now (a live session or collection), not counted above.
    pub writing_files: Vec<String>,
    /// Files that could not be read, with the reason, not counted above.
    pub unreadable_files: Vec<(String, String)>,
}

/// The whole index.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct DatasetIndex {
    /// Episode format version of this build.
    pub format_version: u32,
    /// Totals.
    pub summary: DatasetSummary,
    /// Per-key statistics over every step of every episode (`actions`, `proprio`,
    /// `proprio_nav`, `gt_nav`, `object`, `articulations`, `scan`), for normalisation.
    pub stats: BTreeMap<String, KeyStats>,
    /// Successful episodes only, as trainers that keep only successes see them.
    pub success_stats: BTreeMap<String, KeyStats>,
    /// The episodes, by file name.
    pub episodes: Vec<IndexEntry>,
}

/// Reads the metadata of every episode in `dir` and sums them up. Damaged files are listed in the
/// summary, not fatal: one bad file must not hide a dataset.
pub fn build_index(dir: &Path) -> DatasetResult<DatasetIndex> {
    let mut files: Vec<PathBuf> = std::fs::read_dir(dir)
        .map_err(|e| DatasetError::io(dir, "cannot list", e))?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .collect();
    files.sort();
    let name = |p: &Path| p.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default();
    let mut entries = Vec::new();
    let mut partial_files = Vec::new();
    let mut writing_files = Vec::new();
    let mut unreadable_files = Vec::new();
    let (mut all, mut successful) = (StatsSet::default(), StatsSet::default());
    for path in files {
        let file = name(&path);
        if file.ends_with(episode::PARTIAL_SUFFIX) {
            if episode::is_being_written(&path) {
                writing_files.push(file)
            } else {
                partial_files.push(file)
            }
            continue;
        }
        if path.extension().is_none_or(|e| e != episode::EPISODE_EXTENSION) {
            continue;
        }
        let metadata = match episode::read_metadata(&path) {
            Ok(m) => m,
            Err(e) => {
                unreadable_files.push((file, e.to_string()));
                continue;
            }
        };
        let bytes = std::fs::metadata(&path).map_or(0, |m| m.len());
        let (h, o) = (&metadata.header, &metadata.outcome);
        all.merge(&o.stats);
        if o.success {
            successful.merge(&o.stats);
        }
        entries.push(IndexEntry {
            file,
            task: h.task.clone(),
            layout: h.layout,
            seed: h.seed,
            source: h.source.clone(),
            action_noise: h.action_noise,
            missed_grasps: h.missed_grasps,
            status: o.status,
            success: o.success,
            steps: o.steps,
            stages: o.stages.clone(),
            bytes,
        });
    }
    let successes = entries.iter().filter(|e| e.success).count();
    let summary = DatasetSummary {
        episodes: entries.len(),
        successes,
        success_rate: if entries.is_empty() { 0.0 } else { successes as f64 / entries.len() as f64 },
        total_steps: entries.iter().map(|e| u64::from(e.steps)).sum(),
        total_bytes: entries.iter().map(|e| e.bytes).sum(),
        partial_files,
        writing_files,
        unreadable_files,
    };
    Ok(DatasetIndex {
        format_version: episode::FORMAT_VERSION,
        summary,
        stats: all.finish(),
        success_stats: successful.finish(),
        episodes: entries,
    })
}

/// Writes `dir/index.json` atomically (a temporary file renamed over it).
pub fn write_index(dir: &Path, index: &DatasetIndex) -> DatasetResult<PathBuf> {
    let path = dir.join(INDEX_FILE);
    let tmp = dir.join(format!("{INDEX_FILE}.tmp"));
    let json = serde_json::to_vec_pretty(index)
        .map_err(|e| DatasetError::Invalid { path: path.clone(), reason: e.to_string() })?;
    std::fs::write(&tmp, json).map_err(|e| DatasetError::io(&tmp, "cannot write", e))?;
    std::fs::rename(&tmp, &path).map_err(|e| DatasetError::io(&path, "cannot replace", e))?;
    Ok(path)
}

/// Reads `dir/index.json`.
pub fn read_index(dir: &Path) -> DatasetResult<DatasetIndex> {
    let path = dir.join(INDEX_FILE);
    let bytes = std::fs::read(&path).map_err(|e| DatasetError::io(&path, "cannot read", e))?;
    serde_json::from_slice(&bytes).map_err(|e| DatasetError::Invalid { path, reason: e.to_string() })
}

fn is_zero(x: &f64) -> bool {
    *x == 0.0
}
