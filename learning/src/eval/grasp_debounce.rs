//! The gripper command of a rollout, changed only when several consecutive draws ask for the
//! change. A low-noise draw from the policy's mixture switches the gripper whenever a light
//! component that says so is drawn: one step of an opening component drops a carried object
//! (assisted grasp lets go at once), and over the hundreds of steps of a carry a weight of a
//! percent or two makes a drop likely. Two agreeing draws in a row are that weight squared,
//! while a change the policy means (a release at the table, whose weight grows over several
//! steps) waits one step more.

/// Holds the applied gripper command.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct GraspDebounce {
    confirm: u32,
    held: f32,
    asking: u32,
}

impl GraspDebounce {
    /// A gripper that starts open and changes after `confirm` consecutive draws for the change
    /// (1: at once, every draw applied as robomimic applies it; 0 reads as 1).
    pub fn new(confirm: u32) -> Self {
        Self { confirm: confirm.max(1), held: 0.0, asking: 0 }
    }

    /// The command to apply for this step's drawn `grasp` entry (closed when > 0).
    pub fn apply(&mut self, drawn: f32) -> f32 {
        if (drawn > 0.0) == (self.held > 0.0) {
            self.asking = 0;
            self.held = drawn;
        } else {
            self.asking += 1;
            if self.asking >= self.confirm {
                self.asking = 0;
                self.held = drawn;
            }
        }
        self.held
    }

    /// The command applied last.
    pub fn held(&self) -> f32 {
        self.held
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn applied(confirm: u32, drawn: &[f32]) -> Vec<f32> {
        let mut debounce = GraspDebounce::new(confirm);
        drawn.iter().map(|&d| debounce.apply(d)).collect()
    }

    #[test]
    fn one_confirmation_applies_every_draw() {
        let drawn = [-1.0, 1.0, -0.5, 0.9, 0.8, -1.0];
        assert_eq!(applied(1, &drawn), drawn);
        assert_eq!(applied(0, &drawn), drawn);
    }

    #[test]
    fn a_change_waits_for_consecutive_draws_and_a_lone_draw_is_ignored() {
        // Closes on the second of two closing draws; a lone opening draw while closed is
        // ignored, and so is one that an agreeing draw interrupts.
        let drawn = [-1.0, 1.0, 1.0, 0.9, -1.0, 0.8, -1.0, 1.0, -1.0, -0.7, 0.6];
        let expect = [-1.0, -1.0, 1.0, 0.9, 0.9, 0.8, 0.8, 1.0, 1.0, -0.7, -0.7];
        assert_eq!(applied(2, &drawn), expect);
        // Three: only the third agreeing draw switches.
        assert_eq!(applied(3, &[1.0, 1.0, 1.0, 1.0]), [0.0, 0.0, 1.0, 1.0]);
    }
}
