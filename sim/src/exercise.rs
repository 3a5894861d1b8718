//! A fixed action sequence that exercises the base, the arm, the head, the gripper and the reset.
//! The benchmark, the `digest` command and the determinism tests all replay it.

use crate::action::Action;

/// The action at `step` of the exercise. It repeats every 240 steps (12 s).
pub fn exercise_action(step: u32) -> Action {
    let t = step % 240;
    let (v_lin, v_ang, dx, dz, grasp, reset) = match t / 40 {
        0 => (0.3, 0.0, 0.02, 0.05, false, false),
        1 => (0.0, 0.3, 0.0, -0.05, false, false),
        2 => (-0.3, 0.0, -0.02, 0.05, true, false),
        3 => (0.0, -0.3, 0.0, -0.05, true, false),
        4 => (0.2, 0.0, 0.0, 0.0, false, true),
        _ => (0.0, 0.0, 0.03, 0.0, false, false),
    };
    let s = |b: bool| if b { 1.0 } else { -1.0 };
    Action::new([v_lin, v_ang, dx, 0.01, dz, 0.0, 0.0, 0.02, s(grasp), s(reset)]).unwrap_or(Action::IDLE)
}
