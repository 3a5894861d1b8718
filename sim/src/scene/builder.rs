//! Creates scene bodies, joints and named frames in a physics world, together with what the
//! cameras draw of them.

use std::sync::Arc;

use rapier3d::prelude::*;

use super::{Articulation, ArticulationKind, Handle, Landmark, Region, Scene, SceneObject};
use crate::mesh::{Mesh, Visual};
use crate::robot::SCENE_GROUP;

/// One coloured collider of a body: its pose in the body frame, shape and colour.
pub type Part = (Pose, SharedShape, [f32; 3]);

/// A box part of full size `size` centred at `centre` in the body frame.
pub fn box_part(centre: Vector, size: Vector, color: [f32; 3]) -> Part {
    (Pose::from_translation(centre), SharedShape::cuboid(size.x * 0.5, size.y * 0.5, size.z * 0.5), color)
}

/// A box part spanning `min..max` in the body frame.
pub fn span_part(min: Vector, max: Vector, color: [f32; 3]) -> Part {
    box_part((min + max) * 0.5, max - min, color)
}

/// Adds bodies with colliders and matching visuals to a world.
pub struct SceneBuilder<'w> {
    world: &'w mut PhysicsWorld,
    scene: Scene,
}

impl<'w> SceneBuilder<'w> {
    /// A builder adding to `world`.
    pub fn new(world: &'w mut PhysicsWorld) -> Self {
        Self { world, scene: Scene::default() }
    }

    /// A fixed box of full size `size` centred at `pose`.
    pub fn fixed_box(&mut self, name: &str, size: Vector, pose: Pose, color: [f32; 3]) -> RigidBodyHandle {
        let body = RigidBodyBuilder::fixed().pose(pose);
        self.add(
            name,
            body,
            vec![(Pose::IDENTITY, SharedShape::cuboid(size.x * 0.5, size.y * 0.5, size.z * 0.5), color)],
            0.7,
            0.0,
        )
    }

    /// A body made of several shapes, each with its own colour.
    ///
    /// `friction` and `density` (kg/m^3, what gives a dynamic body its mass) apply to every
    /// collider.
    pub fn add(
        &mut self,
        name: &str,
        body: RigidBodyBuilder,
        parts: Vec<Part>,
        friction: f32,
        density: f32,
    ) -> RigidBodyHandle {
        let handle = self.world.bodies.insert(body);
        for (local, shape, color) in parts {
            if let Some(mesh) = Mesh::from_shape(shape.as_ref()) {
                self.scene.visuals.push(Visual { body: handle, local, mesh: Arc::new(mesh), color });
            }
            let collider = ColliderBuilder::new(shape)
                .position(local)
                .friction(friction)
                .density(density)
                .collision_groups(scene_groups());
            self.world.colliders.insert_with_parent(collider, handle, &mut self.world.bodies);
        }
        self.scene.objects.push(SceneObject { name: name.to_owned(), body: handle });
        handle
    }

    /// The floor at z = 0 and four walls around a `size_x` by `size_y` room centred at the origin.
    pub fn room(&mut self, size_x: f32, size_y: f32, wall_height: f32) {
        let floor = [0.78, 0.74, 0.68];
        let wall = [0.93, 0.92, 0.88];
        let t = 0.1;
        self.fixed_box(
            "floor",
            Vector::new(size_x + 2.0, size_y + 2.0, t),
            Pose::translation(0.0, 0.0, -t * 0.5),
            floor,
        );
        let z = wall_height * 0.5;
        let (hx, hy) = (size_x * 0.5 + t * 0.5, size_y * 0.5 + t * 0.5);
        self.fixed_box(
            "wall_north",
            Vector::new(size_x + 2.0 * t, t, wall_height),
            Pose::translation(0.0, hy, z),
            wall,
        );
        self.fixed_box(
            "wall_south",
            Vector::new(size_x + 2.0 * t, t, wall_height),
            Pose::translation(0.0, -hy, z),
            wall,
        );
        self.fixed_box("wall_east", Vector::new(t, size_y, wall_height), Pose::translation(hx, 0.0, z), wall);
        self.fixed_box("wall_west", Vector::new(t, size_y, wall_height), Pose::translation(-hx, 0.0, z), wall);
    }

    /// A table: a top of `size` (x, y, thickness) whose upper surface is at `height`, on four legs.
    pub fn table(
        &mut self,
        name: &str,
        centre_xy: [f32; 2],
        size: Vector,
        height: f32,
        color: [f32; 3],
    ) -> RigidBodyHandle {
        let leg = 0.05;
        let mut parts = vec![(
            Pose::translation(0.0, 0.0, height - size.z * 0.5),
            SharedShape::cuboid(size.x * 0.5, size.y * 0.5, size.z * 0.5),
            color,
        )];
        let leg_h = height - size.z;
        for (sx, sy) in [(1.0, 1.0), (1.0, -1.0), (-1.0, 1.0), (-1.0, -1.0)] {
            parts.push((
                Pose::translation(sx * (size.x * 0.5 - leg), sy * (size.y * 0.5 - leg), leg_h * 0.5),
                SharedShape::cuboid(leg * 0.5, leg * 0.5, leg_h * 0.5),
                [color[0] * 0.7, color[1] * 0.7, color[2] * 0.7],
            ));
        }
        self.add(
            name,
            RigidBodyBuilder::fixed().translation(Vector::new(centre_xy[0], centre_xy[1], 0.0)),
            parts,
            0.8,
            0.0,
        )
    }

