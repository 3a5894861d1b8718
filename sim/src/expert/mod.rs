//! Scripted experts: one per task, acting only through the 10-D action exactly as an operator or
//! a policy would. They read the privileged simulator state to plan (where the bowl is, which
//! drawer holds it, where the handles are), but nothing is moved except by the robot.
//!
//! A plan is a list of [`Skill`]s (navigate, approach, move the hand, grip, pull, check) built at
//! reset; the suboptimal mode perturbs it the way the paper's new operators did: noisy, slower
//! commands, hesitations, detours, missed grasps that are retried, a drawer opened twice.
//! Either can run with [`ActionNoise`], which perturbs what it does to show it correcting, and
//! can show missed grasps of the bowl and their retries ([`Expert::with_missed_grasps`]): the
//! steps of such a mistake are marked ([`ExpertAction::mistake`]) so that a learner sees the
//! states it leads to and the recovery from them, without being taught the mistake itself.

mod action_noise;
mod grasps;
mod navigation;
mod plans;
mod skill;

pub use action_noise::{ActionNoise, NoiseLevel};
pub use navigation::OccupancyGrid;
pub use skill::Skill;

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use crate::action::Action;
use crate::env::{Env, StepOutcome};
use crate::error::{SimError, SimResult};
use action_noise::NoiseProcess;
use plans::{Plan, Quirks, plan_for};
use skill::{Executor, Progress, SkillState};

/// Which demonstrator.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ExpertMode {
    /// The expert operator: direct and steady.
    Expert,
    /// A new operator: noisy, hesitant, sometimes wrong, usually successful in the end.
    Suboptimal,
}

/// A scripted demonstrator for one episode.
pub struct Expert {
    plan: Plan,
    index: usize,
    state: SkillState,
    executor: Executor,
    retries: Vec<u32>,
    noise: Option<ChaCha8Rng>,
    action_noise: Option<NoiseProcess>,
    failure: Option<String>,
}

impl Expert {
    /// The expert for the env's task, planned from its state now (call right after a reset).
    /// `seed` drives the suboptimal mode's quirks.
    pub fn new(env: &Env, mode: ExpertMode, seed: u64) -> SimResult<Self> {
        Self::with_missed_grasps(env, mode, seed, 0.0)
    }

    /// [`Expert::new`], missing its grasp of the bowl on purpose first with probability
    /// `chance` (seeded by `seed`): the hand closes on nothing beside the rim, then opens and
    /// grasps again as after any miss. Why: the expert never misses, so a policy cloned from it
    /// has never seen the fingers shut on nothing, and, when its own grasp misses, opens again
    /// at about 1% a step where the expert retries at once (`docs/learning.md`).
    pub fn with_missed_grasps(env: &Env, mode: ExpertMode, seed: u64, chance: f64) -> SimResult<Self> {
        check_missed_grasps(chance)?;
        let (quirks, noise, pace) = match mode {
            ExpertMode::Expert => (Quirks::none(), None, 1.0),
            ExpertMode::Suboptimal => {
                let mut rng = ChaCha8Rng::seed_from_u64(seed ^ 0x005e_ed0f_50b0_u64);
                let noise = ChaCha8Rng::seed_from_u64(rng.random());
                let pace = rng.random_range(0.85..0.97);
                (Quirks::suboptimal(rng), Some(noise), pace)
            }
        };
        let quirks = quirks.with_shown_misses(ChaCha8Rng::seed_from_u64(seed ^ 0x0015_5ed6_7a5b), chance);
        let plan = plan_for(env, quirks).ok_or_else(|| SimError::UnknownTask {
            name: format!("{} (no scripted expert)", env.task().name()),
            known: crate::MOMART_TASKS.join(", "),
        })?;
        let retries = vec![0; plan.skills.len()];
        Ok(Self {
            plan,
            index: 0,
            state: SkillState::default(),
            executor: Executor { grasp: false, pace, tuck_while_driving: mode == ExpertMode::Suboptimal },
            retries,
            noise,
            action_noise: None,
            failure: None,
        })
    }

    /// The same demonstrator with its base and arm commands perturbed by `noise` (if some),
    /// seeded by `seed` (see [`ActionNoise`]).
    pub fn with_action_noise(mut self, noise: Option<ActionNoise>, seed: u64) -> Self {
        self.action_noise = noise.map(|noise| NoiseProcess::new(noise, seed));
        self
    }

    /// The next action.
    pub fn act(&mut self, env: &Env) -> Action {
        self.act_with_intent(env).applied
    }

    /// The next action, and what it was before the execution noise (if any) perturbed it.
    pub fn act_with_intent(&mut self, env: &Env) -> ExpertAction {
        let mut raw = self.next(env);
        let mistake = self.plan.is_mistake(self.index);
        if let Some(rng) = &mut self.noise {
            // Shaky hands: noise on the arm commands, and on the base while it is driven (a
            // joystick let go of reads zero).
            let driving = raw[..2].iter().any(|v| *v != 0.0);
            for v in &mut raw[if driving { 0 } else { 2 }..8] {
                *v += rng.random_range(-0.03..0.03);
            }
        }
        let intended = Action::new(raw).unwrap_or(Action::IDLE);
        let Some(process) = &mut self.action_noise else {
            return ExpertAction { applied: intended, intended: None, mistake };
        };
        process.perturb(&mut raw);
        ExpertAction { applied: Action::new(raw).unwrap_or(Action::IDLE), intended: Some(intended), mistake }
    }

