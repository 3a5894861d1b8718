//! `momart-sim`: the simulator's command line.

mod datasets;

use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::Context as _;
use clap::{Parser, Subcommand};
use momart_sim::expert::{ActionNoise, Expert, ExpertEpisode, ExpertMode, run_expert};
use momart_sim::rapier3d::prelude::*;
use momart_sim::render::{CameraIntrinsics, RgbdFrame};
use momart_sim::{Action, Env, EnvConfig, Layout, MOMART_TASKS, ObservationSpec, TASKS, exercise_action};

#[derive(Parser)]
#[command(
    name = "momart-sim",
    version,
    about = "The momart simulator: snapshots, benchmarks, scripted experts, recorded datasets"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Write PNGs of the head and wrist RGB and depth and a third-person view.
    Snapshot {
        /// Task whose scene to show.
        #[arg(long, default_value = "table-cleanup-to-dishwasher")]
        task: String,
        /// Kitchen layout: standard or shifted.
        #[arg(long, default_value = "standard")]
        layout: Layout,
        /// Episode seed.
        #[arg(long, default_value_t = 0)]
        seed: u64,
        /// Idle steps to run first, so that the scene settles.
        #[arg(long, default_value_t = 10)]
        steps: u32,
        /// Output folder.
        #[arg(long, default_value = "snapshot")]
        out: PathBuf,
    },
    /// Print env steps per second with and without observations, and ms per camera render.
    Bench {
        /// Task to run.
        #[arg(long, default_value = "lift-bowl")]
        task: String,
        /// Steps per measurement.
        #[arg(long, default_value_t = 1000)]
        steps: u32,
    },
    /// Replay the fixed exercise and print the state digest: compares simulators across runs,
    /// processes and machines.
    Digest {
        /// Task to run.
        #[arg(long, default_value = "lift-bowl")]
        task: String,
        /// Episode seed.
        #[arg(long, default_value_t = 7)]
        seed: u64,
        /// Steps of the exercise to replay.
        #[arg(long, default_value_t = 1000)]
        steps: u32,
    },
    /// List the tasks.
    Tasks,
    /// Run the scripted experts and print, per task, success rate, episode lengths and wall time.
    Experts {
        /// Task to run, or `all` for the five MoMaRT tasks.
        #[arg(long, default_value = "all")]
        task: String,
        /// Kitchen layout: standard or shifted.
        #[arg(long, default_value = "standard")]
        layout: Layout,
        /// Seeds, as `A..B` (B excluded).
        #[arg(long, default_value = "0..10", value_parser = parse_seeds)]
        seeds: std::ops::Range<u64>,
        /// Run the suboptimal demonstrator instead of the expert.
        #[arg(long)]
        suboptimal: bool,
        #[command(flatten)]
        noise: NoiseArgs,
        /// Worker threads (default: one per core).
        #[arg(long)]
        jobs: Option<usize>,
        /// Print every episode.
        #[arg(long)]
        verbose: bool,
        /// Write a third-person PNG of the first seed's episode every 10 steps to this folder.
        #[arg(long)]
        frames: Option<PathBuf>,
    },
    /// Record scripted-demonstrator episodes into a dataset folder (resumable) and index it.
    Collect {
        /// Task name.
        #[arg(long)]
        task: String,
        /// Kitchen layout: standard or shifted.
        #[arg(long, default_value = "standard")]
        layout: Layout,
        /// Which demonstrator.
        #[arg(long, value_enum, default_value = "expert")]
        policy: datasets::Policy,
        #[command(flatten)]
        noise: NoiseArgs,
        /// Record without the camera images: an episode is then a few percent of the size, and
        /// `replay EPISODE --render OUT` draws them again from its recorded states.
        #[arg(long)]
        no_cameras: bool,
        /// Episodes, one per seed from --first-seed.
        #[arg(long)]
        episodes: u64,
        /// The first seed.
        #[arg(long, default_value_t = 0)]
        first_seed: u64,
        /// Dataset folder.
        #[arg(long)]
        out: PathBuf,
        /// Worker threads (default: one per core).
        #[arg(long)]
        jobs: Option<usize>,
    },
    /// Rebuild a dataset folder's index.json from its episodes.
    Index {
        /// Dataset folder.
        dir: PathBuf,
    },
    /// Print an episode's metadata.
    Info {
        /// Episode file.
        episode: PathBuf,
    },
    /// Replay a recorded episode in the simulator.
    Replay {
        /// Episode file.
        episode: PathBuf,
        /// Check every step's state against the recording.
        #[arg(long)]
        verify: bool,
        /// Write the episode again with its camera observations re-rendered from the replay.
        #[arg(long)]
        render: Option<PathBuf>,
        /// Camera size for --render, as WxH (default: the recorded size).
        #[arg(long, value_parser = datasets::parse_size)]
        size: Option<[u32; 2]>,
    },
    /// Export a dataset folder for another trainer.
    Export {
        /// Target format.
        #[arg(long, value_enum, default_value = "robomimic")]
        format: datasets::ExportFormat,
        /// Include episodes that did not solve the task.
        #[arg(long)]
        include_failures: bool,
        /// Dataset folder.
        dir: PathBuf,
        /// Output file (robomimic: .hdf5).
        out: PathBuf,
    },
    /// Turn crashed writers' .partial files into finished episodes marked recovered.
    Recover {
        /// The .partial files.
        #[arg(required = true)]
        partial: Vec<PathBuf>,
    },
}

