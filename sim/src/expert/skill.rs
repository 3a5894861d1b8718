//! The steps a scripted expert's plan is made of, and how each turns into 10-D actions.

use rapier3d::prelude::*;

use super::navigation::{COARSE_STOP, Driving, FINE_STOP, OccupancyGrid, Pose2, StopTolerance, base_pose2, follow};
use crate::env::Env;
use crate::servo::{action_array, arm_deltas_toward};

/// A world pose computed from the state when a skill starts.
pub type PoseFn = Box<dyn Fn(&Env) -> Option<Pose> + Send>;
/// A floor pose computed from the state when a skill starts.
pub type GoalFn = Box<dyn Fn(&Env) -> Option<Pose2> + Send>;
/// A condition on the state.
pub type Condition = Box<dyn Fn(&Env) -> bool + Send>;

/// One step of a plan.
pub enum Skill {
    /// Move the arm to its default pose.
    Tuck,
    /// Drive over the occupancy grid to a floor pose, tucking the arm unless it holds something.
    Navigate {
        /// Where to.
        goal: GoalFn,
        /// A waypoint to pass on the way (the suboptimal expert's detours).
        via: Option<[f32; 2]>,
    },
    /// Drive in a straight line (forward or backward) to a floor pose, holding the arm still.
    Approach {
        /// Where to.
        goal: GoalFn,
        /// Speed (m/s).
        speed: f32,
    },
    /// Drive straight along the current heading by `distance` (negative: backward), holding the
    /// heading and the arm: how a drawer or tray is pulled and pushed.
    Drive {
        /// Distance (m).
        distance: f32,
        /// Speed (m/s).
        speed: f32,
    },
    /// Move the hand (`gripper_link`) to a world pose, the base still.
    Hand {
        /// The pose.
        target: PoseFn,
        /// Position tolerance (m).
        tolerance: f32,
        /// Fraction of the per-step arm limits to move by.
        speed: f32,
        /// Steps after which to give up: fail if `required`, else go on.
        patience: u32,
        /// Whether not getting there is a failure.
        required: bool,
    },
    /// With the gripper holding an articulated part, move the hand so that the part opens to
    /// `to` (rad or m).
    Articulate {
        /// The part's name.
        part: &'static str,
        /// Target opening.
        to: f32,
    },
    /// Close or open the gripper, then wait.
    Grip {
        /// Close.
        close: bool,
        /// Steps to wait.
        steps: u32,
    },
    /// Do nothing for some steps.
    Wait {
        /// Steps.
        steps: u32,
    },
    /// Wait until a condition holds.
    WaitUntil {
        /// The condition.
        condition: Condition,
        /// At most this many steps, then fail.
        steps: u32,
    },
    /// Continue if a condition holds; otherwise go back to step `retry_from` of the plan, at most
    /// `retries` times.
    Check {
        /// The condition.
        condition: Condition,
        /// What the check is about, for the failure message.
        what: &'static str,
        /// Plan index to go back to.
        retry_from: usize,
        /// Retries allowed.
        retries: u32,
    },
}

impl Skill {
    /// The skill's kind, for logs.
    pub fn kind(&self) -> &'static str {
        match self {
            Skill::Tuck => "tuck",
            Skill::Navigate { .. } => "navigate",
            Skill::Approach { .. } => "approach",
            Skill::Drive { .. } => "drive",
            Skill::Hand { .. } => "hand",
            Skill::Articulate { .. } => "articulate",
            Skill::Grip { close: true, .. } => "close",
            Skill::Grip { close: false, .. } => "open",
            Skill::Wait { .. } => "wait",
            Skill::WaitUntil { .. } => "wait-until",
            Skill::Check { .. } => "check",
        }
    }
}

/// What a skill does this step.
pub enum Progress {
    /// Send this action.
    Act([f32; 10]),
    /// Finished: go on with the next skill.
    Done,
    /// Go to this plan index.
    Jump(usize),
    /// Gave up.
    Failed(String),
}

/// The live state of the skill being executed.
#[derive(Default)]
pub struct SkillState {
    /// Steps spent in it.
    pub steps: u32,
    path: Option<(Vec<[f32; 2]>, f32, bool)>,
    waypoint: usize,
    pose: Option<Pose>,
}

/// Expert-wide state shared by all skills.
pub struct Executor {
    /// Whether the gripper is commanded closed.
    pub grasp: bool,
    /// Scale on base and arm speeds (the suboptimal expert is slower).
    pub pace: f32,
    /// Keep the arm reset through every drive, as the paper's new operators hold the button
    /// while they drive; the tuck before a drive then stops as soon as the arm is roughly home.
    /// The expert tucks fully once and then lets go: a reset held through a drive labels the
    /// tucked arm "reset" for hundreds of steps and "reach" at the next pose, which a cloned
    /// policy cannot tell apart (it sampled the reset at staging and never reached).
    pub tuck_while_driving: bool,
}

