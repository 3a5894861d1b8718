//! The plans of the scripted experts, one per task, built from [`Skill`]s.
//!
//! Distances below are from the front of a piece of furniture to the base centre ("standoff"),
//! chosen so that the handles, the bowl and the drop points are inside the arm's workspace box.

use std::ops::Range;

use rand::Rng;
use rand_chacha::ChaCha8Rng;
use rapier3d::prelude::*;

use super::grasps::{self, in_front_of};
use super::skill::{GoalFn, PoseFn, Skill};
use crate::env::Env;
use crate::kitchen::{self, names};
use crate::tasks::{TableCleanup, TableSetup, UnloadDishwasher};

/// Where the base waits before driving straight up to a piece of furniture.
const STAGING: f32 = 1.0;
/// Working at the table.
const AT_TABLE: f32 = 0.38;
/// Working at the trash can.
const AT_TRASH_CAN: f32 = 0.45;
/// Working at the sink.
const AT_SINK: f32 = 0.34;
/// Opening the dresser's drawers: far enough that the head camera keeps the staggered handles in
/// view (the arm's target is kept in its field of view).
const AT_DRAWERS: f32 = 0.75;
/// Opening the dishwasher door.
const AT_HANDLES: f32 = 0.65;
/// Pulling out the tray, under the open door.
const AT_TRAY_HANDLE: f32 = 0.58;
/// Reaching into the pulled-out tray.
const AT_TRAY: f32 = 0.66;
/// Reaching into a pulled-out drawer.
const AT_DRAWER: f32 = 0.62;
/// Putting the bowl into the open top drawer.
const AT_OPEN_DRAWER: f32 = 0.78;
/// How far a drawer or the tray is pulled (m, of their 0.36 and 0.38 travel).
const PULL: f32 = 0.33;
/// The door is let go at this angle and drops open by itself.
const DOOR_RELEASE: f32 = 0.5;
/// How far along the rim (m) a grasp shown missed closes: far enough past the wall of the 7.5 cm
/// bowl that the fingers close on nothing (none caught it in 20 episodes, docs/kitchen-and-tasks.md).
const SHOWN_MISS: [f32; 2] = [0.08, 0.1];
/// Steps a grasp shown missed keeps the gripper closing: the fingers are shut by then.
const SHOWN_MISS_CLOSING: u32 = 12;

/// How the plan is perturbed for the suboptimal expert, and the mistakes it shows on purpose.
pub struct Quirks {
    rng: Option<ChaCha8Rng>,
    shown_misses: Option<(ChaCha8Rng, f64)>,
}

impl Quirks {
    /// No quirks: the expert.
    pub fn none() -> Self {
        Self { rng: None, shown_misses: None }
    }

    /// The suboptimal operator's quirks, drawn from `rng`.
    pub fn suboptimal(rng: ChaCha8Rng) -> Self {
        Self { rng: Some(rng), shown_misses: None }
    }

    /// The same quirks, and a grasp of the bowl missed on purpose with probability `chance`
    /// (drawn from `rng`), marked as a mistake in the plan (see [`Plan::is_mistake`]).
    pub fn with_shown_misses(self, rng: ChaCha8Rng, chance: f64) -> Self {
        Self { shown_misses: (chance > 0.0).then_some((rng, chance)), ..self }
    }

    fn chance(&mut self, p: f64) -> bool {
        self.rng.as_mut().is_some_and(|r| r.random_bool(p))
    }

    /// How far along the rim to miss the bowl on purpose this time, if at all.
    fn shown_miss(&mut self) -> Option<f32> {
        let (rng, chance) = self.shown_misses.as_mut()?;
        rng.random_bool(*chance).then(|| rng.random_range(SHOWN_MISS[0]..SHOWN_MISS[1]))
    }

    fn range(&mut self, lo: f32, hi: f32) -> f32 {
        self.rng.as_mut().map_or(0.0, |r| r.random_range(lo..hi))
    }
}

