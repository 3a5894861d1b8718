use momart_sim::controllers::ArmController;
use momart_sim::rapier3d::glamx::Mat3;
use momart_sim::rapier3d::prelude::*;
use momart_sim::render::{CameraIntrinsics, RgbdFrame};
use momart_sim::servo::{action_array, arm_deltas_toward};
use momart_sim::{Action, Env, EnvConfig, ObservationSpec};
fn look_at(eye: Vector, target: Vector) -> Pose {
    let forward = (target - eye).normalize();
    let left = Vector::Z.cross(forward).normalize();
    let up = forward.cross(left);
    Pose::from_parts(eye, Rotation::from_mat3(&Mat3::from_cols(forward, left, up)))
}
fn main() {
    let level = Rotation::from_mat3(&Mat3::from_cols(Vector::X, Vector::Z, Vector::X.cross(Vector::Z)));
    let mut config = EnvConfig::new("lift-bowl");
    config.observe = ObservationSpec::PROPRIO_ONLY;
    let mut env = Env::new(config, 0).unwrap();
    for _ in 0..42 { env.step(&Action::new(action_array([0.0, 1.0], [0.0; 3], [0.0; 3], false, false)).unwrap()).unwrap(); }
    for _ in 0..20 { env.step(&Action::IDLE).unwrap(); }
    let down = Rotation::from_mat3(&Mat3::from_cols(Vector::NEG_Z, Vector::Y, Vector::NEG_Z.cross(Vector::Y)));
    for (k, (z, rot)) in [(1.0f32, down), (1.0, level), (0.7, level), (0.5, level)].into_iter().enumerate() {
    let target = Pose::from_parts(Vector::new(0.55, 0.0, z), rot);
    for i in 0..100 {
        let ee = ArmController::end_effector_in_base(env.robot(), env.world());
        let (dp, dr) = arm_deltas_toward(&env.config().arm, &ee, &target, 0.15);
        env.step(&Action::new(action_array([0.0; 2], dp, dr, false, false)).unwrap()).unwrap();
        if i % 20 == 0 { println!("{k} {i} ee {:?}", ee.translation); }
    }
    }
    let base = *env.world().bodies[env.robot().base].position();
    let mut frame = RgbdFrame::default();
    let eye = base.transform_point(Vector::new(0.6, -1.6, 1.2));
    env.render_view(&CameraIntrinsics::fetch_head(480, 360), look_at(eye, base.transform_point(Vector::new(0.4, 0.0, 0.8))), &mut frame);
    image::RgbImage::from_raw(frame.width, frame.height, frame.rgb.clone()).unwrap().save("/tmp/reach.png").unwrap();
}
