//! The episode cache: a dataset folder's episodes decoded once into one file of flat arrays, so
//! that training never decodes MCAP in its loop.
//!
//! Layout: `MAGIC`, a little-endian `u32` version and `u64` header length, the JSON header, zero
//! padding to a 64-byte boundary, then one array per key. A key's array holds every step of every
//! episode back to back (episode order, `frame_bytes` per step), so the `T` steps of a training
//! window are one contiguous read per key. Step `t` pairs the observation before action `t` with
//! that action; an episode's last observation (after its last action) is not stored.
//!
//! Reads are positioned reads (`pread`), not a memory map: memory stays at what a batch needs,
//! the operating system's page cache does the caching, and no `unsafe` is needed.

use std::collections::BTreeMap;
use std::fs::File;
use std::io::Read as _;
use std::os::unix::fs::FileExt as _;
use std::path::{Path, PathBuf};

use momart_sim::dataset::{
    CAMERA_KEYS, KeyArray, KeyType, KeyValues, action_array, build_index, observation_arrays, taught_array,
};
use momart_sim::episode::{EpisodeData, KeyStats, RunningStats, read_episode, read_episode_without_cameras};
use serde::{Deserialize, Serialize};

use super::{DataError, DataResult};

const MAGIC: &[u8; 12] = b"MOMARTCACHE\0";
/// The version of the layout, and of the keys' definitions, this code writes and reads: a cache
/// of an older definition of a key would be read as the new one, so a change to a key (its
/// shape or what it holds) bumps it. 3: `object_in_base` (its first form, a 7-wide pose with a
/// quaternion, was cached by version 2 builds). 4: `actions` are the steps' labels, the intended
/// actions of a demonstrator run with execution noise (a version 3 build reading such episodes
/// cached the applied ones). 5: `taught`, whether each step's label is taught (0 in a mistake a
/// demonstrator showed on purpose).
pub const CACHE_VERSION: u32 = 5;
const ALIGN: u64 = 64;
/// The keys every cache holds, whatever the selection: the labels and whether each is taught.
pub const LABEL_KEYS: [&str; 2] = ["actions", "taught"];

/// One episode of the cache.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct CachedEpisode {
    /// Its file name in the dataset folder.
    pub file: String,
    /// Its length in bytes when cached (a changed file makes the cache stale).
    pub file_bytes: u64,
    /// Steps (actions).
    pub steps: u64,
    /// Index of its first step among all the cache's steps.
    pub first: u64,
    /// Whether it solved its task.
    pub success: bool,
    /// Its seed.
    pub seed: u64,
}

/// One key of the cache.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct CachedKey {
    /// `actions`, `rgb`, `proprio`, ...
    pub name: String,
    /// Element type.
    pub dtype: KeyType,
    /// Shape of one step's value.
    pub shape: Vec<usize>,
    /// Where its array starts in the file.
    pub offset: u64,
    /// Bytes per step.
    pub frame_bytes: u64,
}

/// The cache file's header.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct CacheHeader {
    /// [`CACHE_VERSION`].
    pub version: u32,
    /// The dataset folder it was built from.
    pub source: PathBuf,
    /// Task of the episodes.
    pub task: String,
    /// The episodes, in array order.
    pub episodes: Vec<CachedEpisode>,
    /// The keys, `actions` first.
    pub keys: Vec<CachedKey>,
    /// Steps over all episodes.
    pub total_steps: u64,
    /// Every episode file of the folder when the cache was built (cached or not, failed ones
    /// too) and its length: an episode added, removed or changed since makes the cache stale.
    pub source_files: BTreeMap<String, u64>,
    /// Per-key statistics, for normalisation: the dataset index's (over the folder's episodes),
    /// and for a derived key the index does not hold, those of the cached steps.
    pub stats: BTreeMap<String, KeyStats>,
}

/// The folder's finished episode files and their lengths.
fn episode_files(dir: &Path) -> DataResult<BTreeMap<String, u64>> {
    let mut files = BTreeMap::new();
    for entry in std::fs::read_dir(dir).map_err(io("cannot list", dir))? {
        let entry = entry.map_err(io("cannot list", dir))?;
        let name = entry.file_name().to_string_lossy().into_owned();
        if name.ends_with(".mcap") {
            files.insert(name, entry.metadata().map_err(io("cannot read", &entry.path()))?.len());
        }
    }
    Ok(files)
}

/// The file's start: magic, version, the header's length and JSON, zeros up to `data_start`.
fn head_bytes(json: &[u8], data_start: u64) -> Vec<u8> {
    let mut head = Vec::with_capacity(data_start as usize);
    head.extend_from_slice(MAGIC);
    head.extend_from_slice(&CACHE_VERSION.to_le_bytes());
    head.extend_from_slice(&(json.len() as u64).to_le_bytes());
    head.extend_from_slice(json);
    head.resize(data_start as usize, 0);
    head
}

