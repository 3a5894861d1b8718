//! The paper's hourglass joystick (appendix A): a dead zone in the centre, a horizontal band that
//! turns in place at variable speed, and an hourglass above and below it that mixes driving with
//! turning.

/// The joystick's geometry. Positions are `(x right, y up)` in the unit disk.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct HourglassJoystick {
    /// Radius of the dead zone: nothing happens inside it.
    pub dead_zone: f32,
    /// Half height of the horizontal band of pure rotation.
    pub rotation_band: f32,
    /// The hourglass's half width grows by this much per unit of `|y|` past the band: the turn
    /// rate available while driving, as a fraction of the maximum.
    pub hourglass_slope: f32,
}

impl Default for HourglassJoystick {
    fn default() -> Self {
        Self { dead_zone: 0.15, rotation_band: 0.2, hourglass_slope: 0.6 }
    }
}

impl HourglassJoystick {
    /// Normalised base command `(v_lin, v_ang)` in `[-1, 1]` for a joystick position. Pushing up
    /// drives forward; right turns right (negative yaw rate, the robot's z is up).
    pub fn command(&self, [x, y]: [f32; 2]) -> [f32; 2] {
        let (x, y) = (x.clamp(-1.0, 1.0), y.clamp(-1.0, 1.0));
        if x.hypot(y) < self.dead_zone {
            return [0.0, 0.0];
        }
        let band = self.rotation_band.max(self.dead_zone);
        if y.abs() <= band {
            // Turn in place, from zero at the dead zone's edge to full speed at the rim.
            let turn = ((x.abs() - self.dead_zone) / (1.0 - self.dead_zone)).clamp(0.0, 1.0);
            return [0.0, -x.signum() * turn];
        }
        let drive = ((y.abs() - band) / (1.0 - band)).clamp(0.0, 1.0);
        // Inside the hourglass the turn rate grows with the distance from the vertical axis, up to
        // its edge; beyond the edge it saturates.
        let half_width = (self.hourglass_slope * y.abs()).max(f32::EPSILON);
        let turn = (x / half_width).clamp(-1.0, 1.0) * self.hourglass_slope * drive.max(0.25);
        [y.signum() * drive, -turn]
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_dead_zone_stops_accidental_presses() {
        let j = HourglassJoystick::default();
        assert_eq!(j.command([0.05, 0.1]), [0.0, 0.0]);
        assert_eq!(j.command([0.0, 0.0]), [0.0, 0.0]);
    }

    #[test]
    fn the_horizontal_band_turns_in_place_at_variable_speed() {
        let j = HourglassJoystick::default();
        let [v, slow] = j.command([0.4, 0.05]);
        let [v2, fast] = j.command([1.0, 0.0]);
        assert_eq!((v, v2), (0.0, 0.0));
        assert!(slow < 0.0 && fast < slow, "right turns right, faster further out: {slow} {fast}");
        assert_eq!(fast, -1.0);
        assert_eq!(j.command([-1.0, 0.0]), [0.0, 1.0]);
    }

    #[test]
    fn the_hourglass_drives_and_mixes_in_turning() {
        let j = HourglassJoystick::default();
        assert_eq!(j.command([0.0, 1.0]), [1.0, 0.0]);
        let [v, w] = j.command([0.0, -1.0]);
        assert_eq!((v, w), (-1.0, 0.0));
        let [v, w] = j.command([0.3, 0.9]);
        assert!(v > 0.8 && w < 0.0 && w > -j.hourglass_slope, "forward, turning right, gently: {v} {w}");
    }

    #[test]
    fn every_position_gives_a_bounded_command() {
        let j = HourglassJoystick::default();
        for i in -20..=20 {
            for k in -20..=20 {
                let [v, w] = j.command([i as f32 / 20.0, k as f32 / 20.0]);
                assert!(v.abs() <= 1.0 && w.abs() <= 1.0 && v.is_finite() && w.is_finite());
            }
        }
    }
}