fn parse_seeds(s: &str) -> Result<std::ops::Range<u64>, String> {
    let (a, b) = s.split_once("..").ok_or_else(|| format!("`{s}` is not a range like 0..50"))?;
    let a: u64 = a.trim().parse().map_err(|e| format!("bad start `{a}`: {e}"))?;
    let b: u64 = b.trim().parse().map_err(|e| format!("bad end `{b}`: {e}"))?;
    if b <= a {
        return Err(format!("the range {a}..{b} is empty"));
    }
    Ok(a..b)
}

fn main() -> anyhow::Result<()> {
    tracing_subscriber::fmt()
        .with_env_filter(tracing_subscriber::EnvFilter::try_from_default_env().unwrap_or_else(|_| "info".into()))
        .init();
    match Cli::parse().command {
        Command::Snapshot { task, layout, seed, steps, out } => snapshot(&task, layout, seed, steps, &out),
        Command::Bench { task, steps } => bench(&task, steps),
        Command::Digest { task, seed, steps } => {
            let mut config = EnvConfig::new(&task);
            config.observe = ObservationSpec::PROPRIO_ONLY;
            let mut env = Env::new(config, seed)?;
            for i in 0..steps {
                env.step(&exercise_action(i))?;
            }
            println!("{}", env.digest());
            Ok(())
        }
        Command::Tasks => {
            TASKS.iter().for_each(|t| println!("{t}"));
            Ok(())
        }
        Command::Experts { task, layout, seeds, suboptimal, noise, frames: Some(dir), .. } => {
            let mode = if suboptimal { ExpertMode::Suboptimal } else { ExpertMode::Expert };
            expert_frames(&task, layout, seeds.start, &noise.demonstrator(mode)?, &dir)
        }
        Command::Experts { task, layout, seeds, suboptimal, noise, jobs, verbose, frames: None } => {
            let tasks: Vec<&str> = if task == "all" { MOMART_TASKS.to_vec() } else { vec![task.as_str()] };
            let mode = if suboptimal { ExpertMode::Suboptimal } else { ExpertMode::Expert };
            let jobs = jobs.unwrap_or_else(default_jobs);
            experts(&tasks, layout, seeds, &noise.demonstrator(mode)?, jobs, verbose)
        }
        Command::Collect { task, layout, policy, noise, no_cameras, episodes, first_seed, out, jobs } => {
            datasets::collect(&momart_sim::dataset::CollectPlan {
                task,
                layout,
                mode: policy.mode(),
                action_noise: noise.action_noise()?,
                missed_grasps: noise.missed_grasps,
                observe: ObservationSpec { cameras: !no_cameras, laser: true },
                seeds: first_seed..first_seed + episodes,
                out,
                jobs: jobs.unwrap_or_else(default_jobs),
            })
        }
        Command::Index { dir } => datasets::index(&dir),
        Command::Info { episode } => datasets::info(&episode),
        Command::Replay { episode, verify, render, size } => {
            datasets::replay(&episode, verify, render.as_deref(), size)
        }
        Command::Recover { partial } => datasets::recover(&partial),
        Command::Export { format: datasets::ExportFormat::Robomimic, include_failures, dir, out } => {
            datasets::export_robomimic(&dir, &out, include_failures)
        }
    }
}

