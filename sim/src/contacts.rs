//! What the robot touches: for the operator, who has no other feedback on collisions.

use serde::{Deserialize, Serialize};

use crate::Env;

/// The robot touching something in the scene in the last step.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct RobotContact {
    /// The robot's link (URDF name).
    pub robot_link: String,
    /// What it touches: the scene object's name, or `kitchen` for unnamed fixed geometry.
    pub object: String,
    /// How hard: the contact impulse of the last physics substep (N s).
    pub impulse: f32,
}

impl Env {
    /// Every robot link in contact with the scene, merged per (link, object), strongest first.
    /// Neither the floor the base stands on nor the object the gripper holds is a collision: both
    /// are left out.
    pub fn robot_contacts(&self) -> Vec<RobotContact> {
        let world = self.world();
        let robot = self.robot();
        let held = self.controllers().gripper.attached.map(|a| a.object);
        let mut contacts: Vec<RobotContact> = Vec::new();
        for (collider, link) in &robot.collider_links {
            for pair in world.narrow_phase.contact_pairs_with(*collider).filter(|p| p.has_any_active_contact()) {
                let other = if pair.collider1 == *collider { pair.collider2 } else { pair.collider1 };
                if robot.colliders.contains(&other) {
                    continue;
                }
                let body = world.colliders.get(other).and_then(|c| c.parent());
                if body.is_some() && body == held {
                    continue;
                }
                let object = body.and_then(|b| self.scene().name_of(b)).unwrap_or("kitchen").to_owned();
                if object == crate::kitchen::names::FLOOR {
                    continue;
                }
                let impulse = pair.total_impulse_magnitude();
                match contacts.iter_mut().find(|c| c.robot_link == *link && c.object == object) {
                    Some(c) => c.impulse += impulse,
                    None => contacts.push(RobotContact { robot_link: link.clone(), object, impulse }),
                }
            }
        }
        contacts.sort_by(|a, b| b.impulse.total_cmp(&a.impulse));
        contacts
    }
}
