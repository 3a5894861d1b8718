//! A policy driving the [`Env`] closed-loop: observations exactly as training saw them
//! ([`live_observation_arrays`]), centre-cropped, the low-noise action applied, the recurrent
//! state carried step to step and reset by the policy every horizon. Optionally recorded as an
//! episode, which `momart-sim replay` and the admin page can show.

use std::path::{Path, PathBuf};
use std::time::Instant;

use candle_core::Device;
use momart_sim::dataset::{KeyArray, live_observation_arrays};
use momart_sim::episode::{EpisodeWriter, Source};
use momart_sim::{Env, EnvConfig, Layout, ObservationSpec};
use rand::SeedableRng as _;
use rand_chacha::ChaCha8Rng;

use crate::model::{Crop, InputKind, Policy, observation_tensors};

/// Where and how long to roll out.
#[derive(Clone, Debug, PartialEq)]
pub struct RolloutSettings {
    /// Task name.
    pub task: String,
    /// Kitchen layout.
    pub layout: Layout,
    /// Step limit; 0: the task's own horizon.
    pub horizon: u32,
    /// Folder to record each rollout into as an episode; none: not recorded.
    pub record: Option<PathBuf>,
    /// The policy's name in the recorded episodes' source.
    pub policy_name: String,
}

/// What one rollout did.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct RolloutOutcome {
    /// The episode's seed.
    pub seed: u64,
    /// Whether the task was solved.
    pub success: bool,
    /// Steps taken.
    pub steps: u32,
    /// Stages reached.
    pub stages: Vec<String>,
    /// The recorded episode, if recorded.
    pub episode: Option<PathBuf>,
    /// Mean policy time per step (preprocessing and network), milliseconds.
    pub policy_ms: f64,
}

/// The env a policy's observation keys need (cameras only when it reads images, the laser only
/// when it reads the scan), checked against the sizes the policy was trained on.
pub fn env_for(policy: &Policy, settings: &RolloutSettings, seed: u64) -> anyhow::Result<Env> {
    let inputs = &policy.config().observations.inputs;
    let mut config = EnvConfig::new(&settings.task);
    config.layout = settings.layout;
    config.observe = ObservationSpec {
        cameras: inputs.iter().any(|i| matches!(i.kind, InputKind::Image { .. })),
        laser: inputs.iter().any(|i| matches!(i.kind, InputKind::Scan { .. })),
    };
    let env = Env::new(config, seed)?;
    for input in inputs {
        let expected = match &input.kind {
            InputKind::Image { height, width, .. } => {
                let c = &env.config().camera;
                ((c.height as usize, c.width as usize) != (*height, *width))
                    .then(|| format!("{height}x{width} images, the env renders {}x{}", c.height, c.width))
            }
            InputKind::Scan { rays, .. } => (env.config().laser.rays != *rays)
                .then(|| format!("{rays} laser rays, the env has {}", env.config().laser.rays)),
            InputKind::LowDim { .. } => None,
        };
        if let Some(mismatch) = expected {
            anyhow::bail!("the policy was trained on {mismatch} (key {})", input.name);
        }
    }
    Ok(env)
}

/// Rolls `policy` out from `seed` in `env` (reset here); `sample_seed` seeds the mixture draws.
pub fn rollout(
    policy: &Policy,
    env: &mut Env,
    seed: u64,
    sample_seed: u64,
    settings: &RolloutSettings,
) -> anyhow::Result<RolloutOutcome> {
    let mut observation = env.reset(seed)?;
    let mut rng = ChaCha8Rng::seed_from_u64(sample_seed);
    let mut state = policy.start()?;
    let mut writer = match &settings.record {
        Some(dir) => {
            std::fs::create_dir_all(dir)?;
            let path = dir.join(format!("{}-{}-rollout-{seed:06}.mcap", settings.task, settings.layout.name()));
            let source = Source::Policy { name: settings.policy_name.clone() };
            Some(EpisodeWriter::create(&path, env, source, &observation)?)
        }
        None => None,
    };
    let horizon = if settings.horizon == 0 { u32::MAX } else { settings.horizon };
    let config = &policy.config().observations;
    let (mut policy_time, mut steps, mut success, mut stages) = (0.0, 0u32, false, Vec::new());
    while steps < horizon {
        let start = Instant::now();
        let arrays = live_observation_arrays(env, &observation);
        let find = |name: &str| arrays.iter().find(|a: &&KeyArray| a.name == name).map(|a| &a.values);
        let inputs = observation_tensors(config, 1, find, Crop::Centre, &Device::Cpu)?;
        let action = policy.act(&inputs, &mut state, &mut rng)?;
        policy_time += start.elapsed().as_secs_f64();
        let outcome = env.step_slice(&action)?;
        if let Some(w) = &mut writer {
            let applied = momart_sim::Action::from_slice(&action)?;
            w.record(env, &applied, None, &outcome)?;
        }
        steps = outcome.step;
        success = outcome.success;
        stages = outcome.stages_reached.iter().map(|s| (*s).to_owned()).collect();
        observation = outcome.observation;
        if outcome.done {
            break;
        }
    }
    let episode = match writer {
        Some(w) => Some(w.finish(env, success)?),
        None => None,
    };
    Ok(RolloutOutcome { seed, success, steps, stages, episode, policy_ms: 1e3 * policy_time / f64::from(steps.max(1)) })
}

