//! Turns a crashed writer's `.partial` file into a finished, clearly marked episode.

use std::fs::OpenOptions;
use std::io::BufWriter;
use std::path::{Path, PathBuf};

use foxglove::Decode;
use foxglove::schemas::LaserScan;
use mcap::read::{LinearReader, MessageStream, Options};
use mcap::records::{Metadata, Record};

use super::messages::{ActionRecord, LowDimRecord, StageRecord};
use super::metadata::{EpisodeHeader, EpisodeOutcome, EpisodeStatus, unix_ms_now};
use super::stats::StatsSet;
use super::writer::{commit, finalise};
use super::{EpisodeError, EpisodeResult, PARTIAL_SUFFIX, step_time_ns, topics};

/// What [`recover_partial`] made.
#[derive(Clone, Debug, PartialEq)]
pub struct Recovery {
    /// The recovered episode.
    pub path: PathBuf,
    /// Its header.
    pub header: EpisodeHeader,
    /// Whole steps kept.
    pub steps: u32,
    /// Messages of an incomplete last step that were left out.
    pub dropped_messages: usize,
}

/// Rebuilds `NAME.mcap` from `NAME.mcap.partial`: every whole step that reached the disk, its
/// outcome marked [`EpisodeStatus::Recovered`], unsuccessful unless the writer had recorded its
/// outcome for exactly those steps. A file a writer still holds is refused. The partial file is
/// removed only once the recovered one is synced.
pub fn recover_partial(partial: &Path) -> EpisodeResult<Recovery> {
    let name = partial.as_os_str().to_string_lossy();
    let Some(final_name) = name.strip_suffix(PARTIAL_SUFFIX) else {
        return Err(EpisodeError::Usage {
            path: partial.to_owned(),
            reason: format!("only a `{PARTIAL_SUFFIX}` file can be recovered"),
        });
    };
    let path = PathBuf::from(final_name);
    if path.exists() {
        return Err(EpisodeError::Exists { path });
    }
    // Held until the end: a live writer's file is refused, and two recoveries cannot race.
    let locked = std::fs::File::open(partial).map_err(|e| EpisodeError::io(partial, "cannot read", e))?;
    super::writer::lock(&locked, partial).map_err(|e| match e {
        EpisodeError::Usage { path, .. } => {
            EpisodeError::Usage { path, reason: "a writer is still writing it; it is not a crashed one".into() }
        }
        other => other,
    })?;
    let bytes = std::fs::read(partial).map_err(|e| EpisodeError::io(partial, "cannot read", e))?;
    if !bytes.starts_with(mcap::MAGIC) {
        return Err(EpisodeError::Foreign { path: partial.to_owned(), reason: "it is not an MCAP file".into() });
    }
    let (header, written_outcome) = metadata_of(partial, &bytes)?;

    // Every message up to the first damaged record.
    let mut messages = Vec::new();
    let stream = MessageStream::new_with_options(&bytes, Options::IgnoreEndMagic.into())
        .map_err(|e| EpisodeError::corrupt(partial, e.to_string()))?;
    for message in stream {
        match message {
            Ok(m) => messages.push(m),
            Err(_) => break,
        }
    }
    // The last whole step: its low-dimensional record (written last of its observation) and every
    // action before it are there.
    let mut steps: Option<u32> = None;
    let mut actions = 0u32;
    for m in &messages {
        match m.channel.topic.as_str() {
            topics::ACTION => actions += 1,
            topics::LOWDIM => {
                let lowdim: LowDimRecord =
                    serde_json::from_slice(&m.data).map_err(|e| EpisodeError::corrupt(partial, e.to_string()))?;
                if lowdim.step <= actions {
                    steps = Some(lowdim.step);
                }
            }
            _ => {}
        }
    }
    let Some(steps) = steps else {
        return Err(EpisodeError::Truncated {
            path: partial.to_owned(),
            reason: "not even the first observation reached the disk; nothing to recover".into(),
        });
    };
    let end = step_time_ns(steps);
    let keep = |m: &mcap::Message<'_>| {
        let per_action = matches!(m.channel.topic.as_str(), topics::ACTION | topics::OPERATOR_INPUT);
        if per_action { m.log_time < end } else { m.log_time <= end }
    };

    let recovering = PathBuf::from(format!("{final_name}.recovering"));
    let file = OpenOptions::new()
        .write(true)
        .create(true)
        .truncate(true)
        .open(&recovering)
        .map_err(|e| EpisodeError::io(&recovering, "cannot create", e))?;
    let options = mcap::WriteOptions::new().compression(Some(mcap::Compression::Zstd)).profile("momart");
    let mut out =
        options.create(BufWriter::new(file)).map_err(|e| EpisodeError::mcap(&recovering, "cannot write", e))?;
    let write_error = |e| EpisodeError::mcap(&recovering, "cannot write", e);
    out.write_metadata(&Metadata { name: topics::HEADER_METADATA.into(), metadata: header.to_map() })
        .map_err(write_error)?;
    let mut stats = StatsSet::default();
    let mut stages = Vec::new();
    let mut dropped = 0;
    for m in &messages {
        if !keep(m) {
            dropped += 1;
            continue;
        }
        accumulate(partial, m, &mut stats, &mut stages)?;
        out.write(m).map_err(write_error)?;
    }
    // The writer's own verdict counts where it covers exactly the steps kept.
    let success = written_outcome.is_some_and(|o| o.steps == steps && o.success);
    let outcome = EpisodeOutcome {
        status: EpisodeStatus::Recovered,
        success,
        stages,
        steps,
        duration_s: end as f64 * 1e-9,
        end_time_unix_ms: unix_ms_now(),
        stats,
    };
    out.write_metadata(&Metadata { name: topics::OUTCOME_METADATA.into(), metadata: outcome.to_map() })
        .map_err(write_error)?;
    finalise(&mut out, &recovering)?;
    commit(out, &recovering, &path)?;
    std::fs::remove_file(partial).map_err(|e| EpisodeError::io(partial, "cannot remove", e))?;
    drop(locked);
    Ok(Recovery { path, header, steps, dropped_messages: dropped })
}

