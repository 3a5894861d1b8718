//! `momart-learn`: training data, policies and error detectors (issue 7 onward).

use std::path::PathBuf;
use std::time::Instant;

use anyhow::Context as _;
use clap::{Parser, Subcommand};
use momart_learning::data::{CacheSelection, DatasetCache, SequenceSampler, build_cache, split_by_episode};
use momart_learning::eval::{ErrorSignal, InterventionConfig, ModeChoice, RolloutSettings};
use momart_learning::train::{DetectorTrainConfig, Preset, TrainConfig};

mod commands;
mod detector_commands;

/// jemalloc keeps freed pages for reuse: with glibc, every large activation of every step was a
/// fresh mapping, and page faults took a third of training time.
#[global_allocator]
static ALLOCATOR: tikv_jemallocator::Jemalloc = tikv_jemallocator::Jemalloc;

#[derive(Parser)]
#[command(name = "momart-learn", version, about = "Imitation learning from recorded momart episodes")]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

/// A training run: its config file and what the command line overrides.
#[derive(clap::Args)]
struct RunArgs {
    /// The config file (see `momart-learn config`)
    #[arg(long)]
    config: PathBuf,
    /// Continue the run in the config's `out` from its last checkpoint
    #[arg(long)]
    resume: bool,
    /// Override the config's dataset folder
    #[arg(long)]
    dataset: Option<PathBuf>,
    /// Override the config's output folder
    #[arg(long)]
    out: Option<PathBuf>,
    /// Override the config's number of epochs
    #[arg(long)]
    epochs: Option<usize>,
}

impl RunArgs {
    /// The overrides applied to a config's dataset, out and epochs; the paths made absolute, as
    /// the config's own are, since the run stores them.
    fn apply(&self, dataset: &mut PathBuf, out: &mut PathBuf, epochs: &mut usize) {
        if let Some(d) = &self.dataset {
            *dataset = momart_learning::train::absolute_path(d);
        }
        if let Some(o) = &self.out {
            *out = momart_learning::train::absolute_path(o);
        }
        if let Some(e) = self.epochs {
            *epochs = e;
        }
    }
}