fn default_jobs() -> usize {
    std::thread::available_parallelism().map_or(1, |n| n.get())
}

fn snapshot(task: &str, layout: Layout, seed: u64, steps: u32, out: &Path) -> anyhow::Result<()> {
    std::fs::create_dir_all(out).with_context(|| format!("cannot create the output folder {}", out.display()))?;
    let mut config = EnvConfig::new(task);
    config.layout = layout;
    let mut env = Env::new(config, seed)?;
    for _ in 0..steps {
        env.step(&Action::IDLE)?;
    }
    let obs = env.observe();
    let mut operator = RgbdFrame::default();
    env.render_operator_view(&mut operator);
    let base = env.world().bodies[env.robot().base].position().translation;
    let eye = base + Vector::new(-1.6, -2.0, 2.0);
    let look = base + Vector::new(0.6, 0.0, 0.6);
    let third_person = look_at(eye, look);
    let mut overview = RgbdFrame::default();
    env.render_view(&CameraIntrinsics::fetch_head(800, 600), third_person, &mut overview);
    let mut room = RgbdFrame::default();
    env.render_view(
        &CameraIntrinsics::fetch_head(1024, 768),
        look_at(Vector::new(-0.2, -3.4, 4.6), Vector::new(0.2, 0.4, 0.3)),
        &mut room,
    );

    let files = [
        ("head_rgb.png", &obs.head, false),
        ("head_depth.png", &obs.head, true),
        ("wrist_rgb.png", &obs.wrist, false),
        ("wrist_depth.png", &obs.wrist, true),
        ("operator_view.png", &operator, false),
        ("third_person.png", &overview, false),
        ("room.png", &room, false),
    ];
    for (name, frame, depth) in files {
        let path = out.join(name);
        if depth { save_depth(frame, &path) } else { save_rgb(frame, &path) }
            .with_context(|| format!("cannot write {}", path.display()))?;
        println!("{}", path.display());
    }
    Ok(())
}

/// A camera pose at `eye` looking at `target`, in the link convention (x forward, z up).
fn look_at(eye: Vector, target: Vector) -> Pose {
    let forward = (target - eye).normalize();
    let left = Vector::Z.cross(forward).normalize();
    let up = forward.cross(left);
    let rotation = Rotation::from_mat3(&momart_sim::rapier3d::glamx::Mat3::from_cols(forward, left, up));
    Pose::from_parts(eye, rotation)
}

fn save_rgb(frame: &RgbdFrame, path: &Path) -> anyhow::Result<()> {
    image::RgbImage::from_raw(frame.width, frame.height, frame.rgb.clone())
        .context("image size mismatch")?
        .save(path)?;
    Ok(())
}

/// Depth as 16-bit grey, in millimetres (0..65.5 m).
fn save_depth(frame: &RgbdFrame, path: &Path) -> anyhow::Result<()> {
    let mm: Vec<u16> = frame.depth.iter().map(|d| (d * 1000.0).clamp(0.0, 65535.0) as u16).collect();
    image::ImageBuffer::<image::Luma<u16>, _>::from_raw(frame.width, frame.height, mm)
        .context("image size mismatch")?
        .save(path)?;
    Ok(())
}

