//! Everything the operator sends, turned into one 10-D action per 20 Hz tick.

use std::time::{Duration, Instant};

use momart_sim::Action;
use momart_sim::servo::action_array;

use super::{HourglassJoystick, PhoneConfig, PhoneTracker};
use crate::protocol::{ClientEvent, ControlMessage};

/// With no control message for this long the base stops and the arm holds (the link dropped).
pub const DEAD_MAN_TIMEOUT: Duration = Duration::from_millis(500);

/// An arm reset is held this many ticks (2 s; the reset takes under 3 s and continues after the
/// hold) unless the operator moves the arm with the clutch.
const RESET_HOLD_TICKS: u32 = 40;

/// The mapper's settings.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct MapperConfig {
    /// The joystick's geometry.
    pub joystick: HourglassJoystick,
    /// Phone motion to arm motion.
    pub phone: PhoneConfig,
}

/// The operator's input state between ticks.
#[derive(Clone, Debug)]
pub struct InputMapper {
    config: MapperConfig,
    phone: PhoneTracker,
    latest: Option<ControlMessage>,
    last_control_at: Option<Instant>,
    grasp: bool,
    reset_ticks: u32,
    stale_dropped: u64,
}

impl InputMapper {
    /// A mapper at rest: gripper open, nothing received.
    pub fn new(config: MapperConfig) -> Self {
        Self {
            config,
            phone: PhoneTracker::new(config.phone),
            latest: None,
            last_control_at: None,
            grasp: false,
            reset_ticks: 0,
            stale_dropped: 0,
        }
    }

    /// Takes a `control` message received at `now`. Messages older than the latest (by `seq`;
    /// the channel is unordered) are dropped and counted; returns whether it was taken.
    pub fn on_control(&mut self, message: ControlMessage, now: Instant) -> bool {
        if self.latest.is_some_and(|l| message.seq <= l.seq) {
            self.stale_dropped += 1;
            return false;
        }
        self.latest = Some(message);
        self.last_control_at = Some(now);
        true
    }

    /// A new connection from the page starts its own sequence (a reloaded page counts from its
    /// start again): forget the last `seq`, keep the rest (grasp, a running reset).
    pub fn forget_sequence(&mut self) {
        self.latest = None;
    }

    /// Takes a button press from the `events` channel.
    pub fn on_event(&mut self, event: &ClientEvent) {
        match event {
            ClientEvent::GraspToggle => self.grasp = !self.grasp,
            ClientEvent::ArmReset => self.reset_ticks = RESET_HOLD_TICKS,
            _ => {}
        }
    }

    /// Whether the gripper is commanded closed.
    pub fn grasping(&self) -> bool {
        self.grasp
    }

    /// Control messages dropped for arriving after a newer one.
    pub fn stale_dropped(&self) -> u64 {
        self.stale_dropped
    }

    /// Whether the dead-man stop holds the robot at `now`: nothing received for
    /// [`DEAD_MAN_TIMEOUT`], or nothing yet.
    pub fn dead_man_engaged(&self, now: Instant) -> bool {
        self.last_control_at.is_none_or(|t| now.saturating_duration_since(t) > DEAD_MAN_TIMEOUT)
    }

    /// The action for the tick at `now`.
    pub fn action(&mut self, now: Instant) -> Action {
        let dead = self.dead_man_engaged(now);
        let control = self.latest.filter(|_| !dead);
        let base = control.and_then(|c| c.joystick).map_or([0.0; 2], |j| self.config.joystick.command(j));
        let clutch = control.is_some_and(|c| c.clutch);
        let arm = self.phone.step(control.as_ref().and_then(|c| c.phone.as_ref()), clutch);
        if clutch && arm.iter().any(|v| *v != 0.0) {
            self.reset_ticks = 0;
        }
        let reset = self.reset_ticks > 0;
        self.reset_ticks = self.reset_ticks.saturating_sub(1);
        let raw = action_array(base, [arm[0], arm[1], arm[2]], [arm[3], arm[4], arm[5]], self.grasp, reset);
        Action::new(raw).unwrap_or(Action::IDLE)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::protocol::PhoneSample;

    fn control(seq: u64, joystick: Option<[f32; 2]>, phone_z: Option<f32>) -> ControlMessage {
        ControlMessage {
            v: 1,
            seq,
            phone: phone_z.map(|z| PhoneSample {
                position: Some([0.0, 1.0, z]),
                orientation: [0.0, 0.0, 0.0, 1.0],
                emulated: false,
            }),
            clutch: phone_z.is_some(),
            joystick,
        }
    }

    #[test]
    fn the_joystick_drives_the_base_and_the_phone_the_arm() {
        let t0 = Instant::now();
        let mut m = InputMapper::new(MapperConfig::default());
        assert!(m.on_control(control(1, Some([0.0, 1.0]), Some(0.0)), t0));
        let a = m.action(t0);
        assert_eq!(a.base(), [1.0, 0.0]);
        assert_eq!(a.translation(), [0.0; 3], "the clutch press latches");
        m.on_control(control(2, Some([0.0, 1.0]), Some(-0.01)), t0 + Duration::from_millis(50));
        let a = m.action(t0 + Duration::from_millis(50));
        assert!(a.translation()[0] > 0.0);
    }

    #[test]
    fn late_messages_lose_to_newer_ones() {
        let t0 = Instant::now();
        let mut m = InputMapper::new(MapperConfig::default());
        m.on_control(control(5, Some([0.0, 1.0]), None), t0);
        assert!(!m.on_control(control(4, Some([0.0, -1.0]), None), t0));
        assert_eq!(m.stale_dropped(), 1);
        assert_eq!(m.action(t0).base(), [1.0, 0.0]);
    }

    #[test]
    fn the_dead_man_stops_the_base_after_half_a_second_of_silence() {
        let t0 = Instant::now();
        let mut m = InputMapper::new(MapperConfig::default());
        assert!(m.dead_man_engaged(t0), "nothing received yet");
        m.on_control(control(1, Some([0.0, 1.0]), None), t0);
        assert_eq!(m.action(t0 + Duration::from_millis(400)).base(), [1.0, 0.0]);
        assert_eq!(m.action(t0 + Duration::from_millis(600)).base(), [0.0, 0.0]);
        m.on_control(control(2, Some([0.0, 1.0]), None), t0 + Duration::from_millis(700));
        assert_eq!(m.action(t0 + Duration::from_millis(700)).base(), [1.0, 0.0], "resumes");
    }

    #[test]
    fn grasp_toggles_and_reset_is_held_until_done_or_overridden() {
        let t0 = Instant::now();
        let mut m = InputMapper::new(MapperConfig::default());
        m.on_event(&ClientEvent::GraspToggle);
        assert!(m.action(t0).grasp());
        m.on_event(&ClientEvent::GraspToggle);
        assert!(!m.action(t0).grasp());
        m.on_event(&ClientEvent::ArmReset);
        let resets = (0..50).filter(|_| m.action(t0).reset()).count();
        assert_eq!(resets, RESET_HOLD_TICKS as usize);
    }
}
