//! Reads episode files back, refusing partial, truncated, foreign and newer ones by name.

use std::path::{Path, PathBuf};

use foxglove::Decode;
use foxglove::schemas::{LaserScan, RawImage};
use mcap::read::{LinearReader, MessageStream, Options, Summary};
use mcap::records::Record;

use super::messages::{ActionRecord, LowDimRecord, OperatorInputRecord, StageRecord, decode_depth, decode_rgb};
use super::metadata::{EpisodeHeader, EpisodeMetadata, EpisodeOutcome};
use super::{EpisodeError, EpisodeResult, FORMAT_VERSION, PARTIAL_SUFFIX, topics};
use crate::SimState;
use crate::render::RgbdFrame;

/// A whole episode, decoded: step `t` of every per-step vector is the observation at step `t`
/// (0 is after the reset), and `actions[t]` was applied at step `t`.
#[derive(Clone, Debug, PartialEq)]
pub struct EpisodeData {
    /// The file.
    pub path: PathBuf,
    /// Header and outcome.
    pub metadata: EpisodeMetadata,
    /// Low-dimensional observations, `steps + 1`.
    pub lowdim: Vec<LowDimRecord>,
    /// Actions, `steps`.
    pub actions: Vec<ActionRecord>,
    /// Stages as they were reached.
    pub stages: Vec<StageRecord>,
    /// The operator's raw input, when a human drove.
    pub operator_inputs: Vec<OperatorInputRecord>,
    /// Head RGB-D, `steps + 1`, or empty when cameras were off.
    pub head: Vec<RgbdFrame>,
    /// Wrist RGB-D, like `head`.
    pub wrist: Vec<RgbdFrame>,
    /// Laser ranges, `steps + 1`, or empty.
    pub scans: Vec<Vec<f32>>,
    /// Full states (step, `SimState::to_bytes`), every `state_stride` steps and at the last.
    pub states: Vec<(u32, Vec<u8>)>,
}

impl EpisodeData {
    /// Actions recorded.
    pub fn steps(&self) -> usize {
        self.actions.len()
    }

    /// The recorded state at or before `step`.
    pub fn state_at_or_before(&self, step: u32) -> EpisodeResult<SimState> {
        let (_, bytes) = self
            .states
            .iter()
            .rev()
            .find(|(s, _)| *s <= step)
            .ok_or_else(|| EpisodeError::corrupt(&self.path, format!("no state at or before step {step}")))?;
        SimState::from_bytes(bytes).map_err(|source| EpisodeError::Sim { path: self.path.clone(), source })
    }
}