impl Executor {
    fn action(&self, base: [f32; 2], dp: [f32; 3], dr: [f32; 3], reset: bool, env: &Env) -> [f32; 10] {
        let limits = env.config().base;
        action_array([base[0] / limits.max_linear, base[1] / limits.max_angular], dp, dr, self.grasp, reset)
    }

    fn hold(&self, env: &Env) -> [f32; 10] {
        self.action([0.0; 2], [0.0; 3], [0.0; 3], false, env)
    }

    /// Advances `skill` by one step.
    pub fn step(&mut self, skill: &Skill, state: &mut SkillState, env: &Env) -> Progress {
        state.steps += 1;
        let timeout = |limit: u32, what: &str| {
            (state.steps > limit).then(|| Progress::Failed(format!("{what} did not finish in {limit} steps")))
        };
        match skill {
            Skill::Tuck => {
                // Near enough where navigation keeps resetting the arm while it drives; else all
                // the way, to the controller's own tolerance.
                let tolerance = if self.tuck_while_driving { 0.15 } else { env.config().arm.reset_tolerance };
                if state.steps > 1 && near_default_pose(env, tolerance) {
                    return Progress::Done;
                }
                if let Some(f) = timeout(100, "tucking the arm") {
                    return f;
                }
                Progress::Act(self.action([0.0; 2], [0.0; 3], [0.0; 3], true, env))
            }
            Skill::Navigate { goal, via } => {
                if state.path.is_none() {
                    let Some(goal) = goal(env) else { return Progress::Failed("no navigation goal".into()) };
                    let grid = OccupancyGrid::of(env);
                    let start = base_pose2(env);
                    let to = [goal[0], goal[1]];
                    let path = match via {
                        Some(v) if grid.is_free(*v) => grid.plan([start[0], start[1]], *v).and_then(|a| {
                            grid.plan(*v, to).map(|b| a.into_iter().chain(b.into_iter().skip(1)).collect())
                        }),
                        _ => grid.plan([start[0], start[1]], to),
                    };
                    let Some(path) = path else {
                        return Progress::Failed(format!("no path from {start:?} to {goal:?}"));
                    };
                    state.path = Some((path, goal[2], false));
                }
                if let Some(f) = timeout(900, "navigating") {
                    return f;
                }
                let holding = env.controllers().gripper.attached.is_some();
                self.drive(state, env, 1.0, COARSE_STOP, self.tuck_while_driving && !holding)
            }
            Skill::Approach { goal, speed } => {
                if state.path.is_none() {
                    let Some(goal) = goal(env) else { return Progress::Failed("no approach goal".into()) };
                    let start = base_pose2(env);
                    let heading = Vector::new(start[2].cos(), start[2].sin(), 0.0);
                    let reverse = heading.dot(Vector::new(goal[0] - start[0], goal[1] - start[1], 0.0)) < 0.0;
                    state.path = Some((vec![[start[0], start[1]], [goal[0], goal[1]]], goal[2], reverse));
                }
                if let Some(f) = timeout(300, "approaching") {
                    return f;
                }
                self.drive(state, env, *speed, FINE_STOP, false)
            }
            Skill::Drive { distance, speed } => {
                let [x, y, yaw] = base_pose2(env);
                if state.path.is_none() {
                    state.path = Some((vec![[x, y]], yaw, *distance < 0.0));
                }
                let Some((start, heading, _)) = &state.path else { return Progress::Done };
                let along = (x - start[0][0]) * heading.cos() + (y - start[0][1]) * heading.sin();
                let left = distance - along;
                if left.abs() < 0.01 || left.signum() != distance.signum() {
                    return Progress::Done;
                }
                if let Some(f) = timeout(200, "driving straight") {
                    return f;
                }
                let v = left.signum() * (speed * self.pace).min(0.1 + 1.5 * left.abs());
                let w = 2.0 * super::navigation::wrap(heading - yaw);
                Progress::Act(self.action([v, w], [0.0; 3], [0.0; 3], false, env))
            }
            Skill::Hand { target, tolerance, speed, patience, required } => {
                if state.pose.is_none() {
                    let Some(pose) = target(env) else { return Progress::Failed("no hand target".into()) };
                    state.pose = Some(pose);
                }
                let target = state.pose.unwrap_or(Pose::IDENTITY);
                let hand = *env.world().bodies[env.robot().gripper].position();
                let error = (hand.translation - target.translation).length();
                let angle = (hand.rotation * target.rotation.inverse()).to_scaled_axis().length();
                if error < *tolerance && angle < 0.06 {
                    return Progress::Done;
                }
                if state.steps > *patience {
                    // Close enough after trying is left to the checks that follow (a grasp that
                    // missed is retried).
                    if !required || (error < 2.5 * tolerance && angle < 0.15) {
                        return Progress::Done;
                    }
                    return Progress::Failed(format!(
                        "reaching did not finish in {patience} steps (still {error:.3} m, {angle:.2} rad off; hand {:?}, target {:?})",
                        base_frame(env, hand.translation),
                        base_frame(env, target.translation)
                    ));
                }
                self.reach(env, &target, *speed)
            }
            Skill::Articulate { part, to } => {
                let Some(a) = env.scene().articulation(part) else {
                    return Progress::Failed(format!("no part {part}"));
                };
                let q = a.opening(env.world());
                if q >= *to {
                    return Progress::Done;
                }
                if let Some(f) = timeout(200, &format!("opening {part} (at {q:.2})")) {
                    return f;
                }
                let world = env.world();
                let parent = *world.bodies[a.parent].position();
                let child = *world.bodies[a.child].position();
                let hand_in_part = child.inverse() * world.bodies[env.robot().gripper].position();
                let step = 0.1 * (a.range[1] - a.range[0]);
                let desired = parent * a.pose_at((q + step).min(*to + 0.05)) * hand_in_part;
                self.reach(env, &desired, 0.12 * self.pace)
            }
            Skill::Grip { close, steps } => {
                self.grasp = *close;
                // Closing is done once something is held (a check after it tells what), opening once
                // the fingers are apart.
                let holding = *close && env.controllers().gripper.attached.is_some();
                let open = !*close && fingers_open(env);
                if state.steps > *steps || (holding && state.steps > 2) || (open && state.steps > 1) {
                    return Progress::Done;
                }
                Progress::Act(self.hold(env))
            }
            Skill::Wait { steps } => {
                if state.steps > *steps {
                    return Progress::Done;
                }
                Progress::Act(self.hold(env))
            }
            Skill::WaitUntil { condition, steps } => {
                if condition(env) {
                    return Progress::Done;
                }
                if let Some(f) = timeout(*steps, "waiting") {
                    return f;
                }
                Progress::Act(self.hold(env))
            }
            Skill::Check { .. } => unreachable!("checks are handled by the plan"),
        }
    }

