use momart_sim::controllers::ArmController;
use momart_sim::rapier3d::glamx::Mat3;
use momart_sim::rapier3d::prelude::*;
use momart_sim::servo::{action_array, arm_deltas_toward};
use momart_sim::{Action, Env, EnvConfig, ObservationSpec};
fn main() {
    let level = Rotation::from_mat3(&Mat3::from_cols(Vector::X, Vector::Z, Vector::X.cross(Vector::Z)));
    let _down = Rotation::from_mat3(&Mat3::from_cols(Vector::NEG_Z, Vector::Y, Vector::NEG_Z.cross(Vector::Y)));
    let level_flat = Rotation::from_mat3(&Mat3::from_cols(Vector::X, Vector::Y, Vector::Z));
    let level_tilted = Rotation::from_axis_angle(Vector::Y, 0.5) * level;
    for (name, rot) in [("level", level), ("flat", level_flat), ("tilted", level_tilted)] {
        for &x in &[0.4f32, 0.55, 0.7] {
            for &z in &[1.1f32, 0.9, 0.7, 0.5] {
                let mut config = EnvConfig::new("lift-bowl");
                config.observe = ObservationSpec::PROPRIO_ONLY;
                let mut env = Env::new(config, 0).unwrap();
                for _ in 0..42 { env.step(&Action::new(action_array([0.0, 1.0], [0.0; 3], [0.0; 3], false, false)).unwrap()).unwrap(); }
                for _ in 0..20 { env.step(&Action::IDLE).unwrap(); }
                let target = Pose::from_parts(Vector::new(x, 0.0, z), rot);
                for _ in 0..150 {
                    let ee = ArmController::end_effector_in_base(env.robot(), env.world());
                    let (dp, dr) = arm_deltas_toward(&env.config().arm, &ee, &target, 0.15);
                    env.step(&Action::new(action_array([0.0; 2], dp, dr, false, false)).unwrap()).unwrap();
                }
                let ee = ArmController::end_effector_in_base(env.robot(), env.world());
                print!("{name} x {x} z {z}: err {:.3}  ", (ee.translation - target.translation).length());
                if name == "level" && x == 0.55 && z == 0.7 {
                    let mb = momart_sim::controllers::robot_multibody(env.world(), env.robot());
                    for j in env.robot().ik_joints() {
                        println!("\n  {} q {:.3} limits {:?}", j.name, momart_sim::controllers::joint_position(mb, j), j.limits);
                    }
                    println!("ee {:?}", ee.translation);
                }
            }
            println!();
        }
    }
}
