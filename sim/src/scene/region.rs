//! Named frames on scene bodies: regions that tasks test positions against, handles that experts
//! grasp, landmarks that experts navigate to.

use rapier3d::prelude::*;

/// An oriented box attached to a body: the inside of a basin, a tray, a drawer, a table top.
#[derive(Clone, Debug)]
pub struct Region {
    /// Unique name (for example `sink_basin`).
    pub name: String,
    /// The body it moves with.
    pub body: RigidBodyHandle,
    /// The box centre and orientation in the body frame.
    pub local: Pose,
    /// Half extents of the box.
    pub half_extents: Vector,
}

impl Region {
    /// Whether a world point lies inside.
    pub fn contains(&self, world: &PhysicsWorld, point: Vector) -> bool {
        let p = (world.bodies[self.body].position() * self.local).inverse_transform_point(point);
        p.abs().cmple(self.half_extents).all()
    }

    /// The box's pose in the world.
    pub fn world_pose(&self, world: &PhysicsWorld) -> Pose {
        world.bodies[self.body].position() * self.local
    }
}

/// A grasp frame on a handle bar or a graspable edge: origin where the gripper's centre goes when
/// it holds it from above, x pointing out of the furniture (toward whoever pulls; the fingers
/// close along it), y along the bar or edge.
#[derive(Clone, Debug)]
pub struct Handle {
    /// Unique name (for example `dishwasher_door_handle`).
    pub name: String,
    /// The body it is part of.
    pub body: RigidBodyHandle,
    /// Its frame in the body frame.
    pub local: Pose,
}

impl Handle {
    /// The handle frame in the world.
    pub fn world_pose(&self, world: &PhysicsWorld) -> Pose {
        world.bodies[self.body].position() * self.local
    }
}

/// A fixed named frame: the floor point at the middle of a piece of furniture's front, x pointing
/// out of it into the room.
#[derive(Clone, Debug)]
pub struct Landmark {
    /// The furniture's name.
    pub name: String,
    /// Its frame in the world.
    pub pose: Pose,
}
