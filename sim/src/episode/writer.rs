//! Streams an episode into `NAME.mcap.partial` and finalises it as `NAME.mcap`.

use std::collections::BTreeMap;
use std::fs::{File, OpenOptions};
use std::io::BufWriter;
use std::path::{Path, PathBuf};

use foxglove::Encode;
use foxglove::schemas::{CameraCalibration, FrameTransforms, LaserScan, RawImage};
use mcap::records::{MessageHeader, Metadata};

use super::messages::{self, ActionRecord, LowDimRecord, OperatorInputRecord, StageRecord};
use super::metadata::{EpisodeHeader, EpisodeOutcome, EpisodeStatus, Source, unix_ms_now};
use super::stats::StatsSet;
use super::{EpisodeError, EpisodeResult, partial_path, step_time_ns, topics};
use crate::{Action, Env, Observation, StepOutcome};

/// A full state every second of simulated time: replay can start anywhere within a second, and a
/// crash loses at most the last second.
pub const DEFAULT_STATE_STRIDE: u32 = 20;

/// MCAP chunk size: chunks are also closed at every state, so this only bounds memory.
const CHUNK_SIZE: u64 = 8 << 20;

#[derive(Clone, Copy)]
struct Channels {
    head_rgb: u16,
    head_depth: u16,
    wrist_rgb: u16,
    wrist_depth: u16,
    scan: u16,
    tf: u16,
    head_calibration: u16,
    wrist_calibration: u16,
    lowdim: u16,
    action: u16,
    operator_input: u16,
    stage: u16,
    state: u16,
}

/// Writes one episode. Create it right after the reset, call [`EpisodeWriter::record`] (or
/// [`EpisodeWriter::record_labelled`], for a perturbed demonstrator) after every step and
/// [`EpisodeWriter::finish`] at the end. Every error is returned, never a panic; an
/// episode dropped without `finish` stays a `.partial` file, which `momart-sim recover` restores.
///
/// ```no_run
/// use momart_sim::episode::{EpisodeWriter, Source};
/// use momart_sim::{Action, Env, EnvConfig};
/// let mut env = Env::new(EnvConfig::new("lift-bowl"), 3)?;
/// let observation = env.observe();
/// let mut writer = EpisodeWriter::create("episode.mcap".as_ref(), &env, Source::Expert, &observation)?;
/// for _ in 0..10 {
///     let outcome = env.step(&Action::IDLE)?;
///     writer.record(&env, &Action::IDLE, None, &outcome)?;
/// }
/// let path = writer.finish(&env, false)?;
/// # Ok::<(), Box<dyn std::error::Error>>(())
/// ```
pub struct EpisodeWriter {
    path: PathBuf,
    partial: PathBuf,
    mcap: mcap::Writer<BufWriter<File>>,
    channels: Channels,
    header: EpisodeHeader,
    steps: u32,
    stages: Vec<String>,
    stats: StatsSet,
    last_state_step: u32,
    sequence: u32,
    buffer: Vec<u8>,
}

impl std::fmt::Debug for EpisodeWriter {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("EpisodeWriter").field("partial", &self.partial).field("steps", &self.steps).finish()
    }
}

impl EpisodeWriter {
    /// Starts the episode `path` (a `.mcap` name) at the env's current state, whose observation
    /// is `observation` (its camera size may differ from the env's: a re-render). Refuses to touch
    /// an existing finished episode or a partial one.
    pub fn create(path: &Path, env: &Env, source: Source, observation: &Observation) -> EpisodeResult<Self> {
        Self::create_with_header(path, env, EpisodeHeader::for_env(env, source), observation)
    }

