//! The laser and the cameras measure the scene at the right distances.
#![allow(clippy::unwrap_used)] // A panic in a test is a failed test, with its message.
mod common;

use common::*;
use momart_sim::rapier3d::prelude::*;
use momart_sim::{Env, EnvConfig};

/// Inner faces of the simple scene's room walls (a 6 m square room).
const WALL: f32 = 3.0;

#[test]
fn the_laser_sees_the_walls_at_the_right_range() {
    let mut config = EnvConfig::new("lift-bowl");
    config.observe.cameras = false;
    let mut env = Env::new(config, 21).unwrap();
    let obs = env.observe();
    let laser = env.config().laser;
    assert_eq!(obs.scan.len(), 100);
    let mount = env.robot().laser.world_pose(&env.world().bodies).translation;
    let base = base_pose(&env);
    // Ray 50 looks about straight ahead (east wall), ray 90 at +90 degrees (north wall).
    for (ray, wall_axis) in [(50usize, 0usize), (90, 1)] {
        let dir = base.rotation * Rotation::from_rotation_z(laser.bearing(ray)) * Vector::X;
        let expected = (WALL - mount.to_array()[wall_axis]) / dir.to_array()[wall_axis];
        let got = obs.scan[ray];
        assert!((got - expected).abs() < 0.01, "ray {ray}: {got:.3} m, wall at {expected:.3} m");
    }
    assert!(obs.scan.iter().all(|r| *r > 0.05 && *r <= laser.range), "no ray sees the robot itself");
}

#[test]
fn head_depth_matches_a_ray_cast_along_the_optical_axis() {
    let mut env = Env::new(EnvConfig::new("lift-bowl"), 22).unwrap();
    let obs = env.observe();
    let camera = env.robot().head_camera.world_pose(&env.world().bodies);
    let k = env.config().camera;
    // The pixel whose centre is on the optical axis: width and height are even, so use the ray
    // through the centre of pixel (60, 45) and compare along the axis.
    let f = k.focal_px();
    let (u, v) = (60.5 - 60.0, 45.5 - 45.0);
    let dir_camera = Vector::new(1.0, -u / f, -v / f);
    let dir = camera.rotation * dir_camera.normalize();
    let toi = momart_sim::cast_scene_ray(env.world(), &Ray::new(camera.translation, dir), 50.0)
        .expect("the camera sees the scene");
    let along_axis = toi * dir_camera.normalize().x;
    let depth = obs.head.depth_at(60, 45);
    assert!((depth - along_axis).abs() < 0.01, "depth {depth:.3} m, ray cast {along_axis:.3} m");
    assert_eq!((obs.head.width, obs.head.height), (120, 90));
    assert_eq!(obs.head.rgb.len(), 120 * 90 * 3);
    assert_eq!(obs.wrist.depth.len(), 120 * 90);
}

#[test]
fn the_bowl_in_the_base_frame_is_its_world_pose_seen_from_the_base() {
    use momart_sim::episode::LowDimRecord;
    let mut config = EnvConfig::new("table-setup-from-dishwasher");
    config.observe.cameras = false;
    let env = Env::new(config, 3).unwrap();
    let bowl = *env.world().bodies[env.scene().body("bowl").unwrap()].position();
    let record = LowDimRecord::of(&env);
    // The base's pose as the env has it, and facing just either side of west, where yaw wraps.
    let yaw = record.base_pose[2];
    for base_yaw in [yaw, std::f32::consts::PI - 1e-4, -std::f32::consts::PI + 1e-4] {
        let mut record = record.clone();
        record.base_pose[2] = base_yaw;
        let got = record.object_in_base();
        let base = Pose::from_parts(
            Vector::new(record.base_pose[0], record.base_pose[1], 0.0),
            Rotation::from_rotation_z(base_yaw),
        );
        let local = base.inverse() * bowl;
        let expected_x = local.rotation * Vector::X;
        let expected_y = local.rotation * Vector::Y;
        let expected = [
            local.translation.x,
            local.translation.y,
            bowl.translation.z,
            expected_x.x,
            expected_x.y,
            expected_x.z,
            expected_y.x,
            expected_y.y,
            expected_y.z,
        ];
        for (i, (g, e)) in got.iter().zip(expected).enumerate() {
            assert!((g - e).abs() < 1e-4, "yaw {base_yaw}: entry {i} is {g}, expected {e}: {got:?}");
        }
    }
    // Either side of west is the same pose seen from nearly the same heading: no jump.
    let mut west = record.clone();
    west.base_pose[2] = std::f32::consts::PI - 1e-4;
    let mut east_of_wrap = record;
    east_of_wrap.base_pose[2] = -std::f32::consts::PI + 1e-4;
    let (a, b) = (west.object_in_base(), east_of_wrap.object_in_base());
    assert!(a.iter().zip(&b).all(|(a, b)| (a - b).abs() < 1e-3), "{a:?} against {b:?}");
}