    /// An open bowl (a flat bottom and a ring of wall segments) standing at `position`, the centre
    /// of its bottom face. `density` is the material's (ceramic: about 800 kg/m^3 for a 0.3 kg bowl).
    pub fn bowl(
        &mut self,
        name: &str,
        position: Vector,
        radius: f32,
        height: f32,
        density: f32,
        color: [f32; 3],
    ) -> RigidBodyHandle {
        const SEGMENTS: usize = 12;
        let bottom = 0.01;
        let wall = 0.008;
        let mut parts =
            vec![(Pose::translation(0.0, 0.0, bottom * 0.5), SharedShape::cylinder(bottom * 0.5, radius), color)];
        // The cylinder above stands along y in parry: lay it flat.
        parts[0].0.rotation = Rotation::from_rotation_x(std::f32::consts::FRAC_PI_2);
        let seg_len = 2.0 * std::f32::consts::PI * radius / SEGMENTS as f32;
        for i in 0..SEGMENTS {
            let a = i as f32 * std::f32::consts::TAU / SEGMENTS as f32;
            let r = radius - wall * 0.5;
            parts.push((
                Pose::from_parts(
                    Vector::new(r * a.cos(), r * a.sin(), bottom + height * 0.5),
                    Rotation::from_rotation_z(a),
                ),
                SharedShape::cuboid(wall * 0.5, seg_len * 0.55, height * 0.5),
                color,
            ));
        }
        let body = RigidBodyBuilder::dynamic().translation(position);
        self.add(name, body, parts, 0.8, density)
    }

    /// A dynamic part jointed to the fixed `parent`, closed at `closed` (its pose in the parent
    /// frame), moving along `axis` (parent frame) within `range`. `anchor` is a point of a hinge's
    /// axis (parent frame).
    ///
    /// `resistance` is, for a slide, the Coulomb friction (N) that holds it still until pushed
    /// harder; for a hinge, the angular damping (1/s) that keeps a door from slamming. (An angular
    /// velocity motor with a force cap, the hinge's equivalent of the slide's friction, had no
    /// measurable effect on this impulse joint in rapier 0.36.)
    #[allow(clippy::too_many_arguments)] // One call describes one joint; a struct would only rename them.
    pub fn articulated(
        &mut self,
        name: &str,
        parent: RigidBodyHandle,
        kind: ArticulationKind,
        closed: Pose,
        axis: Vector,
        anchor: Vector,
        range: [f32; 2],
        resistance: f32,
        parts: Vec<Part>,
        density: f32,
    ) -> RigidBodyHandle {
        let parent_pose = *self.world.bodies[parent].position();
        let mut body = RigidBodyBuilder::dynamic().pose(parent_pose * closed).can_sleep(false);
        if kind == ArticulationKind::Revolute {
            body = body.angular_damping(resistance);
        }
        let child = self.add(name, body, parts, 0.8, density);
        let anchor2 = closed.inverse_transform_point(anchor);
        let axis2 = closed.inverse_transform_vector(axis);
        let joint: GenericJoint = match kind {
            // A velocity motor with a force cap is Coulomb friction.
            ArticulationKind::Prismatic => PrismaticJointBuilder::new(axis)
                .local_axis2(axis2)
                .local_anchor1(anchor)
                .local_anchor2(anchor2)
                .limits(range)
                .motor_model(MotorModel::ForceBased)
                .motor_velocity(0.0, 1.0e3)
                .motor_max_force(resistance)
                .contacts_enabled(false)
                .build()
                .into(),
            ArticulationKind::Revolute => RevoluteJointBuilder::new(axis)
                .local_anchor1(anchor)
                .local_anchor2(anchor2)
                .limits(range)
                .contacts_enabled(false)
                .build()
                .into(),
        };
        let joint = self.world.impulse_joints.insert(parent, child, joint, true);
        self.scene.articulations.push(Articulation {
            name: name.to_owned(),
            kind,
            parent,
            child,
            joint,
            axis,
            anchor,
            closed,
            range,
        });
        child
    }

    /// Names a box region on `body`.
    pub fn region(&mut self, name: &str, body: RigidBodyHandle, local: Pose, half_extents: Vector) {
        self.scene.regions.push(Region { name: name.to_owned(), body, local, half_extents });
    }

    /// Names a handle's grasp frame on `body`.
    pub fn handle(&mut self, name: &str, body: RigidBodyHandle, local: Pose) {
        self.scene.handles.push(Handle { name: name.to_owned(), body, local });
    }

    /// Names a fixed frame.
    pub fn landmark(&mut self, name: &str, pose: Pose) {
        self.scene.landmarks.push(Landmark { name: name.to_owned(), pose });
    }

    /// The world being built.
    pub fn world(&self) -> &PhysicsWorld {
        self.world
    }

    /// The world being built, to place parts before the first step.
    pub fn world_mut(&mut self) -> &mut PhysicsWorld {
        self.world
    }

    /// What has been built so far.
    pub fn scene(&self) -> &Scene {
        &self.scene
    }

    /// Finishes building.
    pub fn finish(self) -> Scene {
        self.scene
    }
}

/// Groups of every scene collider: in the scene group, colliding with everything.
pub fn scene_groups() -> InteractionGroups {
    InteractionGroups::new(SCENE_GROUP, Group::ALL, InteractionTestMode::And)
}

/// Query groups that see scene colliders and skip the robot's, for the robot's own sensors.
pub fn scene_query_groups() -> InteractionGroups {
    InteractionGroups::new(Group::ALL, SCENE_GROUP, InteractionTestMode::And)
}