    /// [`EpisodeWriter::create`] with a given header (a re-render keeps the original's); its
    /// camera size is taken from `observation`.
    pub fn create_with_header(
        path: &Path,
        env: &Env,
        mut header: EpisodeHeader,
        observation: &Observation,
    ) -> EpisodeResult<Self> {
        if path.exists() {
            return Err(EpisodeError::Exists { path: path.to_owned() });
        }
        let partial = partial_path(path);
        let file = OpenOptions::new().write(true).create_new(true).open(&partial).map_err(|e| {
            if e.kind() == std::io::ErrorKind::AlreadyExists {
                EpisodeError::Usage {
                    path: partial.clone(),
                    reason: "a partial episode of this name exists; recover it or remove it first".into(),
                }
            } else {
                EpisodeError::io(&partial, "cannot create", e)
            }
        })?;
        lock(&file, &partial)?;
        let options = mcap::WriteOptions::new()
            .compression(Some(mcap::Compression::Zstd))
            .chunk_size(Some(CHUNK_SIZE))
            .profile("momart")
            .library(concat!("momart-sim ", env!("CARGO_PKG_VERSION")));
        let mut mcap =
            options.create(BufWriter::new(file)).map_err(|e| EpisodeError::mcap(&partial, "cannot write", e))?;
        let channels = add_channels(&mut mcap).map_err(|e| EpisodeError::mcap(&partial, "cannot write", e))?;
        let mut camera = env.config().camera;
        if !observation.head.rgb.is_empty() {
            (camera.width, camera.height) = (observation.head.width, observation.head.height);
        }
        header.camera_size = [camera.width, camera.height];
        let mut writer = Self {
            path: path.to_owned(),
            partial,
            mcap,
            channels,
            header,
            steps: 0,
            stages: Vec::new(),
            stats: StatsSet::default(),
            last_state_step: 0,
            sequence: 0,
            buffer: Vec::new(),
        };
        writer.metadata(topics::HEADER_METADATA, writer.header.to_map())?;
        let c = writer.channels;
        writer.encode(c.head_calibration, 0, &messages::calibration(&camera, topics::frames::HEAD_CAMERA))?;
        writer.encode(c.wrist_calibration, 0, &messages::calibration(&camera, topics::frames::WRIST_CAMERA))?;
        writer.observation(env, observation)?;
        writer.state(env)?;
        Ok(writer)
    }

    /// The file being written (its `.partial` name until finished).
    pub fn partial_path(&self) -> &Path {
        &self.partial
    }

    /// Records one step: `action` was applied to the env (with the operator's raw `input`, if a
    /// human drove), giving `outcome`. Call it right after `Env::step`.
    pub fn record(
        &mut self,
        env: &Env,
        action: &Action,
        input: Option<&serde_json::Value>,
        outcome: &StepOutcome,
    ) -> EpisodeResult<()> {
        self.record_labelled(env, action, None, false, input, outcome)
    }

    /// Records one step as [`EpisodeWriter::record`] does, with what a demonstrator run with
    /// execution noise meant to do (`intended`, kept as the step's training label) where
    /// `action` is its perturbed command, and whether the step is part of a `mistake` it showed
    /// on purpose (recorded, not a label: [`ActionRecord::mistake`]).
    pub fn record_labelled(
        &mut self,
        env: &Env,
        action: &Action,
        intended: Option<&Action>,
        mistake: bool,
        input: Option<&serde_json::Value>,
        outcome: &StepOutcome,
    ) -> EpisodeResult<()> {
        let applied = self.steps;
        if outcome.step != applied + 1 || env.step_count() != outcome.step {
            return Err(EpisodeError::Usage {
                path: self.partial.clone(),
                reason: format!("step {} recorded after step {applied}", outcome.step),
            });
        }
        let c = self.channels;
        let record = ActionRecord {
            step: applied,
            action: *action.as_array(),
            intended: intended.map(|a| *a.as_array()),
            mistake,
            digest: env.digest(),
        };
        // The statistics normalise what is learnt: the labels taught.
        if record.is_taught() {
            self.stats.push("actions", &record.label());
        }
        self.json(c.action, applied, &record)?;
        if let Some(input) = input {
            self.json(c.operator_input, applied, &OperatorInputRecord { step: applied, input: input.clone() })?;
        }
        self.steps = outcome.step;
        for stage in &outcome.new_stages {
            self.stages.push((*stage).to_owned());
            self.json(c.stage, outcome.step, &StageRecord { step: outcome.step, stage: (*stage).to_owned() })?;
        }
        self.observation(env, &outcome.observation)?;
        if outcome.step.is_multiple_of(self.header.state_stride.max(1)) {
            self.state(env)?;
        }
        Ok(())
    }

    /// Ends the episode: writes the last state and the outcome, syncs the file and gives it its
    /// final name, which it returns.
    pub fn finish(self, env: &Env, success: bool) -> EpisodeResult<PathBuf> {
        self.finish_with_status(env, success, EpisodeStatus::Finished)
    }

    /// [`EpisodeWriter::finish`] with the status to record (a re-render of a recovered episode
    /// stays recovered).
    pub fn finish_with_status(mut self, env: &Env, success: bool, status: EpisodeStatus) -> EpisodeResult<PathBuf> {
        if self.last_state_step != self.steps {
            self.state(env)?;
        }
        let outcome = EpisodeOutcome {
            status,
            success,
            stages: self.stages.clone(),
            steps: self.steps,
            duration_s: step_time_ns(self.steps) as f64 * 1e-9,
            end_time_unix_ms: unix_ms_now(),
            stats: std::mem::take(&mut self.stats),
        };
        self.metadata(topics::OUTCOME_METADATA, outcome.to_map())?;
        let Self { path, partial, mut mcap, .. } = self;
        finalise(&mut mcap, &partial)?;
        commit(mcap, &partial, &path)?;
        Ok(path)
    }

