//! `momart-sim collect`: records scripted-expert episodes into a dataset folder, on every core,
//! resumably.

use std::ops::Range;
use std::path::{Path, PathBuf};
use std::sync::Mutex;
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};

use super::{DatasetError, DatasetResult};
use crate::episode::{self, EpisodeHeader, EpisodeWriter, Source};
use crate::expert::{ActionNoise, Expert, ExpertMode, run_expert_observed};
use crate::{Env, EnvConfig, Layout, ObservationSpec};

/// What to collect.
#[derive(Clone, Debug)]
pub struct CollectPlan {
    /// Task name.
    pub task: String,
    /// Kitchen layout.
    pub layout: Layout,
    /// Which demonstrator.
    pub mode: ExpertMode,
    /// Execution noise on its commands (none: as it plans them).
    pub action_noise: Option<ActionNoise>,
    /// The chance that the expert misses its grasp of the bowl on purpose first, to show the
    /// retry (0: never; see [`Expert::with_missed_grasps`]).
    pub missed_grasps: f64,
    /// What is recorded besides the low-dimensional state: without cameras an episode is a few
    /// percent of the size, and `replay --render` draws the images again from its states.
    pub observe: ObservationSpec,
    /// One episode per seed.
    pub seeds: Range<u64>,
    /// The dataset folder (created if missing).
    pub out: PathBuf,
    /// Worker threads.
    pub jobs: usize,
}

/// What happened to one seed.
#[derive(Clone, Debug, PartialEq)]
pub enum Collected {
    /// Recorded now.
    Recorded {
        /// Whether the demonstrator solved the task.
        success: bool,
        /// Steps recorded.
        steps: u32,
        /// File size in bytes.
        bytes: u64,
    },
    /// A finished episode of this seed was already there.
    Skipped,
}

/// One seed's episode.
#[derive(Clone, Debug, PartialEq)]
pub struct CollectedEpisode {
    /// The seed.
    pub seed: u64,
    /// The episode file.
    pub path: PathBuf,
    /// Recorded or skipped.
    pub collected: Collected,
}

/// The file name of a collected episode: task, layout, demonstrator, its noise and shown missed
/// grasps if any, and seed. These are in the name so that a resumed collection never takes an
/// episode recorded with other settings for its own.
pub fn episode_file_name(
    task: &str,
    layout: Layout,
    mode: ExpertMode,
    noise: Option<ActionNoise>,
    missed_grasps: f64,
    seed: u64,
) -> String {
    let mode = match mode {
        ExpertMode::Expert => "expert",
        ExpertMode::Suboptimal => "suboptimal",
    };
    let noise = noise.map_or(String::new(), |n| {
        let base = n.base.map_or(String::new(), |b| format!("-base{}x{}", b.sigma, b.correlation));
        format!("-noise{}x{}{base}", n.arm.sigma, n.arm.correlation)
    });
    let missed = if missed_grasps > 0.0 { format!("-missed{missed_grasps}") } else { String::new() };
    format!("{task}-{layout}-{mode}{noise}{missed}-{seed:06}.{}", episode::EPISODE_EXTENSION)
}

