use momart_sim::expert::{Expert, ExpertMode};
use momart_sim::{Env, EnvConfig, ObservationSpec};
fn main() {
    let mut config = EnvConfig::new("table-setup-from-dresser");
    config.observe = ObservationSpec::PROPRIO_ONLY;
    let mut env = Env::new(config, 0).unwrap();
    let mut expert = Expert::new(&env, ExpertMode::Expert, 0).unwrap();
    for i in 0..1110 {
        let a = expert.act(&env);
        env.step(&a).unwrap();
        if i % 20 == 0 && i > 380 && i < 640 {
            for a in &env.scene().articulations {
                let w = env.world();
                let rel = w.bodies[a.parent].position().inverse() * w.bodies[a.child].position();
                if a.name.contains("drawer") { print!("{} {:.3?} | ", &a.name[15..], rel.translation); }
            }
            println!(" step {} plan {:?}", env.step_count(), expert.progress());
            if false {
                let base = *env.world().bodies[env.robot().base].position();
                for h in &env.scene().handles {
                    println!("{} in base {:.3?}", h.name, base.inverse_transform_point(h.world_pose(env.world()).translation));
                }
                let hand = env.world().bodies[env.robot().gripper].position();
                println!("hand {:.3?} attached {:?}", base.inverse_transform_point(hand.translation), env.controllers().gripper.attached);
            }
        }
    }
}
