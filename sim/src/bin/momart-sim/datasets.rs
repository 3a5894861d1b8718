//! The dataset commands: collect, index, info, replay, recover.

use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::bail;
use indicatif::{ProgressBar, ProgressStyle};
use momart_sim::dataset::{self, CollectPlan, Collected, CollectedEpisode};
use momart_sim::episode::{self, EpisodeError};
use momart_sim::expert::ExpertMode;
use momart_sim::render::CameraIntrinsics;

/// Which scripted demonstrator `collect` runs.
#[derive(Clone, Copy, Debug, clap::ValueEnum)]
pub enum Policy {
    /// The expert.
    Expert,
    /// The suboptimal demonstrator.
    Suboptimal,
}

impl Policy {
    pub fn mode(self) -> ExpertMode {
        match self {
            Self::Expert => ExpertMode::Expert,
            Self::Suboptimal => ExpertMode::Suboptimal,
        }
    }
}

/// Formats `export` writes.
#[derive(Clone, Copy, Debug, clap::ValueEnum)]
pub enum ExportFormat {
    /// robomimic's HDF5 layout with the MoMaRT observation keys.
    Robomimic,
}

pub fn export_robomimic(dir: &Path, out: &Path, include_failures: bool) -> anyhow::Result<()> {
    let started = Instant::now();
    let options = dataset::RobomimicOptions { successful_only: !include_failures, ..Default::default() };
    let export = dataset::export_robomimic(dir, out, &options)?;
    let bytes = std::fs::metadata(&export.path).map_or(0, |m| m.len());
    println!(
        "{}: {} demos, {} samples ({} train, {} valid), {:.1} MB, in {:.1} s",
        export.path.display(),
        export.demos,
        export.samples,
        export.train.len(),
        export.valid.len(),
        bytes as f64 / 1e6,
        started.elapsed().as_secs_f64()
    );
    for (file, why) in &export.skipped {
        println!("  left out {file}: {why}");
    }
    Ok(())
}

pub fn collect(plan: &CollectPlan) -> anyhow::Result<()> {
    let (episodes, out, jobs) = (plan.seeds.end - plan.seeds.start, plan.out.as_path(), plan.jobs);
    let bar = ProgressBar::new(episodes);
    bar.set_style(
        ProgressStyle::with_template("{bar:40} {pos}/{len} episodes, {elapsed} elapsed, {eta} left  {msg}")
            .unwrap_or_else(|_| ProgressStyle::default_bar()),
    );
    let started = Instant::now();
    let on_episode = |e: &CollectedEpisode| {
        bar.inc(1);
        if let Collected::Recorded { success, steps, .. } = e.collected {
            bar.set_message(format!(
                "seed {}: {} in {steps} steps",
                e.seed,
                if success { "success" } else { "failure" }
            ));
        }
    };
    let result = dataset::collect(plan, &on_episode);
    bar.finish_and_clear();
    let wall = started.elapsed().as_secs_f64();
    let done = result?;
    let recorded: Vec<_> = done
        .iter()
        .filter_map(|e| match e.collected {
            Collected::Recorded { success, steps, bytes } => Some((success, steps, bytes)),
            Collected::Skipped => None,
        })
        .collect();
    let skipped = done.len() - recorded.len();
    let index = dataset::build_index(out)?;
    let index_path = dataset::write_index(out, &index)?;
    println!("{} recorded, {skipped} already there, in {wall:.1} s ({} jobs)", recorded.len(), jobs);
    if !recorded.is_empty() {
        let steps: u64 = recorded.iter().map(|r| u64::from(r.1)).sum();
        let bytes: u64 = recorded.iter().map(|r| r.2).sum();
        let minutes = steps as f64 / f64::from(momart_sim::CONTROL_HZ) / 60.0;
        let successes = recorded.iter().filter(|r| r.0).count();
        println!(
            "  {successes}/{} successful; {:.1} MB, {:.1} MB per minute of episode; {:.2} episodes per minute",
            recorded.len(),
            bytes as f64 / 1e6,
            bytes as f64 / 1e6 / minutes.max(1e-9),
            recorded.len() as f64 / (wall / 60.0)
        );
    }
    print_summary(&index, &index_path);
    Ok(())
}

