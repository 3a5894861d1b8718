//! Triangle meshes of primitive shapes, and the visuals the cameras draw.

use std::sync::Arc;

use rapier3d::parry::shape::{Ball, Capsule, Cuboid, Cylinder};
use rapier3d::prelude::*;

/// Segments used to tessellate round shapes: enough for 120x90 and 640x480 views.
const ROUND_SUBDIVISIONS: u32 = 20;

/// A triangle mesh in its own frame.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Mesh {
    /// Vertex positions.
    pub vertices: Vec<Vector>,
    /// Triangles, counter-clockwise seen from outside.
    pub triangles: Vec<[u32; 3]>,
}

impl Mesh {
    /// A box with the given full size.
    pub fn cuboid(size: Vector) -> Self {
        Self::from_parts(Cuboid::new(size * 0.5).to_trimesh())
    }

    /// A cylinder along the local z axis (the URDF convention).
    pub fn cylinder_z(radius: f32, length: f32) -> Self {
        // parry's cylinders stand along y: turn them onto z.
        let turn = Rotation::from_rotation_x(std::f32::consts::FRAC_PI_2);
        let mut mesh = Self::from_parts(Cylinder::new(length * 0.5, radius).to_trimesh(ROUND_SUBDIVISIONS));
        mesh.vertices.iter_mut().for_each(|v| *v = turn * *v);
        mesh
    }

    /// A sphere.
    pub fn sphere(radius: f32) -> Self {
        Self::from_parts(Ball::new(radius).to_trimesh(ROUND_SUBDIVISIONS, ROUND_SUBDIVISIONS / 2))
    }

    /// A capsule along the local z axis.
    pub fn capsule_z(radius: f32, length: f32) -> Self {
        let half = Vector::new(0.0, 0.0, length * 0.5);
        Self::from_parts(Capsule::new(-half, half, radius).to_trimesh(ROUND_SUBDIVISIONS, ROUND_SUBDIVISIONS / 2))
    }

    /// The mesh of a URDF visual geometry; `None` for external mesh files, which the project's
    /// robot does not use.
    pub fn from_urdf_geometry(geometry: &urdf_rs::Geometry) -> Option<Self> {
        match geometry {
            urdf_rs::Geometry::Box { size } => {
                let [x, y, z] = size.0;
                Some(Self::cuboid(Vector::new(x as f32, y as f32, z as f32)))
            }
            urdf_rs::Geometry::Cylinder { radius, length } => Some(Self::cylinder_z(*radius as f32, *length as f32)),
            urdf_rs::Geometry::Capsule { radius, length } => Some(Self::capsule_z(*radius as f32, *length as f32)),
            urdf_rs::Geometry::Sphere { radius } => Some(Self::sphere(*radius as f32)),
            urdf_rs::Geometry::Mesh { .. } => None,
        }
    }

    /// The mesh of a collider shape (cuboid, cylinder, ball, capsule, compounds of these).
    pub fn from_shape(shape: &dyn Shape) -> Option<Self> {
        if let Some(c) = shape.as_cuboid() {
            return Some(Self::from_parts(c.to_trimesh()));
        }
        if let Some(c) = shape.as_cylinder() {
            return Some(Self::from_parts(c.to_trimesh(ROUND_SUBDIVISIONS)));
        }
        if let Some(b) = shape.as_ball() {
            return Some(Self::from_parts(b.to_trimesh(ROUND_SUBDIVISIONS, ROUND_SUBDIVISIONS / 2)));
        }
        if let Some(c) = shape.as_capsule() {
            return Some(Self::from_parts(c.to_trimesh(ROUND_SUBDIVISIONS, ROUND_SUBDIVISIONS / 2)));
        }
        if let Some(compound) = shape.as_compound() {
            let mut out = Self::default();
            for (pose, part) in compound.shapes() {
                let mut mesh = Self::from_shape(part.as_ref())?;
                mesh.vertices.iter_mut().for_each(|v| *v = pose.transform_point(*v));
                out.append(mesh);
            }
            return Some(out);
        }
        None
    }

    fn from_parts((vertices, triangles): (Vec<Vector>, Vec<[u32; 3]>)) -> Self {
        Self { vertices, triangles }
    }

    fn append(&mut self, other: Self) {
        let offset = self.vertices.len() as u32;
        self.vertices.extend(other.vertices);
        self.triangles.extend(other.triangles.into_iter().map(|t| t.map(|i| i + offset)));
    }
}

/// Something a camera draws: a mesh attached to a rigid body, with a colour.
#[derive(Clone, Debug)]
pub struct Visual {
    /// The body the mesh moves with.
    pub body: RigidBodyHandle,
    /// The mesh's pose in the body frame.
    pub local: Pose,
    /// The mesh, shared between visuals and between resets.
    pub mesh: Arc<Mesh>,
    /// Linear RGB in `[0, 1]`.
    pub color: [f32; 3],
}