fn bench(task: &str, steps: u32) -> anyhow::Result<()> {
    for (label, observe) in
        [("no observations", ObservationSpec::PROPRIO_ONLY), ("all observations", ObservationSpec::ALL)]
    {
        let mut config = EnvConfig::new(task);
        config.observe = observe;
        let mut env = Env::new(config, 0)?;
        let start = Instant::now();
        for i in 0..steps {
            env.step(&exercise_action(i))?;
        }
        let secs = start.elapsed().as_secs_f64();
        println!("{label:>18}: {:8.1} env steps/s ({steps} steps, {:.2} s)", steps as f64 / secs, secs);
    }
    let mut env = Env::new(EnvConfig::new(task), 0)?;
    let head = env.robot().head_camera.world_pose(&env.world().bodies);
    for (label, k) in [
        ("120x90 RGB-D", CameraIntrinsics::fetch_head(120, 90)),
        ("640x480 RGB-D", CameraIntrinsics::fetch_head(640, 480)),
    ] {
        let mut frame = RgbdFrame::default();
        let n = 200;
        let start = Instant::now();
        for _ in 0..n {
            env.render_view(&k, head, &mut frame);
        }
        println!("{label:>18}: {:8.3} ms per render", start.elapsed().as_secs_f64() * 1000.0 / n as f64);
    }
    Ok(())
}

fn experts(
    tasks: &[&str],
    layout: Layout,
    seeds: std::ops::Range<u64>,
    demonstrator: &Demonstrator,
    jobs: usize,
    verbose: bool,
) -> anyhow::Result<()> {
    let Demonstrator { mode, noise, missed_grasps } = *demonstrator;
    let mut with_noise = noise.map_or(String::new(), |n| {
        let base = n.base.map_or(String::new(), |b| format!(", the base's {} correlated {}", b.sigma, b.correlation));
        format!(", action noise {} correlated {}{base}", n.arm.sigma, n.arm.correlation)
    });
    if missed_grasps > 0.0 {
        with_noise += &format!(", grasps missed on purpose at {missed_grasps}");
    }
    println!(
        "{:<30} {:>8} {:>9} {:>9} {:>8}   ({mode:?}{with_noise}, {layout} layout, seeds {seeds:?})",
        "task", "success", "mean len", "max len", "wall s"
    );
    for task in tasks {
        let start = Instant::now();
        let next = std::sync::atomic::AtomicU64::new(seeds.start);
        let results = std::sync::Mutex::new(Vec::<(u64, ExpertEpisode)>::new());
        std::thread::scope(|scope| -> anyhow::Result<()> {
            let workers: Vec<_> = (0..jobs.max(1))
                .map(|_| {
                    scope.spawn(|| -> anyhow::Result<()> {
                        loop {
                            let seed = next.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
                            if seed >= seeds.end {
                                return Ok(());
                            }
                            let mut config = EnvConfig::new(task);
                            config.layout = layout;
                            config.observe = ObservationSpec::PROPRIO_ONLY;
                            let mut env = Env::new(config, seed)?;
                            let expert = demonstrator.expert(&env, seed)?;
                            let episode = run_expert(&mut env, expert)?;
                            if verbose {
                                println!(
                                    "  {task} seed {seed}: {} in {} steps, stages {:?}{}",
                                    if episode.success { "success" } else { "FAILURE" },
                                    episode.steps,
                                    episode.stages,
                                    episode.failure.as_deref().map(|f| format!(" ({f})")).unwrap_or_default()
                                );
                            }
                            results.lock().map_err(|_| anyhow::anyhow!("a worker panicked"))?.push((seed, episode));
                        }
                    })
                })
                .collect();
            for w in workers {
                w.join().map_err(|_| anyhow::anyhow!("a worker panicked"))??;
            }
            Ok(())
        })?;
        let results = results.into_inner().map_err(|_| anyhow::anyhow!("a worker panicked"))?;
        let n = results.len().max(1) as f64;
        let successes = results.iter().filter(|(_, e)| e.success).count();
        let lengths: Vec<u32> = results.iter().map(|(_, e)| e.steps).collect();
        let mean = lengths.iter().map(|&l| l as f64).sum::<f64>() / n;
        let max = lengths.iter().copied().max().unwrap_or(0);
        println!(
            "{task:<30} {:>7.1}% {mean:>9.1} {max:>9} {:>8.1}",
            100.0 * successes as f64 / n,
            start.elapsed().as_secs_f64()
        );
    }
    Ok(())
}