#[test]
fn the_trash_and_its_can_are_recorded_in_the_world_and_seen_from_the_base() {
    use momart_sim::episode::LowDimRecord;
    let mut config = EnvConfig::new("table-cleanup-to-sink");
    config.observe.cameras = false;
    let env = Env::new(config, 3).unwrap();
    let pose = |name: &str| *env.world().bodies[env.scene().body(name).unwrap()].position();
    let (trash, can) = (pose("trash"), pose("trash_can"));
    let record = LowDimRecord::of(&env);
    assert_eq!(record.trash, Some(trash.translation.to_array()));
    let recorded_can = record.trash_can.unwrap();
    assert_eq!(recorded_can[..2], [can.translation.x, can.translation.y]);
    assert!((recorded_can[2] - yaw(&can)).abs() < 1e-5, "{recorded_can:?}");
    // The trash starts in the bowl: just above its floor, within its rim.
    let bowl = record.object;
    assert!((trash.translation.x - bowl[0]).hypot(trash.translation.y - bowl[1]) < 0.03, "{trash:?} {bowl:?}");

    let base = base_pose(&env);
    let local = base.inverse() * trash.translation;
    let got = record.trash_in_base().unwrap();
    for (g, e) in got.iter().zip([local.x, local.y, trash.translation.z]) {
        assert!((g - e).abs() < 1e-4, "trash in base {got:?}, expected {local:?}");
    }
    let local_can = base.inverse() * can;
    let relative_yaw = yaw(&local_can);
    let got = record.trash_can_in_base().unwrap();
    let expected = [local_can.translation.x, local_can.translation.y, relative_yaw.sin(), relative_yaw.cos()];
    for (g, e) in got.iter().zip(expected) {
        assert!((g - e).abs() < 1e-4, "trash can in base {got:?}, expected {expected:?}");
    }

    // A scene without them (the simple room of lift-bowl) has zeros, seen from anywhere.
    let mut config = EnvConfig::new("lift-bowl");
    config.observe.cameras = false;
    let bare = LowDimRecord::of(&Env::new(config, 3).unwrap());
    assert_eq!((bare.trash, bare.trash_can), (Some([0.0; 3]), Some([0.0; 3])));
    assert_eq!((bare.trash_in_base(), bare.trash_can_in_base()), (Some([0.0; 3]), Some([0.0; 4])));

    // A record written before the keys existed reads without them.
    let mut json = serde_json::to_value(&record).unwrap();
    for key in ["trash", "trash_can"] {
        json.as_object_mut().unwrap().remove(key);
    }
    let old: LowDimRecord = serde_json::from_value(json).unwrap();
    assert_eq!((old.trash, old.trash_can, old.trash_in_base(), old.trash_can_in_base()), (None, None, None, None));
}

#[test]
fn the_articulations_are_how_far_each_part_is_open() {
    use momart_sim::episode::{ARTICULATED_PARTS, LowDimRecord};
    let mut config = EnvConfig::new("table-setup-from-dishwasher");
    config.observe.cameras = false;
    let mut env = Env::new(config, 3).unwrap();
    let closed = LowDimRecord::of(&env).articulations.unwrap();
    assert!(closed.iter().all(|f| f.abs() < 0.02), "everything starts closed: {closed:?}");
    let opened = [0.5, 1.0, 0.0, 0.25, 0.75];
    for (name, fraction) in ARTICULATED_PARTS.iter().zip(opened) {
        let a = env.scene().articulation(name).unwrap().clone();
        a.set_opening(env.world_mut(), a.range[0] + fraction * (a.range[1] - a.range[0]));
    }
    let record = LowDimRecord::of(&env);
    let got = record.articulations.unwrap();
    for (i, (g, e)) in got.iter().zip(opened).enumerate() {
        assert!((g - e).abs() < 1e-3, "{}: {g}, expected {e}", ARTICULATED_PARTS[i]);
    }

    // A record written before the key existed reads without it, and so gives no such key.
    let mut json: serde_json::Value = serde_json::to_value(&record).unwrap();
    json.as_object_mut().unwrap().remove("articulations");
    let old: LowDimRecord = serde_json::from_value(json).unwrap();
    assert_eq!(old.articulations, None);
    assert!(!serde_json::to_string(&old).unwrap().contains("articulations"));
}