    fn next(&mut self, env: &Env) -> [f32; 10] {
        let idle = crate::servo::action_array([0.0; 2], [0.0; 3], [0.0; 3], self.executor.grasp, false);
        for _ in 0..16 {
            if self.failure.is_some() || self.index >= self.plan.skills.len() {
                return idle;
            }
            let skill = &self.plan.skills[self.index];
            let progress = match skill {
                Skill::Check { condition, what, retry_from, retries } => {
                    if condition(env) {
                        Progress::Done
                    } else if self.retries[self.index] < *retries {
                        self.retries[self.index] += 1;
                        Progress::Jump(*retry_from)
                    } else {
                        Progress::Failed(format!("{what} failed {} times", retries + 1))
                    }
                }
                _ => self.executor.step(skill, &mut self.state, env),
            };
            match progress {
                Progress::Act(action) => return action,
                Progress::Done => {
                    let base = navigation::base_pose2(env);
                    tracing::debug!(
                        step = env.step_count(),
                        skill = self.index,
                        kind = skill.kind(),
                        took = self.state.steps,
                        ?base,
                        "skill done"
                    );
                    self.advance(self.index + 1)
                }
                Progress::Jump(to) => self.advance(to),
                Progress::Failed(why) => {
                    tracing::debug!(step = env.step_count(), skill = self.index, "expert gave up: {why}");
                    self.failure = Some(format!("step {} of the plan: {why}", self.index));
                }
            }
        }
        idle
    }

    fn advance(&mut self, to: usize) {
        self.index = to;
        self.state = SkillState::default();
    }

    /// Whether the plan has run to its end.
    pub fn is_finished(&self) -> bool {
        self.index >= self.plan.skills.len()
    }

    /// Why the expert gave up, if it did.
    pub fn failure(&self) -> Option<&str> {
        self.failure.as_deref()
    }

    /// Which step of its plan it is on, and how many there are.
    pub fn progress(&self) -> (usize, usize) {
        (self.index, self.plan.skills.len())
    }
}

/// One step of a demonstrator.
#[derive(Clone, Debug, PartialEq)]
pub struct ExpertAction {
    /// What the env gets.
    pub applied: Action,
    /// What the demonstrator meant, where [`ActionNoise`] perturbed it into `applied`. The
    /// suboptimal operator's shaky hands are its own behaviour, so they are in both.
    pub intended: Option<Action>,
    /// Whether the step is part of a mistake shown on purpose ([`Expert::with_missed_grasps`]):
    /// not to be imitated. The suboptimal operator's own misses are its behaviour, not marked.
    pub mistake: bool,
}

/// Refuses a chance of a shown missed grasp outside [0, 1].
pub fn check_missed_grasps(chance: f64) -> SimResult<()> {
    if (0.0..=1.0).contains(&chance) {
        Ok(())
    } else {
        Err(SimError::InvalidSetting(format!("the chance of a missed grasp must be in [0, 1], not {chance}")))
    }
}

/// How one expert episode went.
#[derive(Clone, Debug, PartialEq)]
pub struct ExpertEpisode {
    /// Whether the task was solved.
    pub success: bool,
    /// Steps taken.
    pub steps: u32,
    /// Stages reached, in order.
    pub stages: Vec<&'static str>,
    /// Why the expert gave up, if it did.
    pub failure: Option<String>,
}

/// Runs `expert` in `env` from its current reset until the task is solved, the horizon is
/// reached or the plan fails.
pub fn run_expert(env: &mut Env, expert: Expert) -> SimResult<ExpertEpisode> {
    run_expert_observed(env, expert, |_, _, _| Ok::<(), SimError>(()))
}

/// Runs `expert` as [`run_expert`] does, calling `on_step` after every step with the env, the
/// action (applied and intended) and the step's outcome (to record it); an error from `on_step`
/// ends the run.
pub fn run_expert_observed<E: From<SimError>>(
    env: &mut Env,
    mut expert: Expert,
    mut on_step: impl FnMut(&Env, &ExpertAction, &StepOutcome) -> Result<(), E>,
) -> Result<ExpertEpisode, E> {
    let horizon = env.task().horizon();
    let mut stages = Vec::new();
    loop {
        let action = expert.act_with_intent(env);
        let outcome = env.step(&action.applied)?;
        on_step(env, &action, &outcome)?;
        stages.extend(outcome.new_stages.iter().copied());
        if outcome.success || outcome.step >= horizon || expert.failure().is_some() || expert.is_finished() {
            // A finished plan gets a few more steps for things to settle (a dropped bowl to land).
            let mut success = outcome.success;
            let mut steps = outcome.step;
            if !success && expert.is_finished() {
                for _ in 0..20 {
                    let action = expert.act_with_intent(env);
                    let o = env.step(&action.applied)?;
                    on_step(env, &action, &o)?;
                    stages.extend(o.new_stages.iter().copied());
                    steps = o.step;
                    if o.success || o.step >= horizon {
                        success = o.success;
                        break;
                    }
                }
            }
            return Ok(ExpertEpisode { success, steps, stages, failure: expert.failure().map(str::to_owned) });
        }
    }
}