/// Runs one expert episode and writes a third-person view every 10 steps: for seeing what an
/// expert does wrong.
fn expert_frames(task: &str, layout: Layout, seed: u64, demonstrator: &Demonstrator, dir: &Path) -> anyhow::Result<()> {
    std::fs::create_dir_all(dir).with_context(|| format!("cannot create {}", dir.display()))?;
    let mut config = EnvConfig::new(task);
    config.layout = layout;
    config.observe = ObservationSpec::PROPRIO_ONLY;
    let mut env = Env::new(config, seed)?;
    let mut expert = demonstrator.expert(&env, seed)?;
    let mut frame = RgbdFrame::default();
    loop {
        let outcome = env.step(&expert.act(&env))?;
        if !outcome.new_stages.is_empty() {
            println!("step {}: {:?}", outcome.step, outcome.new_stages);
        }
        if outcome.step % 10 == 0 || outcome.done || expert.failure().is_some() {
            let pose = *env.world().bodies[env.robot().base].position();
            let hand = env.world().bodies[env.robot().gripper].translation();
            let eye = if std::env::var_os("MOMART_CLOSEUP").is_some() {
                hand + pose.rotation * Vector::new(0.1, -0.45, 0.15)
            } else {
                pose.transform_point(Vector::new(-0.9, -1.6, 1.9))
            };
            env.render_view(&CameraIntrinsics::fetch_head(480, 360), look_at(eye, hand), &mut frame);
            let (i, n) = expert.progress();
            save_rgb(&frame, &dir.join(format!("{:04}_plan{i:02}of{n}.png", outcome.step)))?;
        }
        if let Some(why) = expert.failure() {
            println!("step {}: gave up: {why}", env.step_count());
            return Ok(());
        }
        if outcome.done || expert.is_finished() {
            println!("step {}: success {}", outcome.step, outcome.success);
            return Ok(());
        }
    }
}

/// The demonstrators' execution noise (DART), off unless `--action-noise` is given, and their
/// grasps missed on purpose, none unless `--missed-grasps` is given.
#[derive(Clone, Copy, Debug, clap::Args)]
struct NoiseArgs {
    /// Perturb the demonstrator's base and arm commands by Gaussian noise of this standard
    /// deviation (action units; 0.02 is small), recorded as applied, so that the episodes show it
    /// correcting its own deviations.
    #[arg(long)]
    action_noise: Option<f32>,
    /// Step-to-step correlation of that noise, in [0, 1).
    #[arg(long, default_value_t = 0.8, requires = "action_noise")]
    noise_correlation: f32,
    /// The base's own noise (`v_lin`, `v_ang`), where it should differ from the arm's: a
    /// learner's driving errors are larger than its arm's.
    #[arg(long, requires = "action_noise")]
    base_noise: Option<f32>,
    /// Step-to-step correlation of the base's noise (default: `--noise-correlation`).
    #[arg(long, requires = "base_noise")]
    base_noise_correlation: Option<f32>,
    /// The chance, in [0, 1], that the expert misses its grasp of the bowl on purpose first
    /// (closes beside the rim) and grasps again: the episodes then show the fingers shut on
    /// nothing and the retry, the miss itself marked as not to be imitated.
    #[arg(long, default_value_t = 0.0)]
    missed_grasps: f64,
}

/// A scripted demonstrator and how it is perturbed.
#[derive(Clone, Copy, Debug)]
struct Demonstrator {
    mode: ExpertMode,
    noise: Option<ActionNoise>,
    missed_grasps: f64,
}

impl Demonstrator {
    fn expert(&self, env: &Env, seed: u64) -> momart_sim::SimResult<Expert> {
        Ok(Expert::with_missed_grasps(env, self.mode, seed, self.missed_grasps)?.with_action_noise(self.noise, seed))
    }
}

impl NoiseArgs {
    fn demonstrator(&self, mode: ExpertMode) -> anyhow::Result<Demonstrator> {
        momart_sim::expert::check_missed_grasps(self.missed_grasps)?;
        Ok(Demonstrator { mode, noise: self.action_noise()?, missed_grasps: self.missed_grasps })
    }

    fn action_noise(&self) -> anyhow::Result<Option<ActionNoise>> {
        let Some(sigma) = self.action_noise else { return Ok(None) };
        let noise = ActionNoise::new(sigma, self.noise_correlation)?;
        Ok(Some(match self.base_noise {
            Some(base) => noise.with_base(base, self.base_noise_correlation.unwrap_or(self.noise_correlation))?,
            None => noise,
        }))
    }
}