#[test]
fn the_arm_target_is_the_controllers_target_and_the_hand_without_one() {
    use momart_sim::episode::LowDimRecord;
    let mut config = EnvConfig::new("table-setup-from-dishwasher");
    config.observe.cameras = false;
    let mut env = Env::new(config, 3).unwrap();
    let hand = |env: &Env| {
        let p = momart_sim::controllers::ArmController::end_effector_in_base(env.robot(), env.world());
        let (a, b) = (p.rotation * Vector::X, p.rotation * Vector::Y);
        [p.translation.x, p.translation.y, p.translation.z, a.x, a.y, a.z, b.x, b.y, b.z]
    };
    let close = |a: &[f32; 9], b: &[f32; 9], tol: f32| a.iter().zip(b).all(|(a, b)| (a - b).abs() < tol);

    // No delta yet: the hand's own pose.
    let start = LowDimRecord::of(&env).arm_target.unwrap();
    assert!(close(&start, &hand(&env), 1e-5), "{start:?} against {:?}", hand(&env));

    // One step raising the hand at full speed: the target jumps by the step's 0.2 m, the hand
    // lags behind it.
    let mut up = [0.0; 10];
    up[4] = 1.0;
    env.step_slice(&up).unwrap();
    let target = LowDimRecord::of(&env).arm_target.unwrap();
    let step = env.config().arm.max_step_translation;
    assert!((target[2] - start[2] - step).abs() < 1e-3, "target z {} from {}", target[2], start[2]);
    assert!(hand(&env)[2] < target[2] - 0.05, "the hand lags: {} against {}", hand(&env)[2], target[2]);
    assert!(
        close(
            &[start[3], start[4], start[5], start[6], start[7], start[8], 0.0, 0.0, 0.0],
            &[target[3], target[4], target[5], target[6], target[7], target[8], 0.0, 0.0, 0.0],
            1e-4
        ),
        "a translation leaves the orientation"
    );

    // A reset drops the target: the hand's pose again.
    let mut reset = [0.0; 10];
    reset[9] = 1.0;
    env.step_slice(&reset).unwrap();
    let resetting = LowDimRecord::of(&env).arm_target.unwrap();
    assert!(close(&resetting, &hand(&env), 1e-5));

    // A record written before the key existed reads without it.
    let mut json = serde_json::to_value(LowDimRecord::of(&env)).unwrap();
    json.as_object_mut().unwrap().remove("arm_target");
    let old: LowDimRecord = serde_json::from_value(json).unwrap();
    assert_eq!(old.arm_target, None);
}

#[test]
fn the_gripper_key_is_the_fingers_opening_as_they_close() {
    use momart_sim::episode::LowDimRecord;
    let mut config = EnvConfig::new("table-setup-from-dishwasher");
    config.observe.cameras = false;
    let mut env = Env::new(config, 3).unwrap();
    let fingers = |env: &Env| LowDimRecord::of(env).gripper.unwrap();

    // Open at reset.
    assert!(fingers(&env).iter().all(|f| (f - 0.05).abs() < 2e-3), "{:?}", fingers(&env));

    // Closing on nothing: the first step already shows the fingers moving, and about a second
    // later they are shut, with nothing grasped.
    let mut close = [0.0; 10];
    close[momart_sim::GRASP_ENTRY] = 1.0;
    env.step_slice(&close).unwrap();
    let first = fingers(&env);
    assert!(first.iter().all(|f| *f < 0.0495 && *f > 0.03), "after one step {first:?}");
    for _ in 0..30 {
        env.step_slice(&close).unwrap();
    }
    assert!(fingers(&env).iter().all(|f| *f < 0.005), "after 31 steps {:?}", fingers(&env));
    assert!(!env.proprioception().grasped);

    // A record written before the key existed reads without it.
    let mut json = serde_json::to_value(LowDimRecord::of(&env)).unwrap();
    json.as_object_mut().unwrap().remove("gripper");
    let old: LowDimRecord = serde_json::from_value(json).unwrap();
    assert_eq!(old.gripper, None);
}
