//! One operator's session: its own Env, the input mapping, and the episode being recorded. The
//! transport (HTTP signaling, WebRTC) feeds it raw messages and a 20 Hz clock, and sends out the
//! events it returns; everything an operator can do to the robot goes through here.

mod recording;

use std::path::PathBuf;
use std::time::Instant;

use momart_sim::episode::{EpisodeError, Source};
use momart_sim::render::{CameraIntrinsics, RgbdFrame};
use momart_sim::{Env, EnvConfig, Layout, SimError};

use crate::protocol::{ClientEvent, Contact, ControlMessage, ProtocolError, ServerEvent};
use crate::teleop::{InputMapper, MapperConfig};
use recording::Recording;

/// What a session is for.
#[derive(Clone, Debug)]
pub struct SessionConfig {
    /// Task name.
    pub task: String,
    /// Kitchen layout.
    pub layout: Layout,
    /// The operator's name, recorded with every episode.
    pub operator: String,
    /// Where finished episodes go; discarded ones go to its `discarded/` folder.
    pub episodes_dir: PathBuf,
    /// Seed of the first episode; each next episode takes the next seed.
    pub first_seed: u64,
    /// Ends an episode after this many steps if the task's own horizon is longer.
    pub max_steps: Option<u32>,
    /// Input mapping.
    pub mapper: MapperConfig,
    /// The operator's head-camera view (what is streamed).
    pub view: CameraIntrinsics,
}

/// What can end a session's work.
#[derive(Debug, thiserror::Error)]
pub enum SessionError {
    /// The simulator refused (unknown task, ...).
    #[error(transparent)]
    Sim(#[from] SimError),
    /// The episode could not be written (a full disk): the operator is told.
    #[error(transparent)]
    Episode(#[from] EpisodeError),
    /// A folder could not be created or an episode moved.
    #[error("{action} {path}: {source}")]
    Io {
        /// What was being done.
        action: &'static str,
        /// The path.
        path: PathBuf,
        /// The OS error.
        source: std::io::Error,
    },
}

/// Counters of one session, for telemetry and metrics.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct SessionCounters {
    /// Messages refused by the decoders.
    pub bad_messages: u64,
    /// Episodes finished and kept.
    pub episodes_kept: u64,
    /// Episodes discarded by the operator.
    pub episodes_discarded: u64,
}

/// One operator's robot.
pub struct Session {
    config: SessionConfig,
    env: Env,
    mapper: InputMapper,
    recording: Option<Recording>,
    next_seed: u64,
    outbox: Vec<ServerEvent>,
    counters: SessionCounters,
    /// The (robot link, object) pairs in contact at the last tick.
    touching: Vec<(String, String)>,
}

impl Session {
    /// A session with its robot reset for the first episode (not yet recording).
    pub fn new(config: SessionConfig) -> Result<Self, SessionError> {
        let mut env_config = EnvConfig::new(&config.task);
        env_config.layout = config.layout;
        env_config.operator_view = config.view;
        let env = Env::new(env_config, config.first_seed)?;
        for dir in [config.episodes_dir.clone(), config.episodes_dir.join(recording::DISCARDED_DIR)] {
            std::fs::create_dir_all(&dir).map_err(|source| SessionError::Io {
                action: "cannot create",
                path: dir,
                source,
            })?;
        }
        let mut session = Self {
            mapper: InputMapper::new(config.mapper),
            next_seed: config.first_seed,
            config,
            env,
            recording: None,
            outbox: Vec::new(),
            counters: SessionCounters::default(),
            touching: Vec::new(),
        };
        session.outbox.push(session.task_event());
        Ok(session)
    }

    fn task_event(&self) -> ServerEvent {
        ServerEvent::Task {
            name: self.config.task.clone(),
            layout: self.config.layout.to_string(),
            stages: self.env.task().stages().iter().map(|s| (*s).to_owned()).collect(),
            horizon: Self::horizon_of(&self.config, &self.env),
        }
    }

    /// A page connected (or reconnected): its control messages start a new sequence. Returns
    /// what it needs first: the task and where the episode is.
    pub fn greet_new_link(&mut self) -> [ServerEvent; 2] {
        self.mapper.forget_sequence();
        [self.task_event(), self.status_event()]
    }

    fn horizon_of(config: &SessionConfig, env: &Env) -> u32 {
        let horizon = env.task().horizon();
        config.max_steps.map_or(horizon, |m| m.min(horizon))
    }

    /// The env (for rendering the operator's view and for tests).
    pub fn env(&self) -> &Env {
        &self.env
    }

    /// Renders what the operator sees: the head camera at the env's operator-view size and,
    /// when asked, the wrist camera with `wrist`'s intrinsics.
    pub fn render_views(&mut self, head: &mut RgbdFrame, wrist: Option<(&CameraIntrinsics, &mut RgbdFrame)>) {
        self.env.render_operator_view(head);
        if let Some((k, out)) = wrist {
            let pose = self.env.robot().wrist_camera.world_pose(&self.env.world().bodies);
            self.env.render_view(k, pose, out);
        }
    }

    /// Whether an episode is being recorded.
    pub fn recording(&self) -> bool {
        self.recording.is_some()
    }

    /// The counters.
    pub fn counters(&self) -> SessionCounters {
        self.counters
    }

