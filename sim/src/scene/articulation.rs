//! A part that moves along one joint relative to its furniture: a drawer, a door, a tray.

use rapier3d::prelude::*;

/// How an articulated part moves.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ArticulationKind {
    /// Slides along an axis (drawers, trays); opening in metres.
    Prismatic,
    /// Turns about an axis through an anchor (doors); opening in radians.
    Revolute,
}

/// A dynamic part jointed to a fixed parent, with limits and friction.
///
/// Its opening is measured from the two bodies' poses, not read from the joint, so it means the
/// same in every state, restored or not.
#[derive(Clone, Debug)]
pub struct Articulation {
    /// Unique name (for example `dresser_drawer_top`).
    pub name: String,
    /// How it moves.
    pub kind: ArticulationKind,
    /// The fixed furniture body.
    pub parent: RigidBodyHandle,
    /// The moving part's body.
    pub child: RigidBodyHandle,
    /// The joint between them.
    pub joint: ImpulseJointHandle,
    /// Unit axis in the parent frame: the sliding direction, or the hinge axis.
    pub axis: Vector,
    /// A point of the hinge axis in the parent frame (unused when prismatic).
    pub anchor: Vector,
    /// The child's pose in the parent frame when closed.
    pub closed: Pose,
    /// Joint limits: closed is 0.
    pub range: [f32; 2],
}

impl Articulation {
    /// The child's pose in the parent frame at opening `q`.
    pub fn pose_at(&self, q: f32) -> Pose {
        match self.kind {
            ArticulationKind::Prismatic => Pose::from_translation(self.axis * q) * self.closed,
            ArticulationKind::Revolute => {
                Pose::from_translation(self.anchor)
                    * Pose::from_rotation(Rotation::from_axis_angle(self.axis, q))
                    * Pose::from_translation(-self.anchor)
                    * self.closed
            }
        }
    }

    /// How far it is open now (m or rad).
    pub fn opening(&self, world: &PhysicsWorld) -> f32 {
        let relative = world.bodies[self.parent].position().inverse() * world.bodies[self.child].position();
        match self.kind {
            ArticulationKind::Prismatic => (relative.translation - self.closed.translation).dot(self.axis),
            ArticulationKind::Revolute => {
                let delta = relative.rotation * self.closed.rotation.inverse();
                2.0 * Vector::new(delta.x, delta.y, delta.z).dot(self.axis).atan2(delta.w)
            }
        }
    }

    /// How far open as a fraction of its range (0 closed, 1 fully open).
    pub fn open_fraction(&self, world: &PhysicsWorld) -> f32 {
        (self.opening(world) - self.range[0]) / (self.range[1] - self.range[0])
    }

    /// Moves the part to opening `q` (clamped to the range), at rest. For building scenes and
    /// tests: a task's episode only moves parts through physics.
    pub fn set_opening(&self, world: &mut PhysicsWorld, q: f32) {
        let q = q.clamp(self.range[0], self.range[1]);
        let pose = world.bodies[self.parent].position() * self.pose_at(q);
        let child = &mut world.bodies[self.child];
        child.set_position(pose, true);
        child.set_linvel(Vector::ZERO, true);
        child.set_angvel(Vector::ZERO, true);
    }
}