/// The metadata of a finished episode file, after every check short of decoding its messages.
/// Reads only the file's ends, its summary and its two metadata records, so that indexing a
/// dataset does not read every image.
fn open(path: &Path) -> EpisodeResult<EpisodeMetadata> {
    use std::io::{Read, Seek, SeekFrom};
    if path.as_os_str().to_string_lossy().ends_with(PARTIAL_SUFFIX) {
        return Err(EpisodeError::Partial { path: path.to_owned() });
    }
    let read_error = |e| EpisodeError::io(path, "cannot read", e);
    let mut file = std::fs::File::open(path).map_err(read_error)?;
    let len = file.metadata().map_err(read_error)?.len();
    let magic = mcap::MAGIC.len() as u64;
    let mut head = vec![0; magic.min(len) as usize];
    file.read_exact(&mut head).map_err(read_error)?;
    if head != mcap::MAGIC {
        return Err(EpisodeError::Foreign { path: path.to_owned(), reason: "it is not an MCAP file".into() });
    }
    let mut tail = vec![0; magic as usize];
    file.seek(SeekFrom::End(-(magic as i64))).map_err(read_error)?;
    file.read_exact(&mut tail).map_err(read_error)?;
    if len < 2 * magic || tail != mcap::MAGIC {
        return Err(EpisodeError::Truncated { path: path.to_owned(), reason: "it has no footer".into() });
    }
    let summary = read_summary(&mut file, len).map_err(|e| match e {
        SummaryError::Io(e) => read_error(e),
        SummaryError::Mcap(e) => EpisodeError::Truncated { path: path.to_owned(), reason: format!("its summary: {e}") },
        SummaryError::Missing => EpisodeError::Truncated { path: path.to_owned(), reason: "it has no summary".into() },
    })?;
    let mut record = |name: &str| -> EpisodeResult<Option<std::collections::BTreeMap<String, String>>> {
        let Some(index) = summary.metadata_indexes.iter().find(|m| m.name == name) else { return Ok(None) };
        let mut bytes = vec![0; index.length as usize];
        file.seek(SeekFrom::Start(index.offset)).map_err(read_error)?;
        file.read_exact(&mut bytes).map_err(read_error)?;
        match LinearReader::sans_magic(&bytes).next() {
            Some(Ok(Record::Metadata(m))) => Ok(Some(m.metadata)),
            Some(Err(e)) => Err(EpisodeError::corrupt(path, format!("its `{name}` metadata: {e}"))),
            _ => Err(EpisodeError::corrupt(path, format!("its `{name}` metadata index points elsewhere"))),
        }
    };
    let Some(header) = record(topics::HEADER_METADATA)? else {
        return Err(EpisodeError::Foreign {
            path: path.to_owned(),
            reason: format!("an MCAP file without the `{}` metadata", topics::HEADER_METADATA),
        });
    };
    let version = EpisodeHeader::version_in(&header).map_err(|reason| EpisodeError::corrupt(path, reason))?;
    if version > FORMAT_VERSION {
        return Err(EpisodeError::NewerFormat { path: path.to_owned(), found: version, supported: FORMAT_VERSION });
    }
    let header = EpisodeHeader::from_map(&header).map_err(|reason| EpisodeError::corrupt(path, reason))?;
    let Some(outcome) = record(topics::OUTCOME_METADATA)? else {
        return Err(EpisodeError::Truncated {
            path: path.to_owned(),
            reason: "it has no outcome: its writer never finished it".into(),
        });
    };
    let outcome = EpisodeOutcome::from_map(&outcome).map_err(|reason| EpisodeError::corrupt(path, reason))?;
    Ok(EpisodeMetadata { header, outcome })
}

enum SummaryError {
    Io(std::io::Error),
    Mcap(mcap::McapError),
    Missing,
}

/// The summary section, read by seeking in the file (the `mcap` crate's sans-io reader).
fn read_summary(file: &mut std::fs::File, len: u64) -> Result<Summary, SummaryError> {
    use mcap::sans_io::{SummaryReadEvent, SummaryReader, SummaryReaderOptions};
    use std::io::{Read, Seek};
    let mut reader = SummaryReader::new_with_options(SummaryReaderOptions::default().with_file_size(len));
    while let Some(event) = reader.next_event() {
        match event.map_err(SummaryError::Mcap)? {
            SummaryReadEvent::ReadRequest(n) => {
                let read = file.read(reader.insert(n)).map_err(SummaryError::Io)?;
                reader.notify_read(read);
            }
            SummaryReadEvent::SeekRequest(to) => {
                let pos = file.seek(to).map_err(SummaryError::Io)?;
                reader.notify_seeked(pos);
            }
        }
    }
    reader.finish().ok_or(SummaryError::Missing)
}

/// The whole file, for decoding its messages.
fn read_bytes(path: &Path) -> EpisodeResult<Vec<u8>> {
    std::fs::read(path).map_err(|e| EpisodeError::io(path, "cannot read", e))
}

/// An episode's metadata, checked as [`read_episode`] checks it, without decoding its messages.
pub fn read_metadata(path: &Path) -> EpisodeResult<EpisodeMetadata> {
    open(path)
}

fn stream<'a>(path: &Path, bytes: &'a [u8]) -> EpisodeResult<MessageStream<'a>> {
    MessageStream::new_with_options(bytes, Options::ValidateChunkCrcs.into())
        .map_err(|e| EpisodeError::corrupt(path, e.to_string()))
}

/// Reads and decodes a whole episode, checking that every step is there.
pub fn read_episode(path: &Path) -> EpisodeResult<EpisodeData> {
    read(path, true)
}

/// [`read_episode`] without decoding the camera images (`head` and `wrist` are left empty): for
/// readers of the low-dimensional keys only, about twice as fast.
pub fn read_episode_without_cameras(path: &Path) -> EpisodeResult<EpisodeData> {
    read(path, false)
}

