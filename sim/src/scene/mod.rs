//! The world around the robot: named bodies, their articulations, the regions tasks judge by,
//! the handles and landmarks experts plan with, and what the cameras draw.

mod articulation;
mod builder;
mod region;

pub use articulation::{Articulation, ArticulationKind};
pub use builder::{Part, SceneBuilder, box_part, scene_groups, scene_query_groups, span_part};
pub use region::{Handle, Landmark, Region};

use rapier3d::prelude::*;

use crate::mesh::Visual;

/// A named thing in the scene: a piece of furniture, a wall, an object to manipulate.
#[derive(Clone, Debug)]
pub struct SceneObject {
    /// Unique name, used by tasks and in recorded stage events.
    pub name: String,
    /// Its rigid body (fixed for furniture, dynamic for objects and moving parts).
    pub body: RigidBodyHandle,
}

/// Everything a task put in the world besides the robot.
#[derive(Clone, Debug, Default)]
pub struct Scene {
    /// Named objects, in creation order.
    pub objects: Vec<SceneObject>,
    /// Drawers, doors and trays: parts that move along one joint.
    pub articulations: Vec<Articulation>,
    /// Named volumes (a basin, a tray's inside, a table top) that tasks test positions against.
    pub regions: Vec<Region>,
    /// Grasp frames on handles.
    pub handles: Vec<Handle>,
    /// Named fixed frames: the front of each piece of furniture.
    pub landmarks: Vec<Landmark>,
    /// What the cameras draw.
    pub visuals: Vec<Visual>,
}

impl Scene {
    /// The body of a named object.
    pub fn body(&self, name: &str) -> Option<RigidBodyHandle> {
        self.objects.iter().find(|o| o.name == name).map(|o| o.body)
    }

    /// The name of the object owning `body`, if any.
    pub fn name_of(&self, body: RigidBodyHandle) -> Option<&str> {
        self.objects.iter().find(|o| o.body == body).map(|o| o.name.as_str())
    }

    /// A named articulation.
    pub fn articulation(&self, name: &str) -> Option<&Articulation> {
        self.articulations.iter().find(|a| a.name == name)
    }

    /// A named region.
    pub fn region(&self, name: &str) -> Option<&Region> {
        self.regions.iter().find(|r| r.name == name)
    }

    /// A named handle.
    pub fn handle(&self, name: &str) -> Option<&Handle> {
        self.handles.iter().find(|h| h.name == name)
    }

    /// A named landmark.
    pub fn landmark(&self, name: &str) -> Option<&Landmark> {
        self.landmarks.iter().find(|l| l.name == name)
    }
}