    fn observation(&mut self, env: &Env, observation: &Observation) -> EpisodeResult<()> {
        let c = self.channels;
        let step = env.step_count();
        // JSON has no NaN: a blown-up simulation is refused here, leaving the steps before it in
        // the partial file, rather than written as a finished file that does not read back.
        let lowdim = LowDimRecord::with_proprio(env, observation.proprio);
        let p = &lowdim.proprio;
        let values = p.head_joints.iter().chain(&p.ee_position).chain(&p.ee_quaternion).chain(&p.base_velocity);
        if !values.chain(&lowdim.base_pose).chain(&lowdim.object).chain(&observation.scan).all(|v| v.is_finite()) {
            return Err(EpisodeError::Usage {
                path: self.partial.clone(),
                reason: format!("the simulation produced a non-finite value at step {step}"),
            });
        }
        use topics::frames::{HEAD_CAMERA, WRIST_CAMERA};
        if !observation.head.rgb.is_empty() {
            self.encode(c.head_rgb, step, &messages::rgb_image(&observation.head, HEAD_CAMERA, step))?;
            self.encode(c.head_depth, step, &messages::depth_image(&observation.head, HEAD_CAMERA, step))?;
        }
        if !observation.wrist.rgb.is_empty() {
            self.encode(c.wrist_rgb, step, &messages::rgb_image(&observation.wrist, WRIST_CAMERA, step))?;
            self.encode(c.wrist_depth, step, &messages::depth_image(&observation.wrist, WRIST_CAMERA, step))?;
        }
        if !observation.scan.is_empty() {
            self.encode(c.scan, step, &messages::laser_scan(&env.config().laser, &observation.scan, step))?;
            self.stats.push("scan", &observation.scan);
        }
        self.encode(c.tf, step, &messages::frame_transforms(env, step))?;
        lowdim.add_to(&mut self.stats);
        self.json(c.lowdim, step, &lowdim)
    }

    /// Writes the full state and closes the chunk, so that everything up to here is on disk
    /// (in the OS) if the process dies.
    fn state(&mut self, env: &Env) -> EpisodeResult<()> {
        let step = env.step_count();
        let bytes = env
            .save_state()
            .and_then(|s| s.to_bytes())
            .map_err(|source| EpisodeError::Sim { path: self.partial.clone(), source })?;
        self.write(self.channels.state, step, &bytes)?;
        self.last_state_step = step;
        self.mcap.flush().map_err(|e| EpisodeError::mcap(&self.partial, "cannot write", e))
    }

    fn encode<T: Encode>(&mut self, channel: u16, step: u32, message: &T) -> EpisodeResult<()> {
        let mut buffer = std::mem::take(&mut self.buffer);
        buffer.clear();
        message.encode(&mut buffer).map_err(|e| EpisodeError::corrupt(&self.partial, e.to_string()))?;
        let result = self.write(channel, step, &buffer);
        self.buffer = buffer;
        result
    }

    fn json<T: serde::Serialize>(&mut self, channel: u16, step: u32, record: &T) -> EpisodeResult<()> {
        let bytes = serde_json::to_vec(record).map_err(|e| EpisodeError::corrupt(&self.partial, e.to_string()))?;
        self.write(channel, step, &bytes)
    }

    fn write(&mut self, channel_id: u16, step: u32, data: &[u8]) -> EpisodeResult<()> {
        self.sequence += 1;
        let time = step_time_ns(step);
        let header = MessageHeader { channel_id, sequence: self.sequence, log_time: time, publish_time: time };
        self.mcap
            .write_to_known_channel(&header, data)
            .map_err(|e| EpisodeError::mcap(&self.partial, "cannot write", e))
    }

    fn metadata(&mut self, name: &str, metadata: BTreeMap<String, String>) -> EpisodeResult<()> {
        self.mcap
            .write_metadata(&Metadata { name: name.to_owned(), metadata })
            .map_err(|e| EpisodeError::mcap(&self.partial, "cannot write", e))
    }
}