/// A plan under construction.
pub struct Plan {
    /// The skills.
    pub skills: Vec<Skill>,
    /// The skills that make up mistakes shown on purpose: recorded, never taught.
    mistakes: Vec<Range<usize>>,
    quirks: Quirks,
}

impl Plan {
    fn push(&mut self, skill: Skill) -> usize {
        self.skills.push(skill);
        self.skills.len() - 1
    }

    /// Whether skill `index` is part of a mistake shown on purpose, so that what follows it
    /// (the recovery) is seen in the demonstrations; a learner is not to imitate the mistake.
    pub fn is_mistake(&self, index: usize) -> bool {
        self.mistakes.iter().any(|m| m.contains(&index))
    }

    /// Pushes the skills `show` adds as a mistake shown on purpose.
    fn mistake(&mut self, show: impl FnOnce(&mut Self)) {
        let start = self.skills.len();
        show(self);
        self.mistakes.push(start..self.skills.len());
    }

    fn hesitate(&mut self) {
        if self.quirks.chance(0.3) {
            let steps = self.quirks.range(5.0, 20.0) as u32;
            self.push(Skill::Wait { steps });
        }
    }

    fn hand(&mut self, target: PoseFn, tolerance: f32, speed: f32) {
        self.push(Skill::Hand { target, tolerance, speed, patience: 160, required: true });
    }

    /// Lifts the held bowl, upright, to where it is carried: above every counter, close in.
    fn carry(&mut self) {
        self.push(Skill::Hand {
            target: Box::new(|env| {
                let base = *env.world().bodies[env.robot().base].position();
                grasps::hand_for_bowl_at(env, base.transform_point(Vector::new(0.45, 0.0, 1.03)))
            }),
            tolerance: 0.05,
            speed: 0.3,
            patience: 50,
            required: false,
        });
    }

    /// Navigates to the staging pose in front of a landmark, then drives straight up to it.
    fn go_to(&mut self, landmark: &'static str, standoff: f32, lateral: fn(&Env) -> f32) {
        self.hesitate();
        let via = self.quirks.chance(0.3).then(|| [self.quirks.range(-1.8, 1.8), self.quirks.range(0.5, 1.3)]);
        let goal = move |standoff: f32| -> GoalFn {
            Box::new(move |env: &Env| Some(in_front_of(&grasps::landmark(env, landmark)?, standoff, lateral(env))))
        };
        self.push(Skill::Navigate { goal: goal(STAGING), via });
        // An empty hand is raised out of the way of open drawers and doors before driving up.
        self.push(Skill::Hand {
            target: Box::new(|env| {
                if env.controllers().gripper.attached.is_some() {
                    return grasps::hand_moved(env, Vector::ZERO);
                }
                let base = *env.world().bodies[env.robot().base].position();
                let forward = base.rotation * Vector::X;
                Some(Pose::from_parts(
                    base.transform_point(Vector::new(0.35, 0.0, 1.2)),
                    grasps::pointing_down(forward),
                ))
            }),
            tolerance: 0.06,
            speed: 0.3,
            patience: 60,
            required: false,
        });
        self.push(Skill::Approach { goal: goal(standoff), speed: 0.4 });
    }

    /// Drives straight by `distance` (negative: backward), the arm held.
    fn drive(&mut self, distance: f32, speed: f32) {
        self.push(Skill::Drive { distance, speed });
    }

    /// Moves the open hand above the bowl's rim and down onto it, `miss` metres to the side, on
    /// the side of the rim with room for the fingers in `container`.
    fn reach_rim(&mut self, miss: f32, container: Option<&'static str>) {
        self.reach_rim_by(&rim_stages(container), miss, container);
    }

