//! Base navigation for the scripted experts: an occupancy grid of the floor from the scene's
//! colliders, A* over it (the `pathfinding` crate), and a path follower that outputs the 10-D
//! action's base command.

use pathfinding::prelude::astar;
use rapier3d::prelude::*;

use crate::env::Env;
use crate::kitchen::names;

/// Grid cell size (m).
const CELL: f32 = 0.05;
/// Clearance from obstacles low enough to hit the base (m): its radius plus a margin.
const LOW_CLEARANCE: f32 = 0.36;
/// Clearance from overhangs above the base (a table top, an open door): the torso column's
/// reach from the base centre plus a margin.
const HIGH_CLEARANCE: f32 = 0.27;
/// Top of the base (m): obstacles starting below it are low.
const BASE_TOP: f32 = 0.36;

/// A base pose on the floor: x, y and yaw.
pub type Pose2 = [f32; 3];

/// Which floor cells the base centre may occupy.
pub struct OccupancyGrid {
    origin: [f32; 2],
    size: [usize; 2],
    blocked: Vec<bool>,
}

impl OccupancyGrid {
    /// The grid of the env's scene now, ignoring the named movable objects (the bowl, the trash)
    /// and whatever the gripper holds.
    pub fn of(env: &Env) -> Self {
        let world = env.world();
        let scene = env.scene();
        let ignored: Vec<RigidBodyHandle> = [names::FLOOR, names::BOWL, names::TRASH]
            .iter()
            .filter_map(|n| scene.body(n))
            .chain(env.controllers().gripper.attached.map(|a| a.object))
            .collect();
        let (min, max) = ([-3.2f32, -2.7f32], [3.2f32, 2.7f32]);
        let size = [((max[0] - min[0]) / CELL) as usize, ((max[1] - min[1]) / CELL) as usize];
        let mut grid = Self { origin: min, size, blocked: vec![false; size[0] * size[1]] };
        for object in &scene.objects {
            if ignored.contains(&object.body) {
                continue;
            }
            for &collider in world.bodies[object.body].colliders() {
                let aabb = world.colliders[collider].compute_aabb();
                if aabb.mins.z > 1.8 || aabb.maxs.z < 0.01 {
                    continue;
                }
                let clearance = if aabb.mins.z < BASE_TOP { LOW_CLEARANCE } else { HIGH_CLEARANCE };
                grid.block_rect([aabb.mins.x, aabb.mins.y], [aabb.maxs.x, aabb.maxs.y], clearance);
            }
        }
        grid
    }

    fn block_rect(&mut self, min: [f32; 2], max: [f32; 2], clearance: f32) {
        let lo = self.cell_of([min[0] - clearance, min[1] - clearance]);
        let hi = self.cell_of([max[0] + clearance, max[1] + clearance]);
        for i in lo.0..=hi.0 {
            for j in lo.1..=hi.1 {
                let [x, y] = self.centre((i, j));
                let dx = (min[0] - x).max(x - max[0]).max(0.0);
                let dy = (min[1] - y).max(y - max[1]).max(0.0);
                if dx * dx + dy * dy < clearance * clearance {
                    self.blocked[j * self.size[0] + i] = true;
                }
            }
        }
    }

    fn cell_of(&self, p: [f32; 2]) -> (usize, usize) {
        let i = ((p[0] - self.origin[0]) / CELL).floor().clamp(0.0, (self.size[0] - 1) as f32) as usize;
        let j = ((p[1] - self.origin[1]) / CELL).floor().clamp(0.0, (self.size[1] - 1) as f32) as usize;
        (i, j)
    }

    fn centre(&self, (i, j): (usize, usize)) -> [f32; 2] {
        [self.origin[0] + (i as f32 + 0.5) * CELL, self.origin[1] + (j as f32 + 0.5) * CELL]
    }

    /// Whether the base centre may stand at `p`.
    pub fn is_free(&self, p: [f32; 2]) -> bool {
        let (i, j) = self.cell_of(p);
        !self.blocked[j * self.size[0] + i]
    }

    fn free_near(&self, p: [f32; 2]) -> Option<(usize, usize)> {
        let c = self.cell_of(p);
        (0..40).find_map(|r: i64| {
            let mut best: Option<((usize, usize), i64)> = None;
            for di in -r..=r {
                for dj in -r..=r {
                    if di.abs().max(dj.abs()) != r {
                        continue;
                    }
                    let (i, j) = (c.0 as i64 + di, c.1 as i64 + dj);
                    if i < 0 || j < 0 || i >= self.size[0] as i64 || j >= self.size[1] as i64 {
                        continue;
                    }
                    let cell = (i as usize, j as usize);
                    let d = di * di + dj * dj;
                    if !self.blocked[cell.1 * self.size[0] + cell.0] && best.is_none_or(|(_, b)| d < b) {
                        best = Some((cell, d));
                    }
                }
            }
            best.map(|(cell, _)| cell)
        })
    }

