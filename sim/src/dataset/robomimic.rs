//! `momart-sim export --format robomimic`: a dataset folder as one robomimic HDF5 file, so that
//! robomimic's own BC-RNN trains on it unchanged.
//!
//! The file is built one demonstration at a time (a new file, then one committed edit per demo),
//! so memory holds one episode, not the dataset; it is written under a temporary name and renamed
//! when complete.

use std::path::{Path, PathBuf};

use hdf5_pure::{AttrValue, File, FileBuilder};

use super::observation_keys::{KeyValues, action_labels, observation_arrays};
use super::{DatasetError, DatasetResult, build_index};
use crate::episode::{EpisodeData, read_episode};

/// Depth is exported as `depth / DEPTH_RANGE_M`, clipped to [0, 1] (robomimic's MoMaRT keys hold
/// depth in [0, 1]); the kitchen is 6 x 5 m, so nothing of interest is farther.
pub const DEPTH_RANGE_M: f32 = 5.0;

/// Images are stored one frame per chunk, deflated (every HDF5 reader has zlib; the rendered
/// kitchen's flat colours compress well).
const DEFLATE_LEVEL: u32 = 1;

/// robomimic's environment type of the MoMaRT (iGibson) datasets, `EnvType.IG_MOMART_TYPE`.
pub const ROBOMIMIC_ENV_TYPE: i64 = 3;

/// What to export.
#[derive(Clone, Debug)]
pub struct RobomimicOptions {
    /// Leave out episodes that did not solve the task (the paper trains on successes only).
    pub successful_only: bool,
    /// Every `valid_every`-th demo goes to the `valid` mask (the last one where there are fewer),
    /// the rest to `train`.
    pub valid_every: usize,
}

impl Default for RobomimicOptions {
    fn default() -> Self {
        Self { successful_only: true, valid_every: 10 }
    }
}

/// What an export wrote.
#[derive(Clone, Debug, PartialEq)]
pub struct RobomimicExport {
    /// The HDF5 file.
    pub path: PathBuf,
    /// Demos written.
    pub demos: usize,
    /// Samples (steps) over all demos.
    pub samples: u64,
    /// Demo names in the `train` and `valid` masks.
    pub train: Vec<String>,
    /// See `train`.
    pub valid: Vec<String>,
    /// Files of the folder left out, with why (unreadable, partial, being written).
    pub skipped: Vec<(String, String)>,
}

/// Exports every (successful) episode of the dataset folder `dir` to `out`.
pub fn export_robomimic(dir: &Path, out: &Path, options: &RobomimicOptions) -> DatasetResult<RobomimicExport> {
    let index = build_index(dir)?;
    let episodes: Vec<_> =
        index.episodes.iter().filter(|e| e.success || !options.successful_only).map(|e| dir.join(&e.file)).collect();
    if episodes.is_empty() {
        return Err(DatasetError::Invalid {
            path: dir.to_owned(),
            reason: format!(
                "no {}episodes to export ({} in the folder)",
                if options.successful_only { "successful " } else { "" },
                index.summary.episodes
            ),
        });
    }
    let mut skipped = index.summary.unreadable_files.clone();
    skipped
        .extend(index.summary.partial_files.iter().map(|f| (f.clone(), "a crashed writer's partial file".to_owned())));
    skipped.extend(index.summary.writing_files.iter().map(|f| (f.clone(), "being written now".to_owned())));
    let tmp = PathBuf::from(format!("{}.partial", out.display()));
    // A failed export leaves nothing behind: no half-written file to be mistaken for a dataset.
    let (samples, train, valid) = write_export(&tmp, &episodes, options).inspect_err(|_| {
        let _ = std::fs::remove_file(&tmp);
    })?;
    std::fs::rename(&tmp, out).map_err(|e| DatasetError::io(out, "cannot rename the export to", e))?;
    Ok(RobomimicExport { path: out.to_owned(), demos: episodes.len(), samples, train, valid, skipped })
}