    /// [`Plan::reach_rim`] through the given stages of [`rim_stages`].
    fn reach_rim_by(&mut self, stages: &[(f32, f32, f32)], miss: f32, container: Option<&'static str>) {
        let side = move |env: &Env| grasps::roomier_side(env, container);
        // A deliberate miss need not get all the way: the grasp after it is what counts.
        let required = miss == 0.0;
        for &(above, tolerance, speed) in stages {
            self.push(Skill::Hand {
                target: Box::new(move |env| grasps::bowl_rim(env, above, miss, side(env))),
                tolerance,
                speed,
                patience: if required { 160 } else { 40 },
                required,
            });
        }
    }

    /// Grasps the bowl by its rim and lifts it to the carrying pose, retrying a missed grasp.
    /// `container` is the region it stands in, if its walls are near.
    fn pick_bowl(&mut self, container: Option<&'static str>) {
        self.hesitate();
        if self.quirks.chance(0.3) {
            // The suboptimal operator misses the first grasp now and then: closes beside the rim.
            self.reach_rim(0.07, container);
            self.push(Skill::Grip { close: true, steps: 24 });
            self.push(Skill::Grip { close: false, steps: 8 });
        }
        let retry_from = if let Some(miss) = self.quirks.shown_miss() {
            // The expert shows a missed grasp and its retry: down beside the rim and closing on
            // nothing is the mistake; opening, rising a little and down onto the rim again is
            // what is taught. (Back up high, as any retry goes, would cost 100 steps more.)
            let [high, just_above, onto] = rim_stages(container);
            self.reach_rim_by(&[high, just_above], 0.0, container);
            self.mistake(|plan| {
                plan.reach_rim_by(&[onto], miss, container);
                plan.push(Skill::Grip { close: true, steps: SHOWN_MISS_CLOSING });
            });
            let retry_from = self.push(Skill::Grip { close: false, steps: 20 });
            self.reach_rim_by(&[just_above, onto], 0.0, container);
            retry_from
        } else {
            let retry_from = self.push(Skill::Grip { close: false, steps: 20 });
            self.reach_rim(0.0, container);
            retry_from
        };
        self.push(Skill::Grip { close: true, steps: 24 });
        self.push(Skill::Check {
            condition: Box::new(|env| holds(env, names::BOWL)),
            what: "grasping the bowl",
            retry_from,
            retries: 2,
        });
        self.hand(Box::new(|env| grasps::hand_moved(env, Vector::Z * 0.12)), 0.04, 0.3);
        self.carry();
    }

    /// Puts the held bowl down with its floor at `at`, lets go and tucks the arm.
    fn place_bowl(&mut self, at: fn(&Env) -> Option<Vector>) {
        self.hesitate();
        self.hand(Box::new(move |env| grasps::hand_for_bowl_at(env, at(env)? + Vector::Z * 0.2)), 0.03, 0.3);
        self.hand(Box::new(move |env| grasps::hand_for_bowl_at(env, at(env)? + Vector::Z * 0.012)), 0.012, 0.06);
        self.push(Skill::Grip { close: false, steps: 10 });
        self.hand(Box::new(|env| grasps::hand_moved(env, Vector::Z * 0.15)), 0.05, 0.3);
        self.push(Skill::Tuck);
    }

    /// Grasps a handle and retries a missed grasp.
    fn grasp_handle(&mut self, handle: &'static str, part: &'static str) {
        let retry_from = self.push(Skill::Grip { close: false, steps: 20 });
        // Back out in front of the furniture at the height the hand is at, down in front of the
        // handle, in just above it (clear of the handles above and below), then down onto it.
        self.hand(
            Box::new(move |env| {
                let z = env.world().bodies[env.robot().gripper].translation().z;
                let bar = env.scene().handle(handle)?.world_pose(env.world()).translation.z;
                grasps::handle(env, handle, (z - bar).max(0.06), 0.12)
            }),
            0.04,
            0.3,
        );
        self.hand(Box::new(move |env| grasps::handle(env, handle, 0.06, 0.12)), 0.03, 0.3);
        self.hand(Box::new(move |env| grasps::handle(env, handle, 0.06, 0.0)), 0.02, 0.15);
        self.hand(Box::new(move |env| grasps::handle(env, handle, 0.0, 0.0)), 0.016, 0.08);
        self.push(Skill::Grip { close: true, steps: 24 });
        self.push(Skill::Check {
            condition: Box::new(move |env| holds(env, part)),
            what: "grasping a handle",
            retry_from,
            retries: 2,
        });
    }