    /// Events for the operator since the last call.
    pub fn drain_events(&mut self) -> Vec<ServerEvent> {
        std::mem::take(&mut self.outbox)
    }

    /// A message from the `control` channel. A bad one is refused (and counted), never applied.
    pub fn on_control(&mut self, bytes: &[u8], now: Instant) -> Result<(), ProtocolError> {
        let message = ControlMessage::decode(bytes).inspect_err(|_| self.counters.bad_messages += 1)?;
        if self.mapper.on_control(message, now)
            && let Some(r) = &mut self.recording
        {
            r.note_control(bytes);
        }
        Ok(())
    }

    /// A message from the `events` channel.
    pub fn on_event(&mut self, bytes: &[u8]) -> Result<(), SessionError> {
        let event = match ClientEvent::decode(bytes) {
            Ok(e) => e,
            Err(e) => {
                self.counters.bad_messages += 1;
                self.outbox.push(ServerEvent::Error { message: format!("refused an event: {e}") });
                return Ok(());
            }
        };
        if let Some(r) = &mut self.recording {
            r.note_event(bytes);
        }
        match event {
            ClientEvent::EpisodeStart => self.start_episode()?,
            ClientEvent::EpisodeFinish => self.end_episode(false)?,
            ClientEvent::EpisodeDiscard => self.end_episode(true)?,
            ClientEvent::Ping { id } => self.outbox.push(ServerEvent::Pong { id }),
            ClientEvent::GraspToggle | ClientEvent::ArmReset => self.mapper.on_event(&event),
        }
        Ok(())
    }

    /// Starts recording a new episode from a fresh reset (finishing one that is open).
    pub fn start_episode(&mut self) -> Result<(), SessionError> {
        self.end_episode(false)?;
        let seed = self.next_seed;
        self.next_seed += 1;
        let observation = self.env.reset(seed)?;
        self.mapper = InputMapper::new(self.config.mapper);
        let source = Source::Teleop { operator: self.config.operator.clone() };
        self.recording = Some(Recording::start(&self.config, &self.env, source, &observation)?);
        Ok(())
    }

    /// One 20 Hz tick at `now`: while recording, maps the input to an action, steps the env and
    /// records the step; ends the episode on success or at the horizon.
    pub fn tick(&mut self, now: Instant) -> Result<(), SessionError> {
        let Some(recording) = &mut self.recording else { return Ok(()) };
        let action = self.mapper.action(now);
        let outcome = self.env.step(&action)?;
        if let Err(e) = recording.record(&self.env, &action, &outcome) {
            self.outbox.push(ServerEvent::Error { message: format!("recording stopped: {e}") });
            self.recording = None;
            return Err(e.into());
        }
        self.report_contacts();
        for stage in &outcome.new_stages {
            self.outbox.push(ServerEvent::Stage { name: (*stage).to_owned(), step: outcome.step });
        }
        if outcome.step % 20 == 0 {
            self.push_status();
        }
        if outcome.success {
            self.outbox.push(ServerEvent::Success { step: outcome.step });
            self.end_episode(false)?;
        } else if outcome.step >= Self::horizon_of(&self.config, &self.env) {
            self.end_episode(false)?;
        }
        Ok(())
    }

    /// Tells the operator when what the robot touches changes (operators in the paper had no
    /// feedback on collisions).
    fn report_contacts(&mut self) {
        let contacts = self.env.robot_contacts();
        let touching: Vec<(String, String)> =
            contacts.iter().map(|c| (c.robot_link.clone(), c.object.clone())).collect();
        if touching != self.touching {
            self.touching = touching;
            let contacts = contacts
                .into_iter()
                .map(|c| Contact { robot_part: c.robot_link, object: c.object, impulse: c.impulse })
                .collect();
            self.outbox.push(ServerEvent::Contacts { contacts });
        }
    }

    /// Ends the open episode, if any: kept, or moved to `discarded/`.
    fn end_episode(&mut self, discard: bool) -> Result<(), SessionError> {
        let Some(recording) = self.recording.take() else { return Ok(()) };
        let success = self.env.evaluate().1;
        recording.finish(&self.env, success, discard)?;
        if discard {
            self.counters.episodes_discarded += 1;
        } else {
            self.counters.episodes_kept += 1;
        }
        self.push_status();
        Ok(())
    }

    /// Tells the operator where the episode and the robot are.
    fn push_status(&mut self) {
        let status = self.status_event();
        self.outbox.push(status);
    }

    fn status_event(&self) -> ServerEvent {
        let base = self.env.world().bodies[self.env.robot().base].position();
        let forward = base.rotation * momart_sim::rapier3d::math::Vector::X;
        let step = self.env.step_count();
        let proprio = self.env.proprioception();
        ServerEvent::Status {
            step,
            elapsed_s: step as f32 / momart_sim::CONTROL_HZ,
            recording: self.recording.is_some(),
            grasping: self.mapper.grasping(),
            base: [base.translation.x, base.translation.y, forward.y.atan2(forward.x)],
            hand: proprio.ee_position,
            hand_rotation: proprio.ee_quaternion,
        }
    }

    /// Ends the session, finishing an open episode so that nothing recorded is lost.
    pub fn close(mut self) -> Result<(), SessionError> {
        self.end_episode(false)
    }
}
