//! Replays a recorded episode in the simulator: verifying that it is a deterministic trajectory,
//! or re-rendering its observations (robomimic's states-to-observations pattern).

use std::collections::HashMap;
use std::path::{Path, PathBuf};

use super::DatasetResult;
use crate::episode::{EpisodeData, EpisodeWriter};
use crate::render::{CameraIntrinsics, RgbdFrame};
use crate::{Action, Env, Observation, ObservationSpec, SimState, StepOutcome};

/// Where a replay first left the recording.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Mismatch {
    /// The step whose state differs.
    pub step: u32,
    /// What differs.
    pub what: String,
}

/// What a replay found.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct ReplayReport {
    /// Actions re-applied.
    pub steps: u32,
    /// Per-step digests that matched the recorded ones.
    pub digests_matched: u32,
    /// Recorded full states that matched the replayed ones.
    pub states_matched: u32,
    /// The first difference, if any: the replay stops there.
    pub mismatch: Option<Mismatch>,
    /// The file written by a re-render.
    pub rendered: Option<PathBuf>,
}

impl ReplayReport {
    /// Whether every step matched.
    pub fn verified(&self) -> bool {
        self.mismatch.is_none()
    }
}

/// Restores the episode's first state, re-applies every recorded action, and checks each step's
/// state digest and every recorded full state against the replay.
pub fn verify_replay(episode: &EpisodeData) -> DatasetResult<ReplayReport> {
    replay(episode, ObservationSpec::PROPRIO_ONLY, |_, _| Ok(())).map(|(report, _)| report)
}

/// Replays the episode (verifying it as [`verify_replay`] does) and writes it again to `out` with
/// its camera observations rendered at `camera` size from the replayed states; its header,
/// actions (with their intended labels), operator input and outcome are the original's, and the
/// low-dimensional records are read off the replayed states (so an episode recorded before
/// `articulations` existed gains them). Where the replay leaves the
/// recording nothing is written: the report says where.
pub fn render_replay(episode: &EpisodeData, camera: CameraIntrinsics, out: &Path) -> DatasetResult<ReplayReport> {
    let spec = ObservationSpec { cameras: false, laser: !episode.scans.is_empty() };
    let inputs: HashMap<u32, &serde_json::Value> = episode.operator_inputs.iter().map(|i| (i.step, &i.input)).collect();
    let mut writer: Option<EpisodeWriter> = None;
    let render = |env: &mut Env, observation: &mut Observation| {
        let bodies = &env.world().bodies;
        let (head, wrist) = (env.robot().head_camera.world_pose(bodies), env.robot().wrist_camera.world_pose(bodies));
        let mut frame = RgbdFrame::default();
        env.render_view(&camera, head, &mut frame);
        observation.head = std::mem::take(&mut frame);
        env.render_view(&camera, wrist, &mut frame);
        observation.wrist = frame;
    };
    let (mut report, env) = replay(episode, spec, |env, step| {
        let writer = match &mut writer {
            Some(w) => w,
            None => {
                // The first call is the restored start, before any action.
                let mut first = env.observe();
                render(env, &mut first);
                let header = episode.metadata.header.clone();
                writer.insert(EpisodeWriter::create_with_header(out, env, header, &first)?)
            }
        };
        if let Some((action, outcome)) = step {
            let mut outcome = outcome.clone();
            render(env, &mut outcome.observation);
            let index = outcome.step - 1;
            // A perturbed demonstrator's labels, and its shown mistakes, travel with the
            // re-rendered episode.
            let record = episode.actions.get(index as usize);
            let intended = record.and_then(|r| r.intended).map(Action::new).transpose()?;
            let mistake = record.is_some_and(|r| r.mistake);
            writer.record_labelled(env, action, intended.as_ref(), mistake, inputs.get(&index).copied(), &outcome)?;
        }
        Ok(())
    })?;
    if let Some(writer) = writer {
        if report.mismatch.is_some() {
            let partial = writer.partial_path().to_owned();
            drop(writer);
            std::fs::remove_file(&partial).map_err(|e| super::DatasetError::io(&partial, "cannot remove", e))?;
        } else {
            let outcome = &episode.metadata.outcome;
            report.rendered = Some(writer.finish_with_status(&env, outcome.success, outcome.status)?);
        }
    }
    Ok(report)
}

/// Replays `episode`, calling `on_step` once at the restored start and after every step that
/// matched the recording; returns the env where the replay ended.
fn replay(
    episode: &EpisodeData,
    observe: ObservationSpec,
    mut on_step: impl FnMut(&mut Env, Option<(&Action, &StepOutcome)>) -> DatasetResult<()>,
) -> DatasetResult<(ReplayReport, Env)> {
    let header = &episode.metadata.header;
    let mut config = header.env_config.clone();
    config.observe = observe;
    let mut env = Env::new(config.clone(), header.seed)?;
    env.restore(&episode.state_at_or_before(0)?)?;
    let mut check = Env::new(config, header.seed)?;
    on_step(&mut env, None)?;
    let mut stages_at: HashMap<u32, Vec<&str>> = HashMap::new();
    for s in &episode.stages {
        stages_at.entry(s.step).or_default().push(&s.stage);
    }
    let mut report = ReplayReport { steps: 0, digests_matched: 0, states_matched: 0, mismatch: None, rendered: None };
    let mut states = episode.states.iter().filter(|(s, _)| *s > 0).peekable();
    for record in &episode.actions {
        let action = Action::new(record.action)?;
        let outcome = env.step(&action)?;
        report.steps += 1;
        let step = outcome.step;
        let digest = env.digest();
        if digest != record.digest {
            report.mismatch = Some(Mismatch {
                step,
                what: format!("the state after the action of step {} differs from the recorded one", record.step),
            });
            break;
        }
        report.digests_matched += 1;
        if stages_at.get(&step).map_or(&[][..], Vec::as_slice) != outcome.new_stages.as_slice() {
            report.mismatch =
                Some(Mismatch { step, what: format!("the replay reached stages {:?}", outcome.new_stages) });
            break;
        }
        while states.peek().is_some_and(|(s, _)| *s < step) {
            states.next();
        }
        if let Some((_, bytes)) = states.next_if(|(s, _)| *s == step) {
            let recorded = SimState::from_bytes(bytes)?;
            check.restore(&recorded)?;
            if check.digest() != digest {
                report.mismatch =
                    Some(Mismatch { step, what: "the recorded full state differs from the replay".into() });
                break;
            }
            report.states_matched += 1;
        }
        on_step(&mut env, Some((&action, &outcome)))?;
    }
    Ok((report, env))
}