    /// A collision-free path of floor points from `from` to `to`, both included. Where either end
    /// lies too close to furniture (a work pose usually does), the path leaves or joins the free
    /// space by a straight segment to the nearest free cell.
    pub fn plan(&self, from: [f32; 2], to: [f32; 2]) -> Option<Vec<[f32; 2]>> {
        let start = self.free_near(from)?;
        let goal = self.free_near(to)?;
        let (w, h) = (self.size[0] as i64, self.size[1] as i64);
        let (cells, _) = astar(
            &start,
            |&(i, j)| {
                let mut next = Vec::with_capacity(8);
                for (di, dj, cost) in [
                    (1, 0, 10),
                    (-1, 0, 10),
                    (0, 1, 10),
                    (0, -1, 10),
                    (1, 1, 14),
                    (1, -1, 14),
                    (-1, 1, 14),
                    (-1, -1, 14),
                ] {
                    let (ni, nj) = (i as i64 + di, j as i64 + dj);
                    if ni >= 0 && nj >= 0 && ni < w && nj < h && !self.blocked[nj as usize * self.size[0] + ni as usize]
                    {
                        next.push(((ni as usize, nj as usize), cost));
                    }
                }
                next
            },
            |&(i, j)| {
                let (di, dj) = ((i as i64 - goal.0 as i64).abs(), (j as i64 - goal.1 as i64).abs());
                (10 * di.max(dj) + 4 * di.min(dj)) as u32
            },
            |&c| c == goal,
        )?;
        let centres: Vec<[f32; 2]> = cells.iter().map(|&c| self.centre(c)).collect();
        let mut path = vec![from];
        path.extend(simplify(self, &centres));
        path.push(to);
        Some(path)
    }
}

/// Drops the waypoints of a path of free cells that a straight, free line can skip.
fn simplify(grid: &OccupancyGrid, path: &[[f32; 2]]) -> Vec<[f32; 2]> {
    let line_free = |a: [f32; 2], b: [f32; 2]| {
        let n = ((b[0] - a[0]).hypot(b[1] - a[1]) / (CELL * 0.5)).ceil().max(1.0) as usize;
        (1..n).all(|k| {
            let t = k as f32 / n as f32;
            grid.is_free([a[0] + (b[0] - a[0]) * t, a[1] + (b[1] - a[1]) * t])
        })
    };
    let mut out = vec![path[0]];
    let mut i = 0;
    while i + 1 < path.len() {
        let mut j = path.len() - 1;
        while j > i + 1 && !line_free(path[i], path[j]) {
            j -= 1;
        }
        out.push(path[j]);
        i = j;
    }
    out
}

/// The base's pose on the floor.
pub fn base_pose2(env: &Env) -> Pose2 {
    let p = env.world().bodies[env.robot().base].position();
    let forward = p.rotation * Vector::X;
    [p.translation.x, p.translation.y, forward.y.atan2(forward.x)]
}

/// An angle wrapped to (-pi, pi].
pub fn wrap(a: f32) -> f32 {
    let t = std::f32::consts::TAU;
    let a = a.rem_euclid(t);
    if a > std::f32::consts::PI { a - t } else { a }
}

/// Settings of the path follower.
#[derive(Clone, Copy, Debug)]
pub struct Driving {
    /// Cruise speed (m/s).
    pub speed: f32,
    /// Turn rate limit (rad/s).
    pub turn_rate: f32,
    /// How close to the goal counts as there.
    pub stop: StopTolerance,
}

/// How close to a goal pose counts as there.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct StopTolerance {
    /// Distance from its point (m).
    pub position: f32,
    /// Difference from its yaw (rad).
    pub yaw: f32,
}

/// Where a pose is only a place to set off from (the staging pose in front of a landmark), a
/// coarse stop: a cloned policy that must stop within a few centimetres dithers between the
/// expert's small corrections (forward, reverse, turn) instead of stopping.
pub const COARSE_STOP: StopTolerance = StopTolerance { position: 0.08, yaw: 0.05 };
/// Where the pose itself matters (the standoff a hand works from).
pub const FINE_STOP: StopTolerance = StopTolerance { position: 0.03, yaw: 0.025 };

/// The base command `(v, w)` in m/s and rad/s that follows `path` from `pose`, heading for
/// waypoint `next` (advanced as waypoints are reached); `None` once the last point is reached and
/// the base has turned to `final_yaw`.
pub fn follow(
    path: &[[f32; 2]],
    next: &mut usize,
    pose: Pose2,
    final_yaw: f32,
    driving: Driving,
    reverse: bool,
) -> Option<[f32; 2]> {
    const LOOKAHEAD: f32 = 0.3;
    let [x, y, yaw] = pose;
    let goal = path[path.len() - 1];
    let to_goal = (goal[0] - x).hypot(goal[1] - y);
    if to_goal < driving.stop.position {
        let e = wrap(final_yaw - yaw);
        if e.abs() < driving.stop.yaw {
            return None;
        }
        return Some([0.0, (2.5 * e).clamp(-driving.turn_rate, driving.turn_rate)]);
    }
    while *next + 1 < path.len() && dist(path[*next], [x, y]) < LOOKAHEAD {
        *next += 1;
    }
    let target = path[(*next).min(path.len() - 1)];
    let mut heading = (target[1] - y).atan2(target[0] - x);
    // A goal a few centimetres behind is backed into, not turned around for.
    let reverse = reverse || (to_goal < 0.25 && wrap(heading - yaw).abs() > std::f32::consts::FRAC_PI_2);
    if reverse {
        heading = wrap(heading + std::f32::consts::PI);
    }
    let e = wrap(heading - yaw);
    let w = (2.5 * e).clamp(-driving.turn_rate, driving.turn_rate);
    if e.abs() > 0.9 {
        return Some([0.0, w]);
    }
    // Slow down to stop at the goal within the base's deceleration, and in tight turns.
    let v = driving.speed.min((2.0 * 0.65 * to_goal).sqrt()).min(0.15 + 2.0 * to_goal) * e.cos().powi(2);
    Some([if reverse { -v } else { v }, w])
}

fn dist(a: [f32; 2], b: [f32; 2]) -> f32 {
    (a[0] - b[0]).hypot(a[1] - b[1])
}