pub fn index(dir: &Path) -> anyhow::Result<()> {
    let index = dataset::build_index(dir)?;
    let path = dataset::write_index(dir, &index)?;
    print_summary(&index, &path);
    Ok(())
}

fn print_summary(index: &dataset::DatasetIndex, path: &Path) {
    let s = &index.summary;
    println!(
        "{}: {} episodes, {} steps, {:.0}% successful, {:.1} MB",
        path.display(),
        s.episodes,
        s.total_steps,
        100.0 * s.success_rate,
        s.total_bytes as f64 / 1e6
    );
    for file in &s.partial_files {
        println!("  partial (crashed writer; `momart-sim recover` it): {file}");
    }
    for file in &s.writing_files {
        println!("  being written now: {file}");
    }
    for (file, reason) in &s.unreadable_files {
        println!("  unreadable: {file}: {reason}");
    }
}

pub fn info(path: &Path) -> anyhow::Result<()> {
    let metadata = episode::read_metadata(path)?;
    println!("{}", serde_json::to_string_pretty(&metadata)?);
    Ok(())
}

pub fn replay(path: &Path, verify: bool, render: Option<&Path>, size: Option<[u32; 2]>) -> anyhow::Result<()> {
    if !verify && render.is_none() {
        bail!("say what to do: --verify, --render OUT.mcap, or both");
    }
    let started = Instant::now();
    let data = episode::read_episode(path)?;
    let read_s = started.elapsed().as_secs_f64();
    let started = Instant::now();
    let report = match render {
        Some(out) => {
            let [w, h] = size.unwrap_or(data.metadata.header.camera_size);
            let camera = CameraIntrinsics { width: w, height: h, ..data.metadata.header.env_config.camera };
            dataset::render_replay(&data, camera, out)?
        }
        None => dataset::verify_replay(&data)?,
    };
    let wall = started.elapsed().as_secs_f64();
    println!(
        "{}: {} steps replayed in {wall:.2} s ({:.0} steps/s; read in {read_s:.2} s), {} digests and {} full states matched",
        path.display(),
        report.steps,
        f64::from(report.steps) / wall.max(1e-9),
        report.digests_matched,
        report.states_matched
    );
    if let Some(out) = &report.rendered {
        println!("  re-rendered to {}", out.display());
    }
    match &report.mismatch {
        Some(m) => bail!("{} does not replay: at step {}, {}", path.display(), m.step, m.what),
        None => {
            println!("  verified: the replay is the recorded trajectory, bit for bit");
            Ok(())
        }
    }
}

pub fn recover(paths: &[PathBuf]) -> anyhow::Result<()> {
    let mut failed = 0;
    for path in paths {
        match episode::recover_partial(path) {
            Ok(r) => println!(
                "{}: recovered {} steps of {} seed {} ({} messages of an unfinished step left out)",
                r.path.display(),
                r.steps,
                r.header.task,
                r.header.seed,
                r.dropped_messages
            ),
            Err(e @ EpisodeError::Exists { .. }) => {
                failed += 1;
                eprintln!("{e}");
            }
            Err(e) => {
                failed += 1;
                eprintln!("cannot recover: {e}");
            }
        }
    }
    if failed > 0 {
        bail!("{failed} of {} files not recovered", paths.len());
    }
    Ok(())
}

pub fn parse_size(s: &str) -> Result<[u32; 2], String> {
    let (w, h) = s.split_once('x').ok_or_else(|| format!("`{s}` is not a size like 240x180"))?;
    let w: u32 = w.parse().map_err(|_| format!("bad width `{w}`"))?;
    let h: u32 = h.parse().map_err(|_| format!("bad height `{h}`"))?;
    if w == 0 || h == 0 || w > 4096 || h > 4096 {
        return Err(format!("{w}x{h} is not a usable camera size (1..4096)"));
    }
    Ok([w, h])
}