    /// Lets go of a handle, lifts the hand off it and backs off a little, so that the arm going
    /// to its default pose does not push the part back.
    fn release_handle(&mut self) {
        self.push(Skill::Grip { close: false, steps: 8 });
        // At the edge of the workspace after a pull the hand may not rise all the way: enough.
        self.push(Skill::Hand {
            target: Box::new(|env| grasps::hand_moved(env, Vector::Z * 0.12)),
            tolerance: 0.03,
            speed: 0.12,
            patience: 20,
            required: false,
        });
        self.drive(-0.12, 0.3);
        self.push(Skill::Tuck);
    }

    /// Pulls a drawer or the tray out by `PULL`, standing at its handle.
    fn pull_out(&mut self, part: &'static str) {
        self.hesitate();
        let handle = handle_name(part);
        self.grasp_handle(handle, part);
        self.drive(-PULL, 0.15);
        self.release_handle();
        if self.quirks.chance(0.25) {
            // The suboptimal operator pushes it back in and opens it again.
            self.drive(0.12, 0.3);
            self.grasp_handle(handle, part);
            self.drive(PULL * 0.8, 0.15);
            self.drive(-PULL * 0.8, 0.15);
            self.release_handle();
        }
    }

    /// Opens the dishwasher door, standing at its handle: pulls it past its tipping point along
    /// its arc, lets go, lifts the hand clear and waits for it to drop open.
    fn open_door(&mut self) {
        self.hesitate();
        self.grasp_handle(handle_name(names::DISHWASHER_DOOR), names::DISHWASHER_DOOR);
        self.push(Skill::Articulate { part: names::DISHWASHER_DOOR, to: DOOR_RELEASE });
        self.push(Skill::Grip { close: false, steps: 6 });
        self.hand(Box::new(|env| grasps::hand_moved(env, Vector::Z * 0.35)), 0.06, 0.3);
        self.push(Skill::WaitUntil {
            condition: Box::new(|env| {
                env.scene().articulation(names::DISHWASHER_DOOR).is_some_and(|a| a.open_fraction(env.world()) > 0.97)
            }),
            steps: 80,
        });
        self.push(Skill::Tuck);
    }

    /// Holds the bowl over the trash can, tips it until the trash falls out, and rights it.
    fn empty_trash(&mut self) {
        self.hesitate();
        self.hand(Box::new(|env| pouring(env, 0.0)), 0.03, 0.3);
        // Roll about the base's forward axis through the hand on the bowl's left rim: the right rim
        // goes down, and the trash drops out over the can, clear of the gripper.
        for angle in [0.8, 1.6, 2.0] {
            self.push(Skill::Hand {
                target: Box::new(move |env| pouring(env, angle)),
                tolerance: 0.05,
                speed: 0.12,
                patience: 30,
                required: false,
            });
        }
        self.push(Skill::WaitUntil {
            condition: Box::new(|env| {
                env.scene().region(names::TRASH_CAN_INSIDE).is_some_and(|r| {
                    env.scene()
                        .body(names::TRASH)
                        .is_some_and(|t| r.contains(env.world(), env.world().bodies[t].translation()))
                })
            }),
            steps: 40,
        });
        // Empty, the bowl may swing: the arm's default pose untangles the roll, then the bowl is
        // carried upright again.
        self.push(Skill::Tuck);
        self.carry();
    }
}