fn read(path: &Path, cameras: bool) -> EpisodeResult<EpisodeData> {
    let metadata = open(path)?;
    let bytes = read_bytes(path)?;
    let mut data = EpisodeData {
        path: path.to_owned(),
        metadata,
        lowdim: Vec::new(),
        actions: Vec::new(),
        stages: Vec::new(),
        operator_inputs: Vec::new(),
        head: Vec::new(),
        wrist: Vec::new(),
        scans: Vec::new(),
        states: Vec::new(),
    };
    let corrupt =
        |topic: &str, e: &dyn std::fmt::Display| EpisodeError::corrupt(path, format!("a {topic} message: {e}"));
    // Colour comes just before depth for each camera; the pair makes one frame.
    let mut pending: [Option<RawImage>; 2] = [None, None];
    for message in stream(path, &bytes)? {
        let message = message.map_err(|e| EpisodeError::corrupt(path, e.to_string()))?;
        let topic = message.channel.topic.as_str();
        let raw = &message.data[..];
        match topic {
            topics::LOWDIM => data.lowdim.push(serde_json::from_slice(raw).map_err(|e| corrupt(topic, &e))?),
            topics::ACTION => data.actions.push(serde_json::from_slice(raw).map_err(|e| corrupt(topic, &e))?),
            topics::STAGE => data.stages.push(serde_json::from_slice(raw).map_err(|e| corrupt(topic, &e))?),
            topics::OPERATOR_INPUT => {
                data.operator_inputs.push(serde_json::from_slice(raw).map_err(|e| corrupt(topic, &e))?)
            }
            topics::STATE => data.states.push(((message.log_time / super::step_time_ns(1)) as u32, raw.to_vec())),
            topics::SCAN => {
                let scan = LaserScan::decode(raw).map_err(|e| corrupt(topic, &e))?;
                data.scans.push(scan.ranges.iter().map(|r| *r as f32).collect());
            }
            topics::HEAD_RGB | topics::WRIST_RGB | topics::HEAD_DEPTH | topics::WRIST_DEPTH if !cameras => {}
            topics::HEAD_RGB | topics::WRIST_RGB => {
                pending[usize::from(topic == topics::WRIST_RGB)] =
                    Some(RawImage::decode(raw).map_err(|e| corrupt(topic, &e))?);
            }
            topics::HEAD_DEPTH | topics::WRIST_DEPTH => {
                let wrist = topic == topics::WRIST_DEPTH;
                let depth = RawImage::decode(raw).map_err(|e| corrupt(topic, &e))?;
                let rgb = pending[usize::from(wrist)].take().ok_or_else(|| corrupt(topic, &"depth without colour"))?;
                let frame = RgbdFrame {
                    width: rgb.width,
                    height: rgb.height,
                    rgb: decode_rgb(&rgb).map_err(|e| corrupt(topic, &e))?,
                    depth: decode_depth(&depth).map_err(|e| corrupt(topic, &e))?,
                };
                if wrist { data.wrist.push(frame) } else { data.head.push(frame) }
            }
            _ => {}
        }
    }
    check_complete(&data)?;
    Ok(data)
}

fn check_complete(data: &EpisodeData) -> EpisodeResult<()> {
    let steps = data.metadata.outcome.steps as usize;
    let fail = |reason: String| Err(EpisodeError::corrupt(&data.path, reason));
    if data.actions.len() != steps || data.lowdim.len() != steps + 1 {
        return fail(format!(
            "its outcome says {steps} steps, but it holds {} actions and {} observations",
            data.actions.len(),
            data.lowdim.len()
        ));
    }
    if let Some(i) = data.actions.iter().enumerate().position(|(i, a)| a.step as usize != i) {
        return fail(format!("action {i} is labelled step {}", data.actions[i].step));
    }
    if let Some(i) = data.lowdim.iter().enumerate().position(|(i, o)| o.step as usize != i) {
        return fail(format!("observation {i} is labelled step {}", data.lowdim[i].step));
    }
    for (name, n) in [("head", data.head.len()), ("wrist", data.wrist.len()), ("scan", data.scans.len())] {
        if n != 0 && n != steps + 1 {
            return fail(format!("it holds {n} {name} observations for {} steps", steps + 1));
        }
    }
    if data.states.first().map(|s| s.0) != Some(0) {
        return fail("it has no state at step 0".into());
    }
    Ok(())
}
