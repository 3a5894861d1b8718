//! Phone motion to end-effector deltas: the arm follows the phone while the clutch is held.

use momart_sim::rapier3d::math::{Rotation, Vector};

use crate::protocol::PhoneSample;

/// How phone motion becomes arm motion.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PhoneConfig {
    /// Robot metres per phone metre.
    pub translation_gain: f32,
    /// Robot radians per phone radian.
    pub rotation_gain: f32,
    /// A jump larger than this between two ticks (m) is a tracking glitch: the reference is
    /// latched again instead of moving the arm.
    pub relatch_distance: f32,
    /// Likewise for rotation (rad).
    pub relatch_angle: f32,
    /// End-effector translation at a delta of 1 (m per step), as the env's `ArmConfig`.
    pub max_step_translation: f32,
    /// End-effector rotation at a delta of 1 (rad per step).
    pub max_step_rotation: f32,
}

impl Default for PhoneConfig {
    fn default() -> Self {
        let arm = momart_sim::ArmConfig::default();
        Self {
            translation_gain: 1.0,
            rotation_gain: 1.0,
            relatch_distance: 0.06,
            relatch_angle: 25f32.to_radians(),
            max_step_translation: arm.max_step_translation,
            max_step_rotation: arm.max_step_rotation,
        }
    }
}

/// The phone's pose at the last tick, while the clutch is held.
#[derive(Clone, Copy, Debug, PartialEq)]
struct Reference {
    position: Option<Vector>,
    orientation: Rotation,
}

/// Turns successive phone poses into normalised end-effector deltas in the robot's base frame.
///
/// The browser's tracking space has x right, y up and z toward the operator; the operator looks
/// through the head camera along the base's x axis, so phone forward (-z) is robot forward (+x),
/// phone left (-x) is robot left (+y) and phone up (+y) is robot up (+z).
#[derive(Clone, Debug, Default)]
pub struct PhoneTracker {
    config: PhoneConfig,
    reference: Option<Reference>,
    relatches: u64,
}

/// A vector of the browser's tracking space in the robot's base frame.
fn to_robot(v: Vector) -> Vector {
    Vector::new(-v.z, -v.x, v.y)
}

impl PhoneTracker {
    /// A tracker with `config`.
    pub fn new(config: PhoneConfig) -> Self {
        Self { config, reference: None, relatches: 0 }
    }

    /// How many times a jump re-latched the reference.
    pub fn relatches(&self) -> u64 {
        self.relatches
    }

    /// The six normalised deltas `[dx, dy, dz, dax, day, daz]` for this tick, from the latest
    /// sample. Zero while the clutch is released, while tracking is lost, and on the tick the
    /// clutch is pressed (it latches the reference).
    pub fn step(&mut self, sample: Option<&PhoneSample>, clutch: bool) -> [f32; 6] {
        let Some(sample) = sample.filter(|s| clutch && !s.emulated) else {
            self.reference = None;
            return [0.0; 6];
        };
        let [qx, qy, qz, qw] = sample.orientation;
        let now = Reference {
            position: sample.position.map(Vector::from_array),
            orientation: Rotation::from_xyzw(qx, qy, qz, qw).normalize(),
        };
        let Some(before) = self.reference.replace(now) else { return [0.0; 6] };
        let translation = match (now.position, before.position) {
            (Some(a), Some(b)) => a - b,
            _ => Vector::ZERO,
        };
        let rotation = (now.orientation * before.orientation.inverse()).to_scaled_axis();
        if translation.length() > self.config.relatch_distance || rotation.length() > self.config.relatch_angle {
            self.relatches += 1;
            return [0.0; 6];
        }
        let c = &self.config;
        let t = to_robot(translation) * (c.translation_gain / c.max_step_translation);
        let r = to_robot(rotation) * (c.rotation_gain / c.max_step_rotation);
        [t.x, t.y, t.z, r.x, r.y, r.z].map(|v| v.clamp(-1.0, 1.0))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sample(position: [f32; 3], yaw: f32) -> PhoneSample {
        let q = Rotation::from_axis_angle(Vector::Y, yaw);
        PhoneSample { position: Some(position), orientation: q.to_array(), emulated: false }
    }

    #[test]
    fn pushing_the_phone_forward_moves_the_hand_forward_in_the_base_frame() {
        let mut t = PhoneTracker::new(PhoneConfig::default());
        assert_eq!(t.step(Some(&sample([0.0, 1.0, 0.0], 0.0)), true), [0.0; 6], "the first tick latches");
        let d = t.step(Some(&sample([0.0, 1.0, -0.02], 0.0)), true);
        let step = PhoneConfig::default().max_step_translation;
        assert!((d[0] - 0.02 / step).abs() < 1e-5 && d[1].abs() < 1e-6 && d[2].abs() < 1e-6, "{d:?}");
        let d = t.step(Some(&sample([-0.01, 1.01, -0.02], 0.0)), true);
        assert!(d[1] > 0.0 && d[2] > 0.0, "phone left and up is hand left and up: {d:?}");
    }

    #[test]
    fn turning_the_phone_left_turns_the_hand_about_the_robots_z() {
        let mut t = PhoneTracker::new(PhoneConfig::default());
        t.step(Some(&sample([0.0; 3], 0.0)), true);
        let d = t.step(Some(&sample([0.0; 3], 0.1)), true);
        assert!((d[5] - 0.1 / PhoneConfig::default().max_step_rotation).abs() < 1e-4, "{d:?}");
        assert!(d[3].abs() < 1e-5 && d[4].abs() < 1e-5);
    }

    #[test]
    fn the_clutch_and_lost_tracking_hold_the_arm_and_jumps_relatch() {
        let mut t = PhoneTracker::new(PhoneConfig::default());
        t.step(Some(&sample([0.0; 3], 0.0)), true);
        assert_eq!(t.step(Some(&sample([0.0, 0.0, -0.02], 0.0)), false), [0.0; 6], "clutch released");
        assert_eq!(t.step(Some(&sample([0.0, 0.0, -0.5], 0.0)), true), [0.0; 6], "pressed again: latch");
        let mut lost = sample([0.0, 0.0, -0.51], 0.0);
        lost.emulated = true;
        assert_eq!(t.step(Some(&lost), true), [0.0; 6]);
        t.step(Some(&sample([0.0, 0.0, -0.51], 0.0)), true);
        assert_eq!(t.step(Some(&sample([0.0, 0.0, -0.61], 0.0)), true), [0.0; 6], "a 10 cm jump");
        assert_eq!(t.relatches(), 1);
        let d = t.step(Some(&sample([0.0, 0.0, -0.62], 0.0)), true);
        assert!(d[0] > 0.0, "it follows again from the new reference: {d:?}");
    }

    #[test]
    fn orientation_only_phones_rotate_without_translating() {
        let mut t = PhoneTracker::new(PhoneConfig::default());
        let mut s = sample([0.0; 3], 0.0);
        s.position = None;
        t.step(Some(&s), true);
        let mut s2 = sample([0.0; 3], -0.05);
        s2.position = None;
        let d = t.step(Some(&s2), true);
        assert_eq!(&d[..3], &[0.0; 3]);
        assert!(d[5] < 0.0);
    }
}
