//! What an episode file says about itself: written as two MCAP metadata records, one when the
//! episode starts and one when it ends, as flat string maps (how MCAP and Foxglove show them).

use std::collections::BTreeMap;

use serde::{Deserialize, Serialize};

use super::stats::StatsSet;
use crate::expert::ActionNoise;
use crate::{Env, EnvConfig, Layout};

/// Who or what drove the robot.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case", tag = "kind")]
pub enum Source {
    /// The scripted expert.
    Expert,
    /// The scripted expert in its suboptimal mode.
    Suboptimal,
    /// A human operator over the teleoperation server.
    Teleop {
        /// The operator's id.
        operator: String,
    },
    /// A trained policy.
    Policy {
        /// The policy's name or checkpoint.
        name: String,
    },
}

impl std::fmt::Display for Source {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Self::Expert => f.write_str("expert"),
            Self::Suboptimal => f.write_str("suboptimal"),
            Self::Teleop { operator } => write!(f, "teleop ({operator})"),
            Self::Policy { name } => write!(f, "policy ({name})"),
        }
    }
}

/// Written when the episode starts.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct EpisodeHeader {
    /// [`super::FORMAT_VERSION`] of the writer.
    pub format_version: u32,
    /// The momart version that wrote it.
    pub software_version: String,
    /// Task name.
    pub task: String,
    /// Kitchen layout.
    pub layout: Layout,
    /// The seed of the reset.
    pub seed: u64,
    /// Who drove.
    pub source: Source,
    /// The execution noise a scripted demonstrator ran with, if any.
    pub action_noise: Option<ActionNoise>,
    /// The chance of a grasp missed on purpose a scripted demonstrator ran with (0: none;
    /// `Expert::with_missed_grasps`).
    pub missed_grasps: f64,
    /// Wall-clock start, milliseconds since the Unix epoch.
    pub start_time_unix_ms: u64,
    /// A full state is stored every this many steps.
    pub state_stride: u32,
    /// Camera observation size, width and height.
    pub camera_size: [u32; 2],
    /// The env's whole configuration: replay rebuilds exactly this env.
    pub env_config: EnvConfig,
}

impl EpisodeHeader {
    /// A header for an episode of `env` starting now, from its current reset.
    pub fn for_env(env: &Env, source: Source) -> Self {
        let config = env.config();
        Self {
            format_version: super::FORMAT_VERSION,
            software_version: env!("CARGO_PKG_VERSION").to_owned(),
            task: config.task.clone(),
            layout: config.layout,
            seed: env.seed(),
            source,
            action_noise: None,
            missed_grasps: 0.0,
            start_time_unix_ms: unix_ms_now(),
            state_stride: super::DEFAULT_STATE_STRIDE,
            camera_size: [config.camera.width, config.camera.height],
            env_config: config.clone(),
        }
    }

    pub(crate) fn to_map(&self) -> BTreeMap<String, String> {
        let mut m = BTreeMap::new();
        m.insert("format_version".into(), self.format_version.to_string());
        m.insert("software_version".into(), self.software_version.clone());
        m.insert("task".into(), self.task.clone());
        m.insert("layout".into(), self.layout.to_string());
        m.insert("seed".into(), self.seed.to_string());
        match &self.source {
            Source::Expert => m.insert("source".into(), "expert".into()),
            Source::Suboptimal => m.insert("source".into(), "suboptimal".into()),
            Source::Teleop { operator } => {
                m.insert("operator".into(), operator.clone());
                m.insert("source".into(), "teleop".into())
            }
            Source::Policy { name } => {
                m.insert("policy".into(), name.clone());
                m.insert("source".into(), "policy".into())
            }
        };
        if let Some(noise) = &self.action_noise {
            m.insert("action_noise_sigma".into(), noise.arm.sigma.to_string());
            m.insert("action_noise_correlation".into(), noise.arm.correlation.to_string());
            if let Some(base) = noise.base {
                m.insert("action_noise_base_sigma".into(), base.sigma.to_string());
                m.insert("action_noise_base_correlation".into(), base.correlation.to_string());
            }
        }
        if self.missed_grasps > 0.0 {
            m.insert("missed_grasps".into(), self.missed_grasps.to_string());
        }
        m.insert("start_time_unix_ms".into(), self.start_time_unix_ms.to_string());
        m.insert("state_stride".into(), self.state_stride.to_string());
        m.insert("camera_size".into(), format!("{}x{}", self.camera_size[0], self.camera_size[1]));
        m.insert("env_config".into(), serde_json::to_string(&self.env_config).unwrap_or_default());
        m
    }

    /// The format version alone, read first so that a newer file gets its own error.
    pub(crate) fn version_in(m: &BTreeMap<String, String>) -> Result<u32, String> {
        parse(m, "format_version")
    }