/// An open cache file.
#[derive(Debug)]
pub struct DatasetCache {
    path: PathBuf,
    file: File,
    header: CacheHeader,
}

fn io(action: &'static str, path: &Path) -> impl FnOnce(std::io::Error) -> DataError + use<> {
    let path = path.to_owned();
    move |source| DataError::Io { action, path, source }
}

fn bad(path: &Path, reason: impl Into<String>) -> DataError {
    DataError::BadCache { path: path.to_owned(), reason: reason.into() }
}

fn key_bytes(key: &KeyArray) -> Vec<u8> {
    match &key.values {
        KeyValues::U8(v) => v.clone(),
        KeyValues::F32(v) => v.iter().flat_map(|x| x.to_le_bytes()).collect(),
    }
}

fn key_type(key: &KeyArray) -> KeyType {
    match key.values {
        KeyValues::U8(_) => KeyType::U8,
        KeyValues::F32(_) => KeyType::F32,
    }
}

/// Which episodes and keys a cache holds.
#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub struct CacheSelection {
    /// Every episode, not only the successful ones.
    pub all: bool,
    /// The observation keys to keep (`actions` is always kept); `None`: every key. A policy
    /// that reads two RGB cameras needs a third of the bytes of every key.
    pub keys: Option<Vec<String>>,
}

impl CacheSelection {
    fn keep(&self, name: &str) -> bool {
        LABEL_KEYS.contains(&name) || self.keys.as_ref().is_none_or(|keys| keys.iter().any(|k| k == name))
    }
}

/// Steps converted and written at once while building a cache.
const CHUNK_STEPS: usize = 64;