#[derive(Subcommand)]
enum Command {
    /// Decode a dataset folder's episodes once into a cache file that training reads
    Cache {
        /// The dataset folder (episodes and index.json)
        dir: PathBuf,
        /// The cache file [default: DIR/train.cache]
        #[arg(long)]
        out: Option<PathBuf>,
        /// Cache failed episodes too (the paper trains on successes only)
        #[arg(long)]
        all: bool,
        /// Observation keys to cache (comma-separated; actions always) [default: every key]
        #[arg(long, value_delimiter = ',')]
        keys: Vec<String>,
    },
    /// Train a policy: `--config FILE` (TOML: a preset and the fields it overrides)
    Train(RunArgs),
    /// Print a preset's config as TOML, to start a config file from
    Config {
        /// Which preset
        #[arg(value_enum, default_value_t = Preset::Cpu)]
        preset: Preset,
        /// The error detector's config instead of a policy's
        #[arg(long)]
        detector: bool,
    },
    /// Train the cVAE error detector: `--config FILE` (see `momart-learn config --detector`)
    TrainDetector(RunArgs),
    /// Roll a checkpoint's policy out in the simulator: success rate and mean episode length
    Eval {
        /// A checkpoint folder, or a run's folder (its best checkpoint)
        checkpoint: PathBuf,
        /// Task [default: the task the policy was trained on]
        #[arg(long)]
        task: Option<String>,
        /// Kitchen layout: standard or shifted
        #[arg(long, default_value = "standard")]
        layout: String,
        /// Rollouts, one per seed from --seed
        #[arg(long, default_value_t = 30)]
        episodes: usize,
        /// The first rollout's episode seed
        #[arg(long, default_value_t = 0)]
        seed: u64,
        /// Seed of the policy's action sampling
        #[arg(long, default_value_t = 0)]
        sample_seed: u64,
        /// Step limit per rollout, at most the task's horizon [default: the task's horizon]
        #[arg(long, default_value_t = 0)]
        horizon: u32,
        /// Rollouts at once [default: one per core]
        #[arg(long)]
        jobs: Option<usize>,
        /// Record the rollouts as episodes in this folder
        #[arg(long)]
        record: Option<PathBuf>,
        /// Which mixture component each step acts with: sampled from the weights (robomimic's
        /// low-noise evaluation) or the most likely
        #[arg(long, value_enum, default_value_t = ModeChoice::Sampled)]
        mode: ModeChoice,
        /// Consecutive draws that must ask for a change of the gripper command before it is
        /// applied (1: every draw, as robomimic; 2 ignores a lone draw that would drop what the
        /// gripper holds)
        #[arg(long, default_value_t = 1)]
        grasp_confirm: u32,
        /// A policy's own gripper and reset probabilities are drawn from, except that a sign less
        /// likely than this is never taken (0: every draw taken, however unlikely; with the
        /// gripper modelled in the mixture it does nothing)
        #[arg(long, default_value_t = momart_learning::model::DEFAULT_BINARY_CUTOFF)]
        binary_cutoff: f32,
        /// With this error detector (a checkpoint or a detector run's folder): roll every seed out
        /// without and, where it fires, with it, and print the paper's Table 2 row
        #[arg(long)]
        detector: Option<PathBuf>,
        /// The detector's signal that intervenes
        #[arg(long, value_enum, default_value_t = ErrorSignal::Reconstruction)]
        signal: ErrorSignal,
        /// Its threshold (psi) [default: the paper's for the signal]
        #[arg(long)]
        threshold: Option<f64>,
        /// The K-th error of a rollout terminates it
        #[arg(long, default_value_t = 2)]
        max_errors: usize,
        /// Steps a recover may take to reset the arm
        #[arg(long, default_value_t = 100)]
        recover_steps: u32,
        /// Thresholds of the other signals compared, as SIGNAL=THRESHOLD (comma-separated)
        /// [default: the paper's]
        #[arg(long, value_delimiter = ',')]
        compare: Vec<String>,
        /// Write report.json, every rollout's signals and their plots into this folder
        #[arg(long)]
        report: Option<PathBuf>,
    },
    /// Feed a policy recorded episodes' observations (open loop): how closely it reproduces their
    /// actions, on its training and validation episodes, to tell a poor fit from drift in closed
    /// loop
    OpenLoop {
        /// A checkpoint folder, or a run's folder (its best checkpoint)
        checkpoint: PathBuf,
        /// The dataset folder [default: the one the policy was trained on]
        #[arg(long)]
        dataset: Option<PathBuf>,
        /// Score at most this many episodes of each split
        #[arg(long, default_value_t = 5)]
        episodes: usize,
    },
    /// Score recorded episodes with a detector (expert, teleoperated, recorded rollouts): the
    /// reconstruction error at every step, per episode, to choose a threshold from data
    ScoreDetector {
        /// A detector checkpoint, or a detector run's folder (its best)
        detector: PathBuf,
        /// The dataset folder (every episode, failed ones too; cached as DIR/score.cache)
        dataset: PathBuf,
        /// The threshold to report firings at
        #[arg(long, default_value_t = 0.05)]
        threshold: f64,
        /// Write each episode's error curve with the threshold as PNG into this folder
        #[arg(long)]
        plots: Option<PathBuf>,
        /// Write each episode's signals at every step as JSON lines into this folder
        #[arg(long)]
        signals: Option<PathBuf>,
    },
    /// Measure training speed: the loader alone and the full step, for a config
    BenchTrain {
        /// The config file
        #[arg(long)]
        config: PathBuf,
        /// Gradient steps to time (after 2 warm-up steps)
        #[arg(long, default_value_t = 20)]
        steps: usize,
    },
    /// Measure the loader alone: batches of windows per second from a cache
    BenchLoader {
        /// The cache file
        cache: PathBuf,
        /// Steps per window
        #[arg(long, default_value_t = 50)]
        seq_len: usize,
        /// Windows per batch
        #[arg(long, default_value_t = 8)]
        batch: usize,
        /// Batches to read
        #[arg(long, default_value_t = 200)]
        batches: usize,
        /// Keys to read (comma-separated) [default: every key]
        #[arg(long, value_delimiter = ',')]
        keys: Vec<String>,
    },
}