    fn reach(&self, env: &Env, target: &Pose, speed: f32) -> Progress {
        let base = *env.world().bodies[env.robot().base].position();
        // Steer the arm controller's target, not the lagging hand: the target then stops where
        // it should, instead of overshooting by the lag.
        let current = env.controllers().arm.target_or_hand(env.robot(), env.world());
        let (dp, dr) = arm_deltas_toward(&env.config().arm, &current, &(base.inverse() * target), speed * self.pace);
        Progress::Act(self.action([0.0; 2], dp, dr, false, env))
    }

    fn drive(&self, state: &mut SkillState, env: &Env, speed: f32, stop: StopTolerance, tuck: bool) -> Progress {
        let Some((path, yaw, reverse)) = &state.path else { return Progress::Done };
        let driving = Driving { speed: speed * self.pace, turn_rate: 1.5 * self.pace.max(0.5), stop };
        match follow(path, &mut state.waypoint, base_pose2(env), *yaw, driving, *reverse) {
            None if env.world().bodies[env.robot().base].linvel().length() < 0.05 => Progress::Done,
            None => Progress::Act(self.hold(env)),
            Some(base) => Progress::Act(self.action(base, [0.0; 3], [0.0; 3], tuck, env)),
        }
    }
}

fn base_frame(env: &Env, p: Vector) -> [f32; 3] {
    let q = env.world().bodies[env.robot().base].position().inverse_transform_point(p);
    [(q.x * 100.0).round() / 100.0, (q.y * 100.0).round() / 100.0, (q.z * 100.0).round() / 100.0]
}

/// Whether every arm joint is within `tolerance` (rad or m) of the default pose.
fn near_default_pose(env: &Env, tolerance: f32) -> bool {
    let multibody = crate::controllers::robot_multibody(env.world(), env.robot());
    env.robot()
        .ik_joints()
        .zip(env.config().arm.default_pose)
        .all(|(j, q)| (crate::controllers::joint_position(multibody, j) - q).abs() <= tolerance)
}

/// Whether both fingers are (nearly) fully open.
fn fingers_open(env: &Env) -> bool {
    crate::controllers::GripperController::finger_openings(env.robot(), env.world()).iter().all(|f| *f > 0.045)
}
