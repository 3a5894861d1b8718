//! A policy driving the [`Env`] closed-loop: observations exactly as training saw them
//! ([`live_observation_arrays`]), centre-cropped, the low-noise action applied, the recurrent
//! state carried step to step and reset by the policy every horizon. Optionally watched by the
//! error detector, which records its signals and, when allowed, intervenes (Algorithm 1:
//! `recover` resets the arm, then the policy starts afresh; `terminate` ends the rollout).
//! Optionally recorded as an episode, which `momart-sim replay` and the admin page can show.

use std::path::{Path, PathBuf};
use std::time::Instant;

use candle_core::{Device, Tensor};
use momart_sim::dataset::{KeyArray, live_observation_arrays};
use momart_sim::episode::{EpisodeWriter, Source};
use momart_sim::{Env, EnvConfig, GRASP_ENTRY, Layout, ObservationSpec, RESET_ENTRY};
use rand::SeedableRng as _;
use rand_chacha::ChaCha8Rng;

use super::grasp_debounce::GraspDebounce;
use super::intervention::{Supervisor, Verdict};
use super::supervised_rollout::{DetectorWatch, Intervention, StateHistory, StepSignals};
use crate::model::{Crop, Cvae, InputKind, Policy, detector_states, observation_tensors};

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
    /// Which mixture component each step's action comes from.
    pub mode: ModeChoice,
    /// Consecutive draws that must ask for a change of the gripper command before it is
    /// applied ([`GraspDebounce`]); 1: every draw applied, as robomimic does.
    pub grasp_confirm: u32,
    /// A policy's own binary entries (`grasp`, `reset`) are never drawn at a sign less likely
    /// than this ([`crate::model::truncated`]); 0: drawn at every probability.
    pub binary_cutoff: f32,
}

/// Which component of the policy's mixture a rollout step acts with. Either way every scale is
/// the low-noise one.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, clap::ValueEnum, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum ModeChoice {
    /// Drawn from the mixture weights at every step (robomimic's low-noise evaluation).
    #[default]
    Sampled,
    /// The heaviest: where two components disagree on a sign, a sampled rollout can alternate
    /// between them step by step and dither in place.
    MostLikely,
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
    /// Mean detector time per scored step (preprocessing and network), milliseconds; 0 unwatched.
    #[serde(default)]
    pub detector_ms: f64,
    /// The detector's interventions, in order.
    #[serde(default)]
    pub interventions: Vec<Intervention>,
    /// Whether the detector ended the rollout.
    #[serde(default)]
    pub terminated: bool,
    /// The error signals of every step the detector scored (written to their own file).
    #[serde(skip)]
    pub signals: Vec<StepSignals>,
}

/// Where the rollout's actions come from.
enum Mode {
    /// The policy acts; `recovered` says whether a recover just ended (and reached the default
    /// pose), so that this step's error is its re-check.
    Policy { recovered: Option<bool> },
    /// The arm resets; `steps` taken so far.
    Recovering { steps: u32 },
}