/// Records one episode per seed of `plan` into `plan.out`, `plan.jobs` at a time, calling
/// `on_episode` as each one ends. Seeds whose finished episode exists are skipped, so running it
/// again completes what an interrupted run left; a `.partial` file such a run left behind is
/// recorded afresh (the experts are deterministic, so nothing is lost). A finished file that does
/// not read back is an error: it is never overwritten.
pub fn collect(
    plan: &CollectPlan,
    on_episode: &(dyn Fn(&CollectedEpisode) + Sync),
) -> DatasetResult<Vec<CollectedEpisode>> {
    crate::task_by_name(&plan.task)?;
    crate::expert::check_missed_grasps(plan.missed_grasps)?;
    std::fs::create_dir_all(&plan.out).map_err(|e| DatasetError::io(&plan.out, "cannot create", e))?;
    let seeds: Vec<u64> = plan.seeds.clone().collect();
    let next = AtomicUsize::new(0);
    let stop = AtomicBool::new(false);
    let done = Mutex::new(Vec::new());
    let first_error = Mutex::new(None);
    std::thread::scope(|scope| {
        for _ in 0..plan.jobs.clamp(1, seeds.len().max(1)) {
            scope.spawn(|| {
                while !stop.load(Ordering::Relaxed) {
                    let i = next.fetch_add(1, Ordering::Relaxed);
                    let Some(&seed) = seeds.get(i) else { break };
                    match collect_one(plan, seed) {
                        Ok(episode) => {
                            on_episode(&episode);
                            done.lock().unwrap_or_else(|e| e.into_inner()).push(episode);
                        }
                        Err(e) => {
                            stop.store(true, Ordering::Relaxed);
                            first_error.lock().unwrap_or_else(|e| e.into_inner()).get_or_insert(e);
                        }
                    }
                }
            });
        }
    });
    if let Some(e) = first_error.into_inner().unwrap_or_else(|e| e.into_inner()) {
        return Err(e);
    }
    let mut done = done.into_inner().unwrap_or_else(|e| e.into_inner());
    done.sort_by_key(|e| e.seed);
    Ok(done)
}

fn collect_one(plan: &CollectPlan, seed: u64) -> DatasetResult<CollectedEpisode> {
    let path = plan.out.join(episode_file_name(
        &plan.task,
        plan.layout,
        plan.mode,
        plan.action_noise,
        plan.missed_grasps,
        seed,
    ));
    if path.exists() {
        episode::read_metadata(&path)?;
        return Ok(CollectedEpisode { seed, path, collected: Collected::Skipped });
    }
    let partial = episode::partial_path(&path);
    if episode::is_being_written(&partial) {
        return Err(DatasetError::Invalid {
            path: partial,
            reason: "another process is recording this episode now; let it finish".into(),
        });
    }
    if partial.exists() {
        tracing::info!(path = %partial.display(), "recording again the episode an interrupted run left partial");
        std::fs::remove_file(&partial).map_err(|e| DatasetError::io(&partial, "cannot remove", e))?;
    }
    let (success, steps, path) = record_expert(&path, plan, seed)?;
    let bytes = std::fs::metadata(&path).map_err(|e| DatasetError::io(&path, "cannot stat", e))?.len();
    Ok(CollectedEpisode { seed, path, collected: Collected::Recorded { success, steps, bytes } })
}

/// Runs the plan's scripted demonstrator with `seed` and records it to `path`.
fn record_expert(path: &Path, plan: &CollectPlan, seed: u64) -> DatasetResult<(bool, u32, PathBuf)> {
    let mut config = EnvConfig::new(&plan.task);
    config.layout = plan.layout;
    config.observe = plan.observe;
    let mut env = Env::new(config, seed)?;
    let observation = env.observe();
    let source = match plan.mode {
        ExpertMode::Expert => Source::Expert,
        ExpertMode::Suboptimal => Source::Suboptimal,
    };
    let mut header = EpisodeHeader::for_env(&env, source);
    header.action_noise = plan.action_noise;
    header.missed_grasps = plan.missed_grasps;
    let mut writer = EpisodeWriter::create_with_header(path, &env, header, &observation)?;
    let expert = Expert::with_missed_grasps(&env, plan.mode, seed, plan.missed_grasps)?
        .with_action_noise(plan.action_noise, seed);
    let run = run_expert_observed(&mut env, expert, |env, action, outcome| {
        writer
            .record_labelled(env, &action.applied, action.intended.as_ref(), action.mistake, None, outcome)
            .map_err(DatasetError::from)
    })?;
    let path = writer.finish(&env, run.success)?;
    Ok((run.success, run.steps, path))
}