/// The hand holding the bowl over the trash can, rolled by `angle` from upright about the base's
/// forward axis.
fn pouring(env: &Env, angle: f32) -> Option<Pose> {
    let can = grasps::object(env, names::TRASH_CAN)?.translation;
    let base = *env.world().bodies[env.robot().base].position();
    let toward = Vector::new(base.translation.x - can.x, base.translation.y - can.y, 0.0).normalize_or_zero();
    let floor = can + toward * 0.1 + Vector::Z * (kitchen::TRASH_CAN[1] + 0.14);
    let upright = grasps::hand_for_bowl_at(env, floor)?;
    let roll = Rotation::from_axis_angle(base.rotation * Vector::X, angle);
    Some(Pose::from_parts(upright.translation, roll * upright.rotation))
}

const TRAY_INSIDE: &str = "dishwasher_tray_inside";

fn drawer_inside(drawer: &str) -> &'static str {
    match drawer {
        names::DRAWER_TOP => "dresser_drawer_top_inside",
        names::DRAWER_MIDDLE => "dresser_drawer_middle_inside",
        _ => "dresser_drawer_bottom_inside",
    }
}

fn handle_name(part: &'static str) -> &'static str {
    match part {
        names::DISHWASHER_DOOR => "dishwasher_door_handle",
        names::DISHWASHER_TRAY => "dishwasher_tray_handle",
        names::DRAWER_TOP => "dresser_drawer_top_handle",
        names::DRAWER_MIDDLE => "dresser_drawer_middle_handle",
        _ => "dresser_drawer_bottom_handle",
    }
}

/// The stages of reaching the bowl's rim in `container` (height above it, tolerance, speed):
/// straight down from high above, so that the hand does not land on the drawer over the bowl's,
/// then from just above, then onto it.
fn rim_stages(container: Option<&'static str>) -> [(f32, f32, f32); 3] {
    let high = if container.is_some() { 0.3 } else { 0.12 };
    [(high, 0.04, 0.3), (0.12, 0.03, 0.3), (0.0, 0.01, 0.08)]
}

fn holds(env: &Env, name: &str) -> bool {
    env.controllers().gripper.attached.map(|a| a.object) == env.scene().body(name)
}

fn centred(_: &Env) -> f32 {
    0.0
}

fn bowl_from_table(env: &Env) -> f32 {
    grasps::lateral_of_bowl(env, names::TABLE).unwrap_or(0.0)
}

fn bowl_from_dishwasher(env: &Env) -> f32 {
    grasps::lateral_of_bowl(env, names::DISHWASHER).unwrap_or(0.0)
}

fn bowl_from_dresser(env: &Env) -> f32 {
    grasps::lateral_of_bowl(env, names::DRESSER).unwrap_or(0.0)
}

/// The spot on the table where the setup tasks put the bowl: in front of the robot, 0.2 m in from
/// the edge.
fn table_spot(env: &Env) -> Option<Vector> {
    let edge = grasps::landmark(env, names::TABLE)?;
    let base = env.world().bodies[env.robot().base].translation();
    let along = (base - edge.translation).dot(edge.rotation * Vector::Y);
    let p = edge.translation + edge.rotation * Vector::new(-0.2, along, 0.0);
    Some(Vector::new(p.x, p.y, kitchen::TABLE_HEIGHT + 0.001))
}

fn tray_spot(env: &Env) -> Option<Vector> {
    grasps::region_floor(env, &names::inside_of(names::DISHWASHER_TRAY), 0.1, 0.0)
}

fn top_drawer_spot(env: &Env) -> Option<Vector> {
    grasps::region_floor(env, &names::inside_of(names::DRAWER_TOP), 0.1, 0.0)
}

/// Above the basin, on the robot's side of its middle, or `short` metres nearer the robot.
fn sink_drop(env: &Env, short: f32) -> Option<Vector> {
    let basin = env.scene().region(names::SINK_BASIN)?.world_pose(env.world());
    let toward_robot = basin.rotation * Vector::X;
    Some(basin.translation + toward_robot * (0.07 + short) + Vector::Z * 0.2)
}

/// Opens the dishwasher and pulls out its tray, starting anywhere.
fn open_dishwasher(plan: &mut Plan) {
    plan.go_to(names::DISHWASHER, AT_HANDLES, centred);
    plan.open_door();
    // Under the open door, closer to the tray.
    plan.drive(AT_HANDLES - AT_TRAY_HANDLE, 0.2);
    plan.pull_out(names::DISHWASHER_TRAY);
}

/// The plan for the env's task, from its state at reset.
pub fn plan_for(env: &Env, quirks: Quirks) -> Option<Plan> {
    let mut plan = Plan { skills: Vec::new(), mistakes: Vec::new(), quirks };
    plan.push(Skill::Tuck);
    match env.task().name() {
        TableCleanup::TO_SINK | TableCleanup::TO_DISHWASHER => {
            let to_dishwasher = env.task().name() == TableCleanup::TO_DISHWASHER;
            if to_dishwasher {
                // One hand: open the dishwasher before fetching the bowl.
                open_dishwasher(&mut plan);
            }
            plan.go_to(names::TABLE, AT_TABLE, bowl_from_table);
            plan.pick_bowl(None);
            plan.go_to(names::TRASH_CAN, AT_TRASH_CAN, centred);
            plan.empty_trash();
            if to_dishwasher {
                plan.go_to(names::DISHWASHER, AT_TRAY + 0.04, centred);
                plan.place_bowl(tray_spot);
            } else {
                plan.go_to(names::SINK, AT_SINK, centred);
                // The suboptimal operator now and then lets go too soon, short of the basin.
                let short = if plan.quirks.chance(0.2) { plan.quirks.range(0.15, 0.25) } else { 0.0 };
                plan.hand(Box::new(move |env| grasps::hand_for_bowl_at(env, sink_drop(env, short)?)), 0.04, 0.3);
                plan.push(Skill::Grip { close: false, steps: 20 });
                plan.hand(Box::new(|env| grasps::hand_moved(env, Vector::Z * 0.1)), 0.05, 0.3);
                plan.push(Skill::Tuck);
            }
        }
        TableSetup::FROM_DISHWASHER => {
            open_dishwasher(&mut plan);
            plan.go_to(names::DISHWASHER, AT_TRAY, bowl_from_dishwasher);
            plan.pick_bowl(Some(TRAY_INSIDE));
            plan.drive(-0.35, 0.25);
            plan.go_to(names::TABLE, AT_TABLE, centred);
            plan.place_bowl(table_spot);
        }
        TableSetup::FROM_DRESSER => {
            plan.go_to(names::DRESSER, AT_DRAWERS, centred);
            let bowl = grasps::object(env, names::BOWL)?.translation;
            // Searched from the bottom up, each drawer left open: an open drawer is then never
            // under another open one, so the next handle and the bowl stay reachable from above.
            for (drawer, _) in kitchen::DRAWERS.iter().rev() {
                let holds_bowl = env.scene().region(&names::inside_of(drawer))?.contains(env.world(), bowl);
                plan.pull_out(drawer);
                if holds_bowl {
                    plan.go_to(names::DRESSER, AT_DRAWER, bowl_from_dresser);
                    plan.pick_bowl(Some(drawer_inside(drawer)));
                    plan.drive(-0.35, 0.25);
                    break;
                }
                plan.go_to(names::DRESSER, AT_DRAWERS, centred);
            }
            plan.go_to(names::TABLE, AT_TABLE, centred);
            plan.place_bowl(table_spot);
        }
        UnloadDishwasher::NAME => {
            plan.go_to(names::DRESSER, AT_DRAWERS, centred);
            plan.pull_out(names::DRAWER_TOP);
            plan.go_to(names::DISHWASHER, AT_TRAY, bowl_from_dishwasher);
            plan.pick_bowl(Some(TRAY_INSIDE));
            plan.drive(-0.35, 0.25);
            // Not too close: the arm carrying the bowl would push the open drawer shut.
            plan.go_to(names::DRESSER, AT_OPEN_DRAWER, centred);
            plan.place_bowl(top_drawer_spot);
        }
        _ => return None,
    }
    Some(plan)
}