/// The header, and the outcome where the writer got as far as writing it (it failed or was killed
/// while finishing).
fn metadata_of(partial: &Path, bytes: &[u8]) -> EpisodeResult<(EpisodeHeader, Option<EpisodeOutcome>)> {
    let records = LinearReader::new_with_options(bytes, Options::IgnoreEndMagic.into())
        .map_err(|e| EpisodeError::corrupt(partial, e.to_string()))?;
    let (mut header, mut outcome) = (None, None);
    for record in records {
        match record {
            Ok(Record::Metadata(m)) if m.name == topics::HEADER_METADATA => {
                header = Some(EpisodeHeader::from_map(&m.metadata).map_err(|r| EpisodeError::corrupt(partial, r))?);
            }
            Ok(Record::Metadata(m)) if m.name == topics::OUTCOME_METADATA => {
                outcome = EpisodeOutcome::from_map(&m.metadata).ok();
            }
            Ok(_) => {}
            Err(_) => break,
        }
    }
    let header = header.ok_or_else(|| EpisodeError::Foreign {
        path: partial.to_owned(),
        reason: format!("no `{}` metadata in it", topics::HEADER_METADATA),
    })?;
    Ok((header, outcome))
}

/// Rebuilds the statistics and stage list the writer would have kept.
fn accumulate(
    partial: &Path,
    m: &mcap::Message<'_>,
    stats: &mut StatsSet,
    stages: &mut Vec<String>,
) -> EpisodeResult<()> {
    let corrupt = |e: &dyn std::fmt::Display| EpisodeError::corrupt(partial, format!("{}: {e}", m.channel.topic));
    match m.channel.topic.as_str() {
        topics::ACTION => {
            let a: ActionRecord = serde_json::from_slice(&m.data).map_err(|e| corrupt(&e))?;
            if a.is_taught() {
                stats.push("actions", &a.label());
            }
        }
        topics::LOWDIM => {
            let o: LowDimRecord = serde_json::from_slice(&m.data).map_err(|e| corrupt(&e))?;
            o.add_to(stats);
        }
        topics::SCAN => {
            let s = LaserScan::decode(&m.data[..]).map_err(|e| corrupt(&e))?;
            stats.push("scan", &s.ranges.iter().map(|r| *r as f32).collect::<Vec<_>>());
        }
        topics::STAGE => {
            let s: StageRecord = serde_json::from_slice(&m.data).map_err(|e| corrupt(&e))?;
            stages.push(s.stage);
        }
        _ => {}
    }
    Ok(())
}