    pub(crate) fn from_map(m: &BTreeMap<String, String>) -> Result<Self, String> {
        let source = match get(m, "source")? {
            "expert" => Source::Expert,
            "suboptimal" => Source::Suboptimal,
            "teleop" => Source::Teleop { operator: get(m, "operator")?.to_owned() },
            "policy" => Source::Policy { name: get(m, "policy")?.to_owned() },
            other => return Err(format!("unknown source `{other}`")),
        };
        // Absent in episodes recorded without noise, and in those written before it existed.
        // The base's own level is absent where it equals the arm's.
        let level = |key: &str| -> Result<Option<(f32, f32)>, String> {
            let (sigma, correlation) = (format!("{key}_sigma"), format!("{key}_correlation"));
            m.contains_key(&sigma).then(|| Ok((parse(m, &sigma)?, parse(m, &correlation)?))).transpose()
        };
        let action_noise = match (level("action_noise")?, level("action_noise_base")?) {
            (None, None) => None,
            (None, Some(_)) => return Err("a base noise level without the action noise's".into()),
            (Some((sigma, correlation)), base) => {
                let noise = ActionNoise::new(sigma, correlation);
                let noise = match base {
                    Some((sigma, correlation)) => noise.and_then(|n| n.with_base(sigma, correlation)),
                    None => noise,
                };
                Some(noise.map_err(|e| e.to_string())?)
            }
        };
        // Absent where none were shown, and in episodes written before they could be.
        let missed_grasps = if m.contains_key("missed_grasps") { parse(m, "missed_grasps")? } else { 0.0 };
        let size = get(m, "camera_size")?;
        let camera_size = size
            .split_once('x')
            .and_then(|(w, h)| Some([w.parse().ok()?, h.parse().ok()?]))
            .ok_or_else(|| format!("camera_size `{size}` is not WxH"))?;
        Ok(Self {
            format_version: parse(m, "format_version")?,
            software_version: get(m, "software_version")?.to_owned(),
            task: get(m, "task")?.to_owned(),
            layout: get(m, "layout")?.parse().map_err(|e: crate::SimError| e.to_string())?,
            seed: parse(m, "seed")?,
            source,
            action_noise,
            missed_grasps,
            start_time_unix_ms: parse(m, "start_time_unix_ms")?,
            state_stride: parse(m, "state_stride")?,
            camera_size,
            env_config: serde_json::from_str(get(m, "env_config")?).map_err(|e| format!("env_config: {e}"))?,
        })
    }
}

/// How an episode file came to be closed.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum EpisodeStatus {
    /// Its writer finished it: solved, at the horizon, or stopped by the operator.
    Finished,
    /// Rebuilt by `momart-sim recover` from a crashed writer's partial file: it holds every step
    /// that reached the disk, and its success is unknown (recorded as false).
    Recovered,
}

impl std::fmt::Display for EpisodeStatus {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            Self::Finished => "finished",
            Self::Recovered => "recovered",
        })
    }
}

/// Written when the episode ends.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct EpisodeOutcome {
    /// Finished or recovered.
    pub status: EpisodeStatus,
    /// Whether the task was solved.
    pub success: bool,
    /// Stages reached, in order.
    pub stages: Vec<String>,
    /// Actions recorded (the file holds `steps + 1` observations).
    pub steps: u32,
    /// Simulated duration in seconds (steps at 20 Hz).
    pub duration_s: f64,
    /// Wall-clock end, milliseconds since the Unix epoch.
    pub end_time_unix_ms: u64,
    /// Per-key sums for dataset statistics.
    pub stats: StatsSet,
}

impl EpisodeOutcome {
    pub(crate) fn to_map(&self) -> BTreeMap<String, String> {
        let mut m = BTreeMap::new();
        m.insert("status".into(), self.status.to_string());
        m.insert("success".into(), self.success.to_string());
        m.insert("stages".into(), self.stages.join(","));
        m.insert("steps".into(), self.steps.to_string());
        m.insert("duration_s".into(), format!("{}", self.duration_s));
        m.insert("end_time_unix_ms".into(), self.end_time_unix_ms.to_string());
        m.insert("stats".into(), serde_json::to_string(&self.stats).unwrap_or_default());
        m
    }

    pub(crate) fn from_map(m: &BTreeMap<String, String>) -> Result<Self, String> {
        let status = match get(m, "status")? {
            "finished" => EpisodeStatus::Finished,
            "recovered" => EpisodeStatus::Recovered,
            other => return Err(format!("unknown status `{other}`")),
        };
        let stages = get(m, "stages")?;
        Ok(Self {
            status,
            success: parse(m, "success")?,
            stages: if stages.is_empty() { Vec::new() } else { stages.split(',').map(str::to_owned).collect() },
            steps: parse(m, "steps")?,
            duration_s: parse(m, "duration_s")?,
            end_time_unix_ms: parse(m, "end_time_unix_ms")?,
            stats: serde_json::from_str(get(m, "stats")?).map_err(|e| format!("stats: {e}"))?,
        })
    }
}

/// Everything an episode file says about itself.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct EpisodeMetadata {
    /// Written at the start.
    pub header: EpisodeHeader,
    /// Written at the end.
    pub outcome: EpisodeOutcome,
}

fn get<'a>(m: &'a BTreeMap<String, String>, key: &str) -> Result<&'a str, String> {
    m.get(key).map(String::as_str).ok_or_else(|| format!("no `{key}` in its metadata"))
}

fn parse<T: std::str::FromStr>(m: &BTreeMap<String, String>, key: &str) -> Result<T, String> {
    let value = get(m, key)?;
    value.parse().map_err(|_| format!("metadata `{key}` = `{value}` is not valid"))
}

pub(crate) fn unix_ms_now() -> u64 {
    std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).map_or(0, |d| d.as_millis() as u64)
}
