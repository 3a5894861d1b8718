//! The Fetch robot: loaded from its URDF into a rapier multibody, with the handles the
//! controllers and sensors need.

use std::path::{Path, PathBuf};
use std::sync::Arc;

use rapier3d::prelude::*;
use rapier3d_urdf::{UrdfLoaderOptions, UrdfMultibodyOptions, UrdfRobot};

use crate::error::{SimError, SimResult};
use crate::mesh::{Mesh, Visual};

/// Collision group of every robot collider; sensors skip it where they must not see the robot.
pub const ROBOT_GROUP: Group = Group::GROUP_1;
/// Collision group of the scene (furniture, objects, floor, walls).
pub const SCENE_GROUP: Group = Group::GROUP_2;

/// Names of the 7 arm joints, shoulder to wrist.
pub const ARM_JOINTS: [&str; 7] = [
    "shoulder_pan_joint",
    "shoulder_lift_joint",
    "upperarm_roll_joint",
    "elbow_flex_joint",
    "forearm_roll_joint",
    "wrist_flex_joint",
    "wrist_roll_joint",
];

/// The parsed robot description, read once and instantiated at every reset.
#[derive(Clone, Debug)]
pub struct RobotDescription {
    urdf: urdf_rs::Robot,
    path: PathBuf,
}

impl RobotDescription {
    /// The Fetch description shipped in `assets/robots/fetch/fetch.urdf`.
    pub fn fetch() -> SimResult<Self> {
        Self::from_file(&crate::assets_dir().join("robots/fetch/fetch.urdf"))
    }

    /// Reads and parses a URDF file.
    pub fn from_file(path: &Path) -> SimResult<Self> {
        let text = std::fs::read_to_string(path)
            .map_err(|e| SimError::RobotDescription { path: path.to_owned(), reason: e.to_string() })?;
        let urdf = urdf_rs::read_from_string(&text)
            .map_err(|e| SimError::RobotDescription { path: path.to_owned(), reason: e.to_string() })?;
        Ok(Self { urdf, path: path.to_owned() })
    }

    /// Where this description was read from.
    pub fn path(&self) -> &Path {
        &self.path
    }
}

/// One actuated joint of the robot, as the controllers see it.
#[derive(Clone, Debug)]
pub struct ActuatedJoint {
    /// URDF joint name.
    pub name: String,
    /// Index of the joint's child link in the multibody.
    pub link_id: usize,
    /// Index of the joint's coordinate in the multibody's generalized vectors.
    pub dof: usize,
    /// Prismatic (`LinX`) or revolute (`AngX`).
    pub axis: JointAxis,
    /// Position limits; infinite for continuous joints.
    pub limits: [f32; 2],
    /// Velocity limit (rad/s or m/s).
    pub max_velocity: f32,
    /// Effort limit (N m or N), the motor's maximum force.
    pub effort: f32,
}

/// A frame rigidly attached to a link: a camera or laser mount.
#[derive(Clone, Copy, Debug)]
pub struct MountFrame {
    /// The rigid body the frame moves with.
    pub body: RigidBodyHandle,
    /// The frame's pose in that body's frame.
    pub local: Pose,
}

impl MountFrame {
    /// The frame's pose in the world.
    pub fn world_pose(&self, bodies: &RigidBodySet) -> Pose {
        bodies[self.body].position() * self.local
    }
}

/// The robot as instantiated in one physics world.
#[derive(Clone, Debug)]
pub struct Robot {
    /// The base body.
    pub base: RigidBodyHandle,
    /// The planar base joints from the fixed `odom` frame: x, y (world axes) and yaw.
    pub planar: [ActuatedJoint; 3],
    /// Torso lift (prismatic).
    pub torso: ActuatedJoint,
    /// Head pan and tilt.
    pub head_pan: ActuatedJoint,
    /// Head tilt.
    pub head_tilt: ActuatedJoint,
    /// The 7 arm joints, shoulder to wrist.
    pub arm: [ActuatedJoint; 7],
    /// Left and right fingers (prismatic, 0 closed .. 0.05 open).
    pub fingers: [ActuatedJoint; 2],
    /// The end-effector link (`gripper_link`) as a multibody link index.
    pub gripper_link_id: usize,
    /// The gripper body.
    pub gripper: RigidBodyHandle,
    /// The finger colliders, for grasp detection.
    pub finger_colliders: [ColliderHandle; 2],
    /// Every collider of the robot.
    pub colliders: Vec<ColliderHandle>,
    /// Every collider of the robot with the name of its URDF link, for contact reports.
    pub collider_links: Vec<(ColliderHandle, String)>,
    /// Head camera mount (link frame: x forward, z up).
    pub head_camera: MountFrame,
    /// Wrist camera mount.
    pub wrist_camera: MountFrame,
    /// Base laser mount.
    pub laser: MountFrame,
    /// What the cameras draw of the robot.
    pub visuals: Vec<Visual>,
}