/// Decodes the episodes of the dataset folder `dir` (as `selection` says) into the cache file
/// `out`, written under a temporary name and renamed when complete. `progress` is told each
/// episode's file name as it is cached.
pub fn build_cache(
    dir: &Path,
    out: &Path,
    selection: &CacheSelection,
    mut progress: impl FnMut(&str),
) -> DataResult<CacheHeader> {
    let all = selection.all;
    let index = build_index(dir)?;
    let entries: Vec<_> = index.episodes.iter().filter(|e| all || e.success).collect();
    let Some(first_entry) = entries.first() else {
        return Err(DataError::Usage(format!(
            "{} has no {}episodes to cache",
            dir.display(),
            if all { "" } else { "successful " }
        )));
    };
    let task = first_entry.task.clone();
    if let Some(other) = entries.iter().find(|e| e.task != task) {
        return Err(DataError::Usage(format!(
            "{} mixes tasks ({task} and {} in {}): cache one task per folder",
            dir.display(),
            other.task,
            other.file
        )));
    }
    let source_files = episode_files(dir)?;
    let mut episodes = Vec::new();
    let mut total = 0u64;
    for e in &entries {
        let path = dir.join(&e.file);
        let file_bytes = std::fs::metadata(&path).map_err(io("cannot read", &path))?.len();
        episodes.push(CachedEpisode {
            file: e.file.clone(),
            file_bytes,
            steps: u64::from(e.steps),
            first: total,
            success: e.success,
            seed: e.seed,
        });
        total += u64::from(e.steps);
    }
    // Decoding the images is most of the reading: skipped when no camera key is cached.
    let cameras = selection.keys.as_ref().is_none_or(|keys| keys.iter().any(|k| CAMERA_KEYS.contains(&k.as_str())));
    let read = |path: &Path| -> DataResult<EpisodeData> {
        Ok(if cameras { read_episode(path)? } else { read_episode_without_cameras(path)? })
    };
    // The keys and their shapes, from the first episode; every other must match them.
    let first = read(&dir.join(&first_entry.file))?;
    let mut arrays = vec![action_array(&first, 0..1), taught_array(&first, 0..1)];
    arrays.extend(observation_arrays(&first, 0..1));
    if let Some(missing) = selection.keys.iter().flatten().find(|k| !arrays.iter().any(|a| a.name == k.as_str())) {
        let have: Vec<&str> = arrays.iter().map(|a| a.name).collect();
        return Err(DataError::Usage(format!("the episodes have no key `{missing}` (they have {have:?})")));
    }
    arrays.retain(|a| selection.keep(a.name));
    let mut keys = Vec::new();
    let mut offset = 0u64;
    for a in &arrays {
        let frame_bytes = (a.shape.iter().product::<usize>() * key_type(a).size()) as u64;
        keys.push(CachedKey {
            name: a.name.to_owned(),
            dtype: key_type(a),
            shape: a.shape.clone(),
            offset,
            frame_bytes,
        });
        offset += (frame_bytes * total).div_ceil(ALIGN) * ALIGN;
    }
    let mut header = CacheHeader {
        version: CACHE_VERSION,
        source: dir.to_owned(),
        task,
        episodes,
        keys,
        total_steps: total,
        source_files,
        stats: index.stats.clone(),
    };
    // A vector key the index has no statistics for (one derived from the recorded ones, such as
    // `object_in_base`) gets them from the cached steps. They are known only once the arrays are
    // written, so the header's room is sized with the longest numbers JSON writes.
    let derived: Vec<usize> = (0..header.keys.len())
        .filter(|&i| {
            let k = &header.keys[i];
            !LABEL_KEYS.contains(&k.name.as_str())
                && k.dtype == KeyType::F32
                && k.shape.len() == 1
                && !header.stats.contains_key(&k.name)
        })
        .collect();
    let mut derived_stats: Vec<RunningStats> = vec![RunningStats::default(); derived.len()];
    for &i in &derived {
        let longest = vec![-f64::MIN_POSITIVE; header.keys[i].shape[0]];
        let placeholder = KeyStats {
            count: u64::MAX,
            mean: longest.clone(),
            std: longest.clone(),
            min: longest.clone(),
            max: longest,
        };
        header.stats.insert(header.keys[i].name.clone(), placeholder);
    }
    // The arrays start after the header, padded: grow the room until the header (whose offsets
    // depend on it) fits.
    let relative: Vec<u64> = header.keys.iter().map(|k| k.offset).collect();
    let mut data_start = ALIGN;
    let json = loop {
        for (k, r) in header.keys.iter_mut().zip(&relative) {
            k.offset = r + data_start;
        }
        let json = serde_json::to_vec(&header).map_err(|e| DataError::Usage(e.to_string()))?;
        if (MAGIC.len() + 12 + json.len()) as u64 <= data_start {
            break json;
        }
        data_start = (MAGIC.len() as u64 + 12 + json.len() as u64).div_ceil(ALIGN) * ALIGN;
    };
    // A name of this build's own, removed if the build stops: two trainings started on one
    // dataset each build theirs, and the last rename wins with a whole file (one shared name had
    // them write into each other's).
    let folder = out.parent().filter(|p| !p.as_os_str().is_empty()).unwrap_or(Path::new("."));
    let stem = out.file_stem().map_or_else(|| "cache".into(), |s| s.to_string_lossy().into_owned());
    let written = tempfile::Builder::new()
        .prefix(&format!("{stem}.partial-"))
        // Readable by all, as `File::create` makes it under the usual umask (tempfile's own 0600
        // would hide a shared dataset's cache from its other users).
        .permissions(std::os::unix::fs::PermissionsExt::from_mode(0o644))
        .tempfile_in(folder)
        .map_err(io("cannot create a temporary cache in", folder))?;
    let partial = &written.path().to_path_buf();
    let file = written.as_file();
    file.write_all_at(&head_bytes(&json, data_start), 0).map_err(io("cannot write", partial))?;
    let mut first = Some(first);
    let expected: Vec<&str> = header.keys.iter().map(|k| k.name.as_str()).collect();
    for (episode, entry) in header.episodes.iter().zip(&entries) {
        progress(&episode.file);
        let path = dir.join(&entry.file);
        // The first episode was read for the key shapes already.
        let data = match first.take() {
            Some(data) => data,
            None => read(&path)?,
        };
        // A chunk of steps at a time: the arrays of a whole episode are hundreds of MB each.
        let steps = episode.steps as usize;
        for start in (0..steps).step_by(CHUNK_STEPS) {
            let chunk = start..(start + CHUNK_STEPS).min(steps);
            let mut arrays = vec![action_array(&data, chunk.clone()), taught_array(&data, chunk.clone())];
            arrays.extend(observation_arrays(&data, chunk));
            arrays.retain(|a| selection.keep(a.name));
            let names: Vec<&str> = arrays.iter().map(|a| a.name).collect();
            if names != expected {
                return Err(DataError::Usage(format!(
                    "{} has keys {names:?}, the first episode {expected:?}",
                    path.display()
                )));
            }
            for (array, key) in arrays.iter().zip(&header.keys) {
                if array.shape != key.shape {
                    return Err(DataError::Usage(format!(
                        "{}: `{}` is {:?}, in the first episode {:?}",
                        path.display(),
                        key.name,
                        array.shape,
                        key.shape
                    )));
                }
                let bytes = key_bytes(array);
                file.write_all_at(&bytes, key.offset + (episode.first + start as u64) * key.frame_bytes)
                    .map_err(io("cannot write", partial))?;
            }
            for (&i, stats) in derived.iter().zip(&mut derived_stats) {
                if let KeyValues::F32(values) = &arrays[i].values {
                    values.chunks_exact(header.keys[i].shape[0]).for_each(|step| stats.push(step));
                }
            }
        }
    }
    if !derived.is_empty() {
        for (&i, stats) in derived.iter().zip(&derived_stats) {
            header.stats.insert(header.keys[i].name.clone(), stats.finish());
        }
        let json = serde_json::to_vec(&header).map_err(|e| DataError::Usage(e.to_string()))?;
        if (MAGIC.len() + 12 + json.len()) as u64 > data_start {
            return Err(DataError::Usage("the cache header outgrew the room reserved for it".into()));
        }
        file.write_all_at(&head_bytes(&json, data_start), 0).map_err(io("cannot write", partial))?;
    }
    let end = header.keys.last().map_or(data_start, |k| k.offset + k.frame_bytes * total);
    file.set_len(end).map_err(io("cannot write", partial))?;
    file.sync_all().map_err(io("cannot sync", partial))?;
    written.persist(out).map_err(|e| io("cannot rename", partial)(e.error))?;
    Ok(header)
}

