use momart_sim::controllers::{joint_position, robot_multibody};
use momart_sim::expert::{Expert, ExpertMode};
use momart_sim::{Env, EnvConfig, ObservationSpec};
fn main() {
    let args: Vec<String> = std::env::args().collect();
    let task = &args[1];
    let seed: u64 = args[2].parse().unwrap();
    let skills: Vec<usize> = args[3].split(',').map(|s| s.parse().unwrap()).collect();
    let mut config = EnvConfig::new(task);
    config.observe = ObservationSpec::PROPRIO_ONLY;
    let mut env = Env::new(config, seed).unwrap();
    let mut expert = Expert::new(&env, ExpertMode::Expert, seed).unwrap();
    let bowl = env.scene().body("bowl").unwrap();
    for _ in 0..1500 {
        let a = expert.act(&env);
        env.step(&a).unwrap();
        let (i, _) = expert.progress();
        if expert.failure().is_some() { break; }
        if skills.contains(&i) {
            let w = env.world();
            let mb = robot_multibody(w, env.robot());
            let q: Vec<f32> = env.robot().fingers.iter().map(|f| joint_position(mb, f)).collect();
            let hand = *w.bodies[env.robot().gripper].position();
            let local = hand.inverse_transform_point(w.bodies[bowl].translation());
            let contacts: Vec<String> = env.robot().finger_colliders.iter().map(|&fc| {
                w.narrow_phase.contact_pairs_with(fc).filter(|p| p.has_any_active_contact()).map(|p| {
                    let o = if p.collider1 == fc { p.collider2 } else { p.collider1 };
                    format!("{:?}", env.scene().name_of(w.colliders[o].parent().unwrap()))
                }).collect::<Vec<_>>().join(",")
            }).collect();
            println!("{} skill {i} grasp {} fingers {:.3?} bowl-in-hand {:.3?} contacts {:?}", env.step_count(), a.grasp(), q, local, contacts);
        }
    }
}