/// The env a policy's observation keys need (cameras only when it or the `detector` reads
/// images, the laser only when it reads the scan), checked against the sizes the policy and the
/// detector were trained on.
pub fn env_for(policy: &Policy, detector: Option<&Cvae>, settings: &RolloutSettings, seed: u64) -> anyhow::Result<Env> {
    let inputs = &policy.config().observations.inputs;
    let mut config = EnvConfig::new(&settings.task);
    config.layout = settings.layout;
    config.observe = ObservationSpec {
        cameras: detector.is_some() || inputs.iter().any(|i| matches!(i.kind, InputKind::Image { .. })),
        laser: inputs.iter().any(|i| matches!(i.kind, InputKind::Scan { .. })),
    };
    let env = Env::new(config, seed)?;
    if let Some(detector) = detector {
        let c = &env.config().camera;
        for image in &detector.config().state.images {
            anyhow::ensure!(
                (c.height as usize, c.width as usize) == (image.height, image.width),
                "the detector was trained on {}x{} images (key {}), the env renders {}x{}",
                image.height,
                image.width,
                image.name,
                c.height,
                c.width
            );
        }
    }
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

/// A cutoff of 0.5 or more would cut off both signs.
pub fn check_binary_cutoff(cutoff: f32) -> anyhow::Result<()> {
    anyhow::ensure!((0.0..0.5).contains(&cutoff), "the binary cutoff must be in [0, 0.5), not {cutoff}");
    Ok(())
}

/// Rolls `policy` out from `seed` in `env` (reset here); `sample_seed` seeds the mixture draws.
/// The detector of `watch` draws nothing, so a watched rollout is the unwatched one until its
/// first intervention.
pub fn rollout(
    policy: &Policy,
    env: &mut Env,
    seed: u64,
    sample_seed: u64,
    settings: &RolloutSettings,
    watch: Option<DetectorWatch<'_>>,
) -> anyhow::Result<RolloutOutcome> {
    check_binary_cutoff(settings.binary_cutoff)?;
    let mut observation = env.reset(seed)?;
    let mut rng = ChaCha8Rng::seed_from_u64(sample_seed);
    let mut state = policy.start()?;
    let mut history = watch.map(|w| StateHistory::new(w.detector.config().horizon));
    let mut supervisor = watch.and_then(|w| w.intervene).map(Supervisor::new);
    let (mut signals, mut interventions, mut terminated) = (Vec::new(), Vec::new(), false);
    let (mut detector_time, mut scored) = (0.0, 0u32);
    let mut mode = Mode::Policy { recovered: None };
    // The gripper command, also held while the arm resets.
    let mut grasp = GraspDebounce::new(settings.grasp_confirm);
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
        let arrays = live_observation_arrays(env, &observation);
        let find = |name: &str| arrays.iter().find(|a: &&KeyArray| a.name == name).map(|a| &a.values);
        let mut step_signals = None;
        if let (Some(w), Some(history)) = (watch, &mut history) {
            let start = Instant::now();
            let now = detector_states(&w.detector.config().state, 1, find, &Device::Cpu)?;
            step_signals = history.push(w.detector, now)?;
            if step_signals.is_some() {
                detector_time += start.elapsed().as_secs_f64();
                scored += 1;
            }
        }
        if let Mode::Recovering { steps: taken } = mode {
            let reached = env.arm_at_default_pose();
            if reached || taken >= supervisor.as_ref().map_or(0, |s| s.config().recover_steps) {
                // The policy starts afresh from the recovered state, as at an episode's start.
                state = policy.start()?;
                mode = Mode::Policy { recovered: Some(reached) };
            }
        }
        let action = match mode {
            Mode::Recovering { ref mut steps } => {
                *steps += 1;
                signals.extend(step_signals);
                arm_reset(grasp.held())
            }
            Mode::Policy { recovered } => {
                let start = Instant::now();
                let inputs = observation_tensors(config, 1, find, Crop::Centre, &Device::Cpu)?;
                let distribution = policy.step_distribution(&inputs, &mut state)?;
                let action = match settings.mode {
                    ModeChoice::Sampled => distribution.sample_low_noise(
                        policy.config().gmm.low_noise_std,
                        settings.binary_cutoff,
                        &mut rng,
                    )?,
                    ModeChoice::MostLikely => distribution.most_likely()?,
                };
                policy_time += start.elapsed().as_secs_f64();
                if let Some(s) = &mut step_signals {
                    let taken = Tensor::from_slice(&action, (1, action.len()), &Device::Cpu)?;
                    s.policy_nll = Some(-f64::from(distribution.log_prob(&taken)?.to_vec1::<f32>()?[0]));
                }
                if let (Some(sup), Some(s)) = (&mut supervisor, &step_signals) {
                    let value = s.value(sup.config().signal).unwrap_or(f64::NAN);
                    let verdict = match recovered {
                        Some(reached) => sup.after_recover(reached, value),
                        None => sup.check(value),
                    };
                    if verdict != Verdict::Continue {
                        interventions.push(Intervention { step: s.step, verdict, value });
                    }
                    mode = Mode::Policy { recovered: None };
                    match verdict {
                        Verdict::Continue => {}
                        Verdict::Terminate => {
                            signals.extend(step_signals);
                            terminated = true;
                            break;
                        }
                        Verdict::Recover => mode = Mode::Recovering { steps: 1 },
                    }
                }
                signals.extend(step_signals);
                if let Mode::Recovering { .. } = mode {
                    // This step already resets instead of taking the policy's action.
                    arm_reset(grasp.held())
                } else {
                    let mut action = action;
                    action[GRASP_ENTRY] = grasp.apply(action[GRASP_ENTRY]);
                    action
                }
            }
        };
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
    Ok(RolloutOutcome {
        seed,
        success,
        steps,
        stages,
        episode,
        policy_ms: 1e3 * policy_time / f64::from(steps.max(1)),
        detector_ms: 1e3 * detector_time / f64::from(scored.max(1)),
        interventions,
        terminated,
        signals,
    })
}

/// The arm reset command, holding the gripper command `grasp`, the base still.
fn arm_reset(grasp: f32) -> Vec<f32> {
    let mut action = vec![0.0f32; momart_sim::ACTION_DIM];
    action[GRASP_ENTRY] = grasp;
    action[RESET_ENTRY] = 1.0;
    action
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
    let rollouts = for_each_seed(policy, None, settings, first_seed, episodes, jobs, &|env, seed| {
        let outcome = rollout(policy, env, seed, seed_sampling(sample_seed, seed), settings, None)?;
        progress(&outcome);
        Ok(outcome)
    })?;
    Ok(Evaluation { rollouts })
}

/// The mixture draws' seed of episode `seed` in an evaluation seeded `sample_seed`.
pub fn seed_sampling(sample_seed: u64, seed: u64) -> u64 {
    sample_seed ^ seed.wrapping_mul(0x9E37_79B9_7F4A_7C15)
}

/// `run(env, seed)` for `episodes` seeds from `first_seed` on `jobs` threads, each with its own
/// env for `policy` (and `detector`); the results in seed order. A failure stops the other
/// threads at their next seed and is returned.
pub fn for_each_seed<T: Send>(
    policy: &Policy,
    detector: Option<&Cvae>,
    settings: &RolloutSettings,
    first_seed: u64,
    episodes: usize,
    jobs: usize,
    run: &(dyn Fn(&mut Env, u64) -> anyhow::Result<T> + Sync),
) -> anyhow::Result<Vec<T>> {
    use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
    // The env ends every episode at its task's horizon: a longer limit would be silently cut.
    let task_horizon = momart_sim::task_by_name(&settings.task)?.horizon();
    anyhow::ensure!(
        settings.horizon <= task_horizon,
        "a step limit of {} is past the {} task's own horizon of {task_horizon} steps, where the env ends every episode: give at most that (0 for the task's own)",
        settings.horizon,
        settings.task
    );
    let seeds: Vec<u64> = (first_seed..first_seed + episodes as u64).collect();
    let next = AtomicUsize::new(0);
    let failed = AtomicBool::new(false);
    let jobs = jobs.clamp(1, seeds.len().max(1));
    let results = std::thread::scope(|scope| {
        let workers: Vec<_> = (0..jobs)
            .map(|_| {
                scope.spawn(|| -> anyhow::Result<Vec<(u64, T)>> {
                    let mut done = Vec::new();
                    let mut env: Option<Env> = None;
                    loop {
                        let i = next.fetch_add(1, Ordering::Relaxed);
                        let Some(&seed) = seeds.get(i) else { return Ok(done) };
                        if failed.load(Ordering::Relaxed) {
                            return Ok(done);
                        }
                        let result = (|| -> anyhow::Result<T> {
                            let env = match &mut env {
                                Some(env) => env,
                                None => env.insert(env_for(policy, detector, settings, seed)?),
                            };
                            run(env, seed)
                        })();
                        done.push((seed, result.inspect_err(|_| failed.store(true, Ordering::Relaxed))?));
                    }
                })
            })
            .collect();
        workers
            .into_iter()
            .map(|w| w.join().map_err(|_| anyhow::anyhow!("a rollout thread panicked"))?)
            .collect::<Vec<_>>()
    });
    let mut all = Vec::new();
    for r in results {
        all.extend(r?);
    }
    all.sort_by_key(|(seed, _)| *seed);
    Ok(all.into_iter().map(|(_, t)| t).collect())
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