impl DatasetCache {
    /// Opens a cache file, checking its magic, version and length.
    pub fn open(path: &Path) -> DataResult<Self> {
        let mut file = File::open(path).map_err(io("cannot open", path))?;
        let mut fixed = [0u8; 24];
        file.read_exact(&mut fixed).map_err(|_| bad(path, "not a momart cache (too short)"))?;
        if &fixed[..12] != MAGIC {
            return Err(bad(path, "not a momart cache (no MOMARTCACHE magic)"));
        }
        let version = u32::from_le_bytes([fixed[12], fixed[13], fixed[14], fixed[15]]);
        if version != CACHE_VERSION {
            return Err(bad(
                path,
                format!("cache version {version}; this build reads {CACHE_VERSION}: build it again"),
            ));
        }
        let len = u64::from_le_bytes(fixed[16..24].try_into().unwrap_or_default());
        let size = file.metadata().map_err(io("cannot read", path))?.len();
        if len > size {
            return Err(bad(path, "the header is cut short"));
        }
        let mut json = vec![0u8; len as usize];
        file.read_exact(&mut json).map_err(|_| bad(path, "the header is cut short"))?;
        let header: CacheHeader =
            serde_json::from_slice(&json).map_err(|e| bad(path, format!("the header does not decode: {e}")))?;
        let end = header.keys.iter().map(|k| k.offset + k.frame_bytes * header.total_steps).max().unwrap_or(0);
        if size < end {
            return Err(bad(path, format!("the file is {size} bytes, its arrays end at {end}: it was cut short")));
        }
        Ok(Self { path: path.to_owned(), file, header })
    }

    /// The header.
    pub fn header(&self) -> &CacheHeader {
        &self.header
    }

    /// The key `name`.
    pub fn key(&self, name: &str) -> DataResult<&CachedKey> {
        self.header.keys.iter().find(|k| k.name == name).ok_or_else(|| {
            let known: Vec<&str> = self.header.keys.iter().map(|k| k.name.as_str()).collect();
            DataError::Usage(format!("no key `{name}` in {}; it has {known:?}", self.path.display()))
        })
    }

    /// Whether the dataset folder still holds the episodes it held when the cache was built:
    /// the same files with the same lengths, none added, none removed.
    pub fn is_current(&self) -> bool {
        episode_files(&self.header.source).is_ok_and(|files| files == self.header.source_files)
    }

    /// Appends to `out` the raw bytes of `key` for steps `start..start + len` of `episode`; steps
    /// past the episode's end repeat its last step (robomimic's padding).
    pub fn read_window(
        &self,
        key: &CachedKey,
        episode: usize,
        start: u64,
        len: u64,
        out: &mut Vec<u8>,
    ) -> DataResult<()> {
        let e = self
            .header
            .episodes
            .get(episode)
            .ok_or_else(|| DataError::Usage(format!("no episode {episode} in {}", self.path.display())))?;
        if start >= e.steps {
            return Err(DataError::Usage(format!("episode {episode} has {} steps, not {start}", e.steps)));
        }
        let inside = len.min(e.steps - start);
        let at = out.len();
        out.resize(at + (len * key.frame_bytes) as usize, 0);
        let offset = key.offset + (e.first + start) * key.frame_bytes;
        let read = (inside * key.frame_bytes) as usize;
        self.file.read_exact_at(&mut out[at..at + read], offset).map_err(io("cannot read", &self.path))?;
        let frame = key.frame_bytes as usize;
        for i in inside as usize..len as usize {
            out.copy_within(at + read - frame..at + read, at + i * frame);
        }
        Ok(())
    }
}
