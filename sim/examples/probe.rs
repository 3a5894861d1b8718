use momart_sim::controllers::{joint_position, robot_multibody};
use momart_sim::expert::{Expert, ExpertMode};
use momart_sim::{Env, EnvConfig, ObservationSpec};
fn main() {
    let mut config = EnvConfig::new("table-cleanup-to-sink");
    config.observe = ObservationSpec::PROPRIO_ONLY;
    let mut env = Env::new(config, 4).unwrap();
    let mut expert = Expert::new(&env, ExpertMode::Expert, 0).unwrap();
    let bowl = env.scene().body("bowl").unwrap();
    for _ in 0..700 {
        let a = expert.act(&env);
        env.step(&a).unwrap();
        let (i, _) = expert.progress();
        if (12..=16).contains(&i) && env.step_count() % 4 == 0 {
            let w = env.world();
            let mb = robot_multibody(w, env.robot());
            let q: Vec<f32> = env.robot().fingers.iter().map(|f| joint_position(mb, f)).collect();
            let hand = *w.bodies[env.robot().gripper].position();
            let b = w.bodies[bowl].translation();
            let local = hand.inverse_transform_point(b);
            let contacts: Vec<String> = env.robot().finger_colliders.iter().map(|&fc| {
                w.narrow_phase.contact_pairs_with(fc).filter(|p| p.has_any_active_contact()).map(|p| {
                    let o = if p.collider1 == fc { p.collider2 } else { p.collider1 };
                    format!("{:?}", env.scene().name_of(w.colliders[o].parent().unwrap()))
                }).collect::<Vec<_>>().join(",")
            }).collect();
            let trash = w.bodies[env.scene().body("trash").unwrap()].translation();
            let can = w.bodies[env.scene().body("trash_can").unwrap()].translation();
            let up = w.bodies[bowl].position().rotation * momart_sim::rapier3d::prelude::Vector::Z;
            
            let _ = (trash, can, up);
            let base = w.bodies[env.robot().base].position();
            let _ = (q, local, contacts);
            let trash = w.bodies[env.scene().body("trash").unwrap()].translation();
            let can = w.bodies[env.scene().body("trash_can").unwrap()].translation();
            let _ = base;
            println!("{} skill {i} trash-bowl {:?} up {:?}", env.step_count(), trash - b, w.bodies[bowl].position().rotation * momart_sim::rapier3d::prelude::Vector::Z);
        }
    }
}