fn main() -> anyhow::Result<()> {
    match Cli::parse().command {
        Command::Train(run) => {
            let mut config = TrainConfig::load(&run.config)?;
            run.apply(&mut config.dataset, &mut config.out, &mut config.optim.epochs);
            commands::train(&config, run.resume)?;
        }
        Command::Config { preset, detector: false } => print!("{}", TrainConfig::preset(preset).to_toml()?),
        Command::Config { preset, detector: true } => print!("{}", DetectorTrainConfig::preset(preset).to_toml()?),
        Command::TrainDetector(run) => {
            let mut config = DetectorTrainConfig::load(&run.config)?;
            run.apply(&mut config.dataset, &mut config.out, &mut config.optim.epochs);
            detector_commands::train(&config, run.resume)?;
        }
        Command::Eval {
            checkpoint,
            task,
            layout,
            episodes,
            seed,
            sample_seed,
            horizon,
            jobs,
            record,
            mode,
            grasp_confirm,
            binary_cutoff,
            detector,
            signal,
            threshold,
            max_errors,
            recover_steps,
            compare,
            report,
        } => {
            let layout: momart_sim::Layout = layout.parse().map_err(|e| anyhow::anyhow!("{e}"))?;
            let settings = RolloutSettings {
                // Empty: the policy's own task.
                task: task.unwrap_or_default(),
                layout,
                horizon,
                record,
                policy_name: checkpoint.display().to_string(),
                mode,
                grasp_confirm,
                binary_cutoff,
            };
            match detector {
                None => commands::eval(&checkpoint, settings, episodes, seed, sample_seed, jobs)?,
                Some(detector) => {
                    anyhow::ensure!(max_errors > 0, "--max-errors must be at least 1");
                    let intervention = InterventionConfig {
                        signal,
                        threshold: threshold.unwrap_or_else(|| signal.paper_threshold()),
                        max_errors,
                        recover_steps,
                    };
                    let request = detector_commands::DetectionRequest {
                        detector,
                        intervention,
                        compare: detector_commands::comparison(&compare, intervention)?,
                        report,
                    };
                    detector_commands::eval(&checkpoint, &request, &settings, episodes, seed, sample_seed, jobs)?;
                }
            }
        }
        Command::OpenLoop { checkpoint, dataset, episodes } => {
            commands::open_loop(&checkpoint, dataset.as_deref(), episodes)?;
        }
        Command::ScoreDetector { detector, dataset, threshold, plots, signals } => {
            detector_commands::score(&detector, &dataset, threshold, plots.as_deref(), signals.as_deref())?;
        }
        Command::BenchTrain { config, steps } => commands::bench_train(&TrainConfig::load(&config)?, steps)?,
        Command::Cache { dir, out, all, keys } => {
            let out = out.unwrap_or_else(|| dir.join("train.cache"));
            let bar = indicatif::ProgressBar::new_spinner();
            let start = Instant::now();
            let header =
                build_cache(&dir, &out, &CacheSelection { all, keys: (!keys.is_empty()).then_some(keys) }, |file| {
                    bar.set_message(format!("caching {file}"))
                })
                .with_context(|| format!("cannot cache {}", dir.display()))?;
            bar.finish_and_clear();
            let bytes = std::fs::metadata(&out)?.len();
            println!(
                "{}: {} episodes, {} steps, {} keys, {:.1} MB in {:.1} s",
                out.display(),
                header.episodes.len(),
                header.total_steps,
                header.keys.len(),
                bytes as f64 / 1e6,
                start.elapsed().as_secs_f64()
            );
        }
        Command::BenchLoader { cache, seq_len, batch, batches, keys } => {
            let cache = DatasetCache::open(&cache)?;
            if !cache.is_current() {
                eprintln!("note: the dataset folder changed since this cache was built");
            }
            let keys: Vec<String> =
                if keys.is_empty() { cache.header().keys.iter().map(|k| k.name.clone()).collect() } else { keys };
            let names: Vec<&str> = keys.iter().map(String::as_str).collect();
            let (train, _) = split_by_episode(&cache, 10, 0);
            let mut sampler = SequenceSampler::new(&cache, &train, &names, seq_len, 0)?;
            let frame_bytes: u64 = names.iter().map(|k| cache.key(k).map(|k| k.frame_bytes)).sum::<Result<u64, _>>()?;
            let start = Instant::now();
            for _ in 0..batches {
                std::hint::black_box(sampler.next_batch(&cache, batch)?);
            }
            let secs = start.elapsed().as_secs_f64();
            let steps = (batches * batch * seq_len) as f64;
            println!(
                "{batches} batches of {batch} x {seq_len} steps ({} keys): {:.1} batches/s, {:.0} steps/s, {:.0} MB/s",
                names.len(),
                batches as f64 / secs,
                steps / secs,
                steps * frame_bytes as f64 / secs / 1e6
            );
        }
    }
    Ok(())
}
