//! Predicates the kitchen tasks judge their stages by, from privileged simulator state.

use rapier3d::prelude::*;

use super::TaskContext;
use crate::kitchen::names;

/// An articulation counts as open past this fraction of its range.
pub const OPEN_FRACTION: f32 = 0.8;
/// A placed object moving slower than this (m/s) is at rest.
const AT_REST_SPEED: f32 = 0.25;

impl TaskContext<'_> {
    /// A named object's position.
    pub fn position(&self, object: &str) -> Option<Vector> {
        self.scene.body(object).map(|b| self.world.bodies[b].translation())
    }

    /// Whether the gripper holds the named object.
    pub fn holds(&self, object: &str) -> bool {
        self.held.is_some() && self.held == self.scene.body(object)
    }

    /// Whether the named object's origin lies in the named region.
    pub fn is_in(&self, object: &str, region: &str) -> bool {
        match (self.position(object), self.scene.region(region)) {
            (Some(p), Some(r)) => r.contains(self.world, p),
            _ => false,
        }
    }

    /// Whether the named object was put down in the region: inside it, let go of, upright and at
    /// rest.
    pub fn placed_in(&self, object: &str, region: &str) -> bool {
        let Some(body) = self.scene.body(object) else { return false };
        let b = &self.world.bodies[body];
        let upright = (b.position().rotation * Vector::Z).z > 0.8;
        self.is_in(object, region) && !self.holds(object) && upright && b.linvel().length() < AT_REST_SPEED
    }

    /// Whether the named articulation is open past [`OPEN_FRACTION`].
    pub fn is_open(&self, articulation: &str) -> bool {
        self.scene.articulation(articulation).is_some_and(|a| a.open_fraction(self.world) > OPEN_FRACTION)
    }

    /// Whether the bowl is held.
    pub fn bowl_grasped(&self) -> bool {
        self.holds(names::BOWL)
    }

    /// Whether the trash lies in the trash can (not merely falling through it).
    pub fn trash_emptied(&self) -> bool {
        let resting =
            self.scene.body(names::TRASH).is_some_and(|t| self.world.bodies[t].linvel().length() < AT_REST_SPEED);
        resting && self.is_in(names::TRASH, names::TRASH_CAN_INSIDE)
    }
}