/// Several rollouts over consecutive seeds.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Evaluation {
    /// One per seed, in seed order.
    pub rollouts: Vec<RolloutOutcome>,
}

impl Evaluation {
    /// The fraction solved.
    pub fn success_rate(&self) -> f64 {
        self.rollouts.iter().filter(|r| r.success).count() as f64 / self.rollouts.len().max(1) as f64
    }

    /// Mean steps per rollout.
    pub fn mean_steps(&self) -> f64 {
        self.rollouts.iter().map(|r| f64::from(r.steps)).sum::<f64>() / self.rollouts.len().max(1) as f64
    }

    /// Mean policy time per step over all rollouts, milliseconds.
    pub fn policy_ms(&self) -> f64 {
        let steps: f64 = self.rollouts.iter().map(|r| f64::from(r.steps)).sum();
        self.rollouts.iter().map(|r| r.policy_ms * f64::from(r.steps)).sum::<f64>() / steps.max(1.0)
    }
}

/// Rolls out `episodes` seeds from `first_seed` on `jobs` threads (each its own env). The
/// mixture draws of seed `s` are seeded from (`sample_seed`, `s`), so the result does not depend
/// on `jobs`. `progress` is told each finished rollout.
pub fn evaluate(
    policy: &Policy,
    settings: &RolloutSettings,
    first_seed: u64,
    episodes: usize,
    sample_seed: u64,
    jobs: usize,
    progress: &(dyn Fn(&RolloutOutcome) + Sync),
) -> anyhow::Result<Evaluation> {
    let seeds: Vec<u64> = (first_seed..first_seed + episodes as u64).collect();
    let next = std::sync::atomic::AtomicUsize::new(0);
    // Set by a worker that failed, so that the others stop at their next seed.
    let failed = std::sync::atomic::AtomicBool::new(false);
    let jobs = jobs.clamp(1, seeds.len().max(1));
    let results = std::thread::scope(|scope| {
        let workers: Vec<_> = (0..jobs)
            .map(|_| {
                scope.spawn(|| -> anyhow::Result<Vec<RolloutOutcome>> {
                    let mut done = Vec::new();
                    let mut env: Option<Env> = None;
                    loop {
                        let i = next.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
                        let Some(&seed) = seeds.get(i) else { return Ok(done) };
                        if failed.load(std::sync::atomic::Ordering::Relaxed) {
                            return Ok(done);
                        }
                        let result = (|| -> anyhow::Result<RolloutOutcome> {
                            let env = match &mut env {
                                Some(env) => env,
                                None => env.insert(env_for(policy, settings, seed)?),
                            };
                            rollout(policy, env, seed, sample_seed ^ seed.wrapping_mul(0x9E37_79B9_7F4A_7C15), settings)
                        })();
                        let outcome =
                            result.inspect_err(|_| failed.store(true, std::sync::atomic::Ordering::Relaxed))?;
                        progress(&outcome);
                        done.push(outcome);
                    }
                })
            })
            .collect();
        workers
            .into_iter()
            .map(|w| w.join().map_err(|_| anyhow::anyhow!("a rollout thread panicked"))?)
            .collect::<Vec<_>>()
    });
    let mut rollouts = Vec::new();
    for r in results {
        rollouts.extend(r?);
    }
    rollouts.sort_by_key(|r| r.seed);
    Ok(Evaluation { rollouts })
}

/// The default number of rollout threads: one per core.
pub fn default_jobs() -> usize {
    std::thread::available_parallelism().map_or(1, |n| n.get())
}

/// A rollout folder's name for an evaluation at `epoch` (or a standalone one).
pub fn rollout_dir(out: &Path, epoch: Option<usize>) -> PathBuf {
    match epoch {
        Some(e) => out.join("rollouts").join(format!("epoch-{e:04}")),
        None => out.join("rollouts"),
    }
}
