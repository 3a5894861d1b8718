mod common;
use common::*;
use momart_sim::controllers::{joint_position, robot_multibody};
#[test]
fn scratch() {
    let mut env = physics_env(4);
    let robot = env.robot().clone();
    for i in 0..30 {
        let a = if i < 10 { action([0.0; 2], [0.0; 3], [0.0; 3], false, false) } else { action([0.0; 2], [0.0,0.0,0.05], [0.0; 3], false, false) };
        env.step(&a).unwrap();
        let mb = robot_multibody(env.world(), &robot);
        let q: Vec<f32> = robot.ik_joints().map(|j| joint_position(mb, j)).collect();
        let tgt: Vec<f32> = env.controllers().arm.servos.iter().map(|s| s.target).collect();
        let ee = ee_in_base(&env);
        println!("{i} ee {:?} target {:?}\n   q {:?}\n   t {:?}", ee.translation, env.controllers().arm.target.map(|t| t.0), q, tgt);
    }
}