fn add_channels<W: std::io::Write + std::io::Seek>(mcap: &mut mcap::Writer<W>) -> mcap::McapResult<Channels> {
    let none = BTreeMap::new();
    let foxglove = |mcap: &mut mcap::Writer<W>, topic: &str, schema: Option<foxglove::Schema>| {
        let id = match schema {
            Some(s) => mcap.add_schema(&s.name, &s.encoding, &s.data)?,
            None => 0,
        };
        mcap.add_channel(id, topic, "protobuf", &none)
    };
    let head_rgb = foxglove(mcap, topics::HEAD_RGB, RawImage::get_schema())?;
    let head_depth = foxglove(mcap, topics::HEAD_DEPTH, RawImage::get_schema())?;
    let wrist_rgb = foxglove(mcap, topics::WRIST_RGB, RawImage::get_schema())?;
    let wrist_depth = foxglove(mcap, topics::WRIST_DEPTH, RawImage::get_schema())?;
    let scan = foxglove(mcap, topics::SCAN, LaserScan::get_schema())?;
    let tf = foxglove(mcap, topics::TF, FrameTransforms::get_schema())?;
    let head_calibration = foxglove(mcap, topics::HEAD_CALIBRATION, CameraCalibration::get_schema())?;
    let wrist_calibration = foxglove(mcap, topics::WRIST_CALIBRATION, CameraCalibration::get_schema())?;
    let json = |mcap: &mut mcap::Writer<W>, topic: &str, name: &str, schema: Vec<u8>| {
        let id = mcap.add_schema(name, "jsonschema", &schema)?;
        mcap.add_channel(id, topic, "json", &none)
    };
    let lowdim = json(mcap, topics::LOWDIM, "momart.LowDim", messages::json_schema::<LowDimRecord>())?;
    let action = json(mcap, topics::ACTION, "momart.Action", messages::json_schema::<ActionRecord>())?;
    let operator_input =
        json(mcap, topics::OPERATOR_INPUT, "momart.OperatorInput", messages::json_schema::<OperatorInputRecord>())?;
    let stage = json(mcap, topics::STAGE, "momart.Stage", messages::json_schema::<StageRecord>())?;
    let state = mcap.add_channel(0, topics::STATE, topics::STATE_ENCODING, &none)?;
    Ok(Channels {
        head_rgb,
        head_depth,
        wrist_rgb,
        wrist_depth,
        scan,
        tf,
        head_calibration,
        wrist_calibration,
        lowdim,
        action,
        operator_input,
        stage,
        state,
    })
}

/// Writes the summary and footer.
pub(crate) fn finalise(mcap: &mut mcap::Writer<BufWriter<File>>, partial: &Path) -> EpisodeResult<()> {
    mcap.finish().map(|_| ()).map_err(|e| EpisodeError::mcap(partial, "cannot write", e))
}

/// Syncs the finished file, gives it its final name `path` (a hard link, which, unlike a rename,
/// never replaces an existing file), removes the partial name and syncs the folder, so that after
/// a power cut the finished name holds either nothing or the whole episode. The writer's lock is
/// held until the partial name is gone.
pub(crate) fn commit(mcap: mcap::Writer<BufWriter<File>>, partial: &Path, path: &Path) -> EpisodeResult<()> {
    let file = mcap.into_inner().into_inner().map_err(|e| EpisodeError::io(partial, "cannot write", e.into_error()))?;
    file.sync_all().map_err(|e| EpisodeError::io(partial, "cannot sync", e))?;
    std::fs::hard_link(partial, path).map_err(|e| {
        if e.kind() == std::io::ErrorKind::AlreadyExists {
            EpisodeError::Exists { path: path.to_owned() }
        } else {
            EpisodeError::io(path, "cannot give the finished episode its name", e)
        }
    })?;
    std::fs::remove_file(partial).map_err(|e| EpisodeError::io(partial, "cannot remove", e))?;
    let dir = match path.parent() {
        Some(d) if !d.as_os_str().is_empty() => d,
        _ => Path::new("."),
    };
    File::open(dir).and_then(|d| d.sync_all()).map_err(|e| EpisodeError::io(dir, "cannot sync the folder", e))?;
    drop(file);
    Ok(())
}

/// Takes the writer's lock on a partial file: while a writer holds it, recovery and collection
/// leave the file alone.
pub(crate) fn lock(file: &File, path: &Path) -> EpisodeResult<()> {
    file.try_lock().map_err(|e| match e {
        std::fs::TryLockError::WouldBlock => {
            EpisodeError::Usage { path: path.to_owned(), reason: "another process is writing it".into() }
        }
        std::fs::TryLockError::Error(e) => EpisodeError::io(path, "cannot lock", e),
    })
}