/// Writes the export of `episodes` to `tmp`: the samples, and the train and valid demo names.
fn write_export(
    tmp: &Path,
    episodes: &[PathBuf],
    options: &RobomimicOptions,
) -> DatasetResult<(u64, Vec<String>, Vec<String>)> {
    let h5 = |e: hdf5_pure::Error| DatasetError::Invalid { path: tmp.to_owned(), reason: format!("HDF5: {e}") };
    let mut builder = FileBuilder::new();
    let data = builder.create_group("data");
    builder.add_group(data.finish());
    let mask = builder.create_group("mask");
    builder.add_group(mask.finish());
    builder.write(tmp).map_err(h5)?;

    let file = File::open_rw(tmp).map_err(h5)?;
    let (mut train, mut valid) = (Vec::new(), Vec::new());
    let mut samples = 0u64;
    let mut env_args = None;
    for (i, path) in episodes.iter().enumerate() {
        let episode = read_episode(path)?;
        if episode.head.is_empty() || episode.scans.is_empty() {
            return Err(DatasetError::Invalid {
                path: path.clone(),
                reason: "it was recorded without cameras or laser; robomimic's MoMaRT keys need them".into(),
            });
        }
        let name = format!("demo_{i}");
        write_demo(&file, &name, &episode).map_err(h5)?;
        file.commit().map_err(h5)?;
        samples += episode.actions.len() as u64;
        // Every `valid_every`-th demo validates; with fewer, the last one does (when there are two).
        let last_of_few = i + 1 == episodes.len() && valid.is_empty() && episodes.len() >= 2;
        if (i + 1) % options.valid_every.max(1) == 0 || last_of_few {
            valid.push(name)
        } else {
            train.push(name)
        }
        let header = &episode.metadata.header;
        env_args.get_or_insert_with(|| {
            serde_json::json!({
                "env_name": header.task,
                "type": ROBOMIMIC_ENV_TYPE,
                "env_kwargs": { "layout": header.layout, "env_config": header.env_config },
            })
        });
    }
    let data = file.group("data").map_err(h5)?;
    data.set_attr("total", AttrValue::I64(samples as i64)).map_err(h5)?;
    let env_args = env_args.map(|a| a.to_string()).unwrap_or_default();
    data.set_attr("env_args", AttrValue::String(env_args)).map_err(h5)?;
    let mask = file.group("mask").map_err(h5)?;
    for (key, names) in [("train", &train), ("valid", &valid)] {
        let names: Vec<&str> = names.iter().map(String::as_str).collect();
        // Sized to the longest name, so the only failure left (a zero width) cannot happen.
        let width = names.iter().map(|n| n.len() as u32).max().unwrap_or(0).max(8);
        mask.create_dataset(key, |b| {
            let _ = b.with_ascii_strings_sized(&names, width);
        })
        .map_err(h5)?;
    }
    file.commit().map_err(h5)?;
    file.close().map_err(h5)?;
    Ok((samples, train, valid))
}

/// One demo: `obs` at steps 0..N-1, `next_obs` at 1..N, the N actions, sparse rewards and dones.
fn write_demo(file: &File, name: &str, episode: &EpisodeData) -> Result<(), hdf5_pure::Error> {
    let n = episode.actions.len();
    let success = episode.metadata.outcome.success;
    let demo = file.group("data")?.create_group_with(name, |g| {
        g.set_attr("num_samples", AttrValue::I64(n as i64));
    })?;
    let actions = action_labels(episode, 0..n);
    demo.create_dataset("actions", |b| {
        b.with_f32_data(&actions).with_shape(&[n as u64, 10]);
    })?;
    // A demonstrator's shown mistakes: robomimic reads no such weight and would imitate them,
    // so they are written for a loader that does.
    if episode.actions.iter().any(|a| !a.is_taught()) {
        let taught: Vec<i64> = episode.actions.iter().map(|a| i64::from(a.is_taught())).collect();
        demo.create_dataset("taught", |b| {
            b.with_i64_data(&taught);
        })?;
    }
    let mut rewards = vec![0.0f32; n];
    let mut dones = vec![0i64; n];
    if let Some(last) = n.checked_sub(1) {
        rewards[last] = if success { 1.0 } else { 0.0 };
        dones[last] = 1;
    }
    demo.create_dataset("rewards", |b| {
        b.with_f32_data(&rewards);
    })?;
    demo.create_dataset("dones", |b| {
        b.with_i64_data(&dones);
    })?;
    // robomimic's `states` restore its simulator; ours are in the episode file. Here: the
    // privileged low-dimensional state (base x, y, yaw, then the bowl's pose).
    let states: Vec<f32> = episode.lowdim[..n].iter().flat_map(|o| o.base_pose.into_iter().chain(o.object)).collect();
    demo.create_dataset("states", |b| {
        b.with_f32_data(&states).with_shape(&[n as u64, 10]);
    })?;
    for (group, range) in [("obs", 0..n), ("next_obs", 1..n + 1)] {
        let obs = demo.create_group(group)?;
        write_observations(&obs, episode, range)?;
    }
    Ok(())
}

fn write_observations(
    group: &hdf5_pure::Group,
    e: &EpisodeData,
    steps: std::ops::Range<usize>,
) -> Result<(), hdf5_pure::Error> {
    let n = steps.len() as u64;
    for key in observation_arrays(e, steps) {
        let mut shape = vec![n];
        shape.extend(key.shape.iter().map(|&d| d as u64));
        // Images one frame per chunk, deflated; the rest as is.
        let image = key.shape.len() == 3;
        let mut chunks = shape.clone();
        chunks[0] = 1;
        group.create_dataset(key.name, |b| {
            let b = match &key.values {
                KeyValues::U8(v) => b.with_u8_data(v),
                KeyValues::F32(v) => b.with_f32_data(v),
            };
            let b = b.with_shape(&shape);
            if image {
                b.with_chunks(&chunks).with_deflate(DEFLATE_LEVEL);
            }
        })?;
    }
    Ok(())
}
