//! `momart-sim`: the simulator's command line.

use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::Context as _;
use clap::{Parser, Subcommand};
use momart_sim::rapier3d::prelude::*;
use momart_sim::render::{CameraIntrinsics, RgbdFrame};
use momart_sim::{Action, Env, EnvConfig, Layout, ObservationSpec, TASKS, exercise_action};

#[derive(Parser)]
#[command(name = "momart-sim", version, about = "The momart simulator: snapshots and benchmarks")]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Write PNGs of the head and wrist RGB and depth and a third-person view.
    Snapshot {
        /// Task whose scene to show.
        #[arg(long, default_value = "lift-bowl")]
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
    }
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