impl Robot {
    /// Instantiates the description in `world`, the base at the origin; [`crate::Env`] then moves
    /// the planar base joints to the task's starting pose.
    pub fn spawn(desc: &RobotDescription, world: &mut PhysicsWorld) -> SimResult<Self> {
        let options = UrdfLoaderOptions {
            collider_blueprint: ColliderBuilder::default()
                .density(0.0)
                .friction(1.0)
                .collision_groups(InteractionGroups::new(ROBOT_GROUP, Group::ALL, InteractionTestMode::And)),
            // A robot holding still under servo control must not be put to sleep: it would stop
            // responding to its motors.
            rigid_body_blueprint: RigidBodyBuilder::dynamic().can_sleep(false),
            // The `odom` root is the world frame of the planar base chain.
            make_roots_fixed: true,
            ..Default::default()
        };
        let mesh_dir = desc.path.parent().unwrap_or(Path::new("."));
        let urdf_robot = UrdfRobot::from_robot(&desc.urdf, options, mesh_dir);

        let link_names: Vec<String> =
            urdf_robot.links.iter().map(|l| desc.urdf.links[l.urdf_link_index].name.clone()).collect();
        let joint_links: Vec<(String, usize)> =
            urdf_robot.joints.iter().map(|j| (desc.urdf.joints[j.urdf_joint_index].name.clone(), j.link2)).collect();

        let handles = urdf_robot.insert_using_multibody_joints(
            &mut world.bodies,
            &mut world.colliders,
            &mut world.multibody_joints,
            UrdfMultibodyOptions::DISABLE_SELF_CONTACTS,
        );

        let body_of = |link: &str| -> SimResult<RigidBodyHandle> {
            link_names
                .iter()
                .position(|n| n == link)
                .map(|i| handles.links[i].body)
                .ok_or_else(|| SimError::MissingRobotPart { kind: "link", name: link.to_owned() })
        };
        let base = body_of("base_link")?;
        // Settle the root type now (the `odom` root becomes fixed, dropping its 6 free DoFs), so
        // that the DoF indices read below are final.
        if let Some(link) = world.multibody_joints.rigid_body_link(base).copied()
            && let Some(mb) = world.multibody_joints.get_multibody_mut(link.multibody)
        {
            mb.forward_kinematics(&world.bodies, true);
        }
        let multibody_joints = &world.multibody_joints;
        let mb_index = multibody_joints
            .rigid_body_link(base)
            .ok_or_else(|| SimError::MissingRobotPart { kind: "link", name: "base_link (in the multibody)".into() })?
            .multibody;
        let multibody = multibody_joints
            .get_multibody(mb_index)
            .ok_or_else(|| SimError::MissingRobotPart { kind: "link", name: "multibody".into() })?;

        let joint = |name: &str| -> SimResult<ActuatedJoint> {
            let (_, link_index) = joint_links
                .iter()
                .find(|(n, _)| n == name)
                .ok_or_else(|| SimError::MissingRobotPart { kind: "joint", name: name.to_owned() })?;
            let body = handles.links[*link_index].body;
            let link_id = multibody_joints
                .rigid_body_link(body)
                .map(|l| l.id)
                .ok_or_else(|| SimError::MissingRobotPart { kind: "joint", name: name.to_owned() })?;
            let urdf_joint = desc
                .urdf
                .joints
                .iter()
                .find(|j| j.name == name)
                .ok_or_else(|| SimError::MissingRobotPart { kind: "joint", name: name.to_owned() })?;
            let (axis, limits) = match urdf_joint.joint_type {
                urdf_rs::JointType::Prismatic => {
                    (JointAxis::LinX, [urdf_joint.limit.lower as f32, urdf_joint.limit.upper as f32])
                }
                urdf_rs::JointType::Revolute => {
                    (JointAxis::AngX, [urdf_joint.limit.lower as f32, urdf_joint.limit.upper as f32])
                }
                _ => (JointAxis::AngX, [f32::NEG_INFINITY, f32::INFINITY]),
            };
            let link = multibody
                .link(link_id)
                .ok_or_else(|| SimError::MissingRobotPart { kind: "joint", name: name.to_owned() })?;
            Ok(ActuatedJoint {
                name: name.to_owned(),
                link_id,
                dof: link.assembly_id(),
                axis,
                limits,
                max_velocity: urdf_joint.limit.velocity as f32,
                effort: urdf_joint.limit.effort as f32,
            })
        };

        let arm = [
            joint(ARM_JOINTS[0])?,
            joint(ARM_JOINTS[1])?,
            joint(ARM_JOINTS[2])?,
            joint(ARM_JOINTS[3])?,
            joint(ARM_JOINTS[4])?,
            joint(ARM_JOINTS[5])?,
            joint(ARM_JOINTS[6])?,
        ];
        let gripper = body_of("gripper_link")?;
        let gripper_link_id = multibody_joints
            .rigid_body_link(gripper)
            .map(|l| l.id)
            .ok_or_else(|| SimError::MissingRobotPart { kind: "link", name: "gripper_link".into() })?;
        let finger_collider = |link: &str| -> SimResult<ColliderHandle> {
            let i = link_names
                .iter()
                .position(|n| n == link)
                .ok_or_else(|| SimError::MissingRobotPart { kind: "link", name: link.to_owned() })?;
            handles.links[i]
                .colliders
                .first()
                .map(|c| c.handle)
                .ok_or_else(|| SimError::MissingRobotPart { kind: "collider of link", name: link.to_owned() })
        };

        let frame = |name: &str| mount_frame(&desc.urdf, name, &body_of);
        let mut visuals = Vec::new();
        for (i, link_name) in link_names.iter().enumerate() {
            let link = desc.urdf.links.iter().find(|l| &l.name == link_name);
            for v in link.map(|l| l.visual.as_slice()).unwrap_or_default() {
                let color = material_color(&desc.urdf, v.material.as_ref());
                if let Some(mesh) = Mesh::from_urdf_geometry(&v.geometry) {
                    visuals.push(Visual {
                        body: handles.links[i].body,
                        local: urdf_pose(&v.origin),
                        mesh: Arc::new(mesh),
                        color,
                    });
                }
            }
        }

        Ok(Self {
            base,
            planar: [joint("base_x_joint")?, joint("base_y_joint")?, joint("base_yaw_joint")?],
            torso: joint("torso_lift_joint")?,
            head_pan: joint("head_pan_joint")?,
            head_tilt: joint("head_tilt_joint")?,
            arm,
            fingers: [joint("l_gripper_finger_joint")?, joint("r_gripper_finger_joint")?],
            gripper_link_id,
            gripper,
            finger_colliders: [finger_collider("l_gripper_finger_link")?, finger_collider("r_gripper_finger_link")?],
            colliders: handles.links.iter().flat_map(|l| l.colliders.iter().map(|c| c.handle)).collect(),
            collider_links: handles
                .links
                .iter()
                .zip(&link_names)
                .flat_map(|(l, name)| l.colliders.iter().map(move |c| (c.handle, name.clone())))
                .collect(),
            head_camera: frame("head_camera_link")?,
            wrist_camera: frame("wrist_camera_link")?,
            laser: frame("laser_link")?,
            visuals,
        })
    }

    /// The joints the arm controller moves: torso then the 7 arm joints.
    pub fn ik_joints(&self) -> impl Iterator<Item = &ActuatedJoint> {
        std::iter::once(&self.torso).chain(self.arm.iter())
    }
}

/// The pose of a (possibly massless, folded-away) link relative to the nearest body.
fn mount_frame(
    urdf: &urdf_rs::Robot,
    link: &str,
    body_of: &dyn Fn(&str) -> SimResult<RigidBodyHandle>,
) -> SimResult<MountFrame> {
    if let Ok(body) = body_of(link) {
        return Ok(MountFrame { body, local: Pose::IDENTITY });
    }
    let joint = urdf
        .joints
        .iter()
        .find(|j| j.child.link == link && j.joint_type == urdf_rs::JointType::Fixed)
        .ok_or_else(|| SimError::MissingRobotPart { kind: "frame", name: link.to_owned() })?;
    let parent = mount_frame(urdf, &joint.parent.link, body_of)?;
    Ok(MountFrame { body: parent.body, local: parent.local * urdf_pose(&joint.origin) })
}

/// URDF origin (xyz, roll-pitch-yaw applied as Rz * Ry * Rx) to a pose.
pub(crate) fn urdf_pose(origin: &urdf_rs::Pose) -> Pose {
    let [x, y, z] = origin.xyz.0;
    let [r, p, yaw] = origin.rpy.0;
    Pose::from_parts(
        Vector::new(x as f32, y as f32, z as f32),
        Rotation::from_euler(glamx::EulerRot::ZYX, yaw as f32, p as f32, r as f32),
    )
}

fn material_color(urdf: &urdf_rs::Robot, material: Option<&urdf_rs::Material>) -> [f32; 3] {
    let rgba = material.and_then(|m| {
        m.color.as_ref().map(|c| c.rgba.0).or_else(|| {
            urdf.materials.iter().find(|g| g.name == m.name).and_then(|g| g.color.as_ref().map(|c| c.rgba.0))
        })
    });
    rgba.map(|c| [c[0] as f32, c[1] as f32, c[2] as f32]).unwrap_or([0.7, 0.7, 0.7])
}
