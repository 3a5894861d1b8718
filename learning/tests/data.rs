//! The episode cache holds exactly what the episode files hold, windows pad like robomimic's,
//! splits are by episode, and damaged caches are refused with a reason.

use std::path::Path;

use momart_learning::data::{CacheSelection, DataError, DatasetCache, SequenceSampler, build_cache, split_by_episode};
use momart_sim::dataset::{KeyValues, action_array, observation_arrays, taught_array};
use momart_sim::episode::{EpisodeWriter, RunningStats, Source, read_episode};
use momart_sim::{Env, EnvConfig, exercise_action};

// The first is longer than the cache's 64-step chunks.
const STEPS: [u32; 3] = [70, 20, 7];

/// A folder of three short episodes of the exercise action sequence.
fn dataset(dir: &Path) {
    for (i, steps) in STEPS.iter().enumerate() {
        let mut env = Env::new(EnvConfig::new("lift-bowl"), i as u64).expect("env");
        let first = env.observe();
        let path = dir.join(format!("episode-{i}.mcap"));
        let mut writer = EpisodeWriter::create(&path, &env, Source::Expert, &first).expect("writer");
        for s in 0..*steps {
            let action = exercise_action(s + 7 * i as u32);
            let outcome = env.step(&action).expect("step");
            writer.record(&env, &action, None, &outcome).expect("record");
        }
        writer.finish(&env, false).expect("finish");
    }
}

fn bytes_of(values: &KeyValues) -> Vec<u8> {
    match values {
        KeyValues::U8(v) => v.clone(),
        KeyValues::F32(v) => v.iter().flat_map(|x| x.to_le_bytes()).collect(),
    }
}

#[test]
fn the_cache_holds_every_step_as_the_episode_files_do_and_pads_past_the_end() {
    let dir = tempfile::tempdir().expect("tmp");
    dataset(dir.path());
    let e = build_cache(dir.path(), &dir.path().join("train.cache"), &CacheSelection::default(), |_| {})
        .expect_err("no successes");
    assert!(matches!(e, DataError::Usage(_)) && e.to_string().contains("no successful episodes"), "{e}");
    let out = dir.path().join("train.cache");
    let header = build_cache(dir.path(), &out, &CacheSelection { all: true, keys: None }, |_| {}).expect("cache");
    assert_eq!(header.total_steps, STEPS.iter().map(|&s| u64::from(s)).sum::<u64>());
    let names: Vec<&str> = header.keys.iter().map(|k| k.name.as_str()).collect();
    assert_eq!(&names[..4], ["actions", "taught", "rgb", "rgb_wrist"]);
    assert!(names.contains(&"proprio") && names.contains(&"scan") && names.contains(&"depth"));

    let cache = DatasetCache::open(&out).expect("open");
    assert!(cache.is_current());
    // Without camera keys the images are not decoded; the other keys are the same.
    let low_dim = dir.path().join("low-dim.cache");
    let keys = Some(vec!["proprio".to_owned(), "gt_nav".to_owned()]);
    build_cache(dir.path(), &low_dim, &CacheSelection { all: true, keys }, |_| {}).expect("cache");
    let low_dim = DatasetCache::open(&low_dim).expect("open");
    let names: Vec<&str> = low_dim.header().keys.iter().map(|k| k.name.as_str()).collect();
    assert_eq!(names, ["actions", "taught", "proprio", "gt_nav"]);
    for (i, episode) in cache.header().episodes.iter().enumerate() {
        let data = read_episode(&dir.path().join(&episode.file)).expect("episode");
        for (start, len) in [(3u64, 4u64), (60, 8)].into_iter().filter(|(s, l)| s + l <= episode.steps) {
            let range = start as usize..(start + len) as usize;
            let mut expected = vec![action_array(&data, range.clone()), taught_array(&data, range.clone())];
            expected.extend(observation_arrays(&data, range));
            for array in expected {
                let key = cache.key(array.name).expect("key");
                let mut got = Vec::new();
                cache.read_window(key, i, start, len, &mut got).expect("read");
                assert_eq!(got, bytes_of(&array.values), "episode {i}, key {}, from {start}", array.name);
                if let Ok(key) = low_dim.key(array.name) {
                    let mut same = Vec::new();
                    low_dim.read_window(key, i, start, len, &mut same).expect("read");
                    assert_eq!(same, got, "episode {i}, key {}, from {start}, without cameras", array.name);
                }
            }
        }
    }

    // `object_in_base` is derived, not recorded: the index has no statistics for it, and the
    // cache's are those of the cached steps.
    assert!(!momart_sim::dataset::build_index(dir.path()).expect("index").stats.contains_key("object_in_base"));
    let mut expected = RunningStats::default();
    for episode in &cache.header().episodes {
        let data = read_episode(&dir.path().join(&episode.file)).expect("episode");
        let arrays = observation_arrays(&data, 0..episode.steps as usize);
        let array = arrays.iter().find(|a| a.name == "object_in_base").expect("object_in_base");
        let KeyValues::F32(values) = &array.values else { panic!("f32") };
        values.chunks_exact(9).for_each(|step| expected.push(step));
    }
    let (stats, expected) = (&cache.header().stats["object_in_base"], expected.finish());
    assert_eq!(stats.count, header.total_steps);
    // JSON keeps the numbers to within the last digit.
    let close = |a: &[f64], b: &[f64]| a.iter().zip(b).all(|(a, b)| (a - b).abs() <= 1e-12 * a.abs().max(1.0));
    assert!(close(&stats.mean, &expected.mean) && close(&stats.std, &expected.std), "{stats:?} against {expected:?}");
    assert!(close(&stats.min, &expected.min) && close(&stats.max, &expected.max), "{stats:?} against {expected:?}");
    assert!(stats.std[0] > 0.01 && stats.std[1] > 0.01, "the base moves, so the bowl moves in its frame: {stats:?}");
    let recorded = &momart_sim::dataset::build_index(dir.path()).expect("index").stats["proprio"];
    assert!(close(&cache.header().stats["proprio"].mean, &recorded.mean), "a recorded key keeps the index's");

    // Episode 2 has 7 steps: a window from step 5 of 6 steps is 5, 6, 6, 6, 6, 6.
    let key = cache.key("actions").expect("actions");
    let mut window = Vec::new();
    cache.read_window(key, 2, 5, 6, &mut window).expect("read");
    let frame = key.frame_bytes as usize;
    let mut last_two = Vec::new();
    cache.read_window(key, 2, 5, 2, &mut last_two).expect("read");
    assert_eq!(&window[..2 * frame], &last_two[..]);
    for i in 2..6 {
        assert_eq!(&window[i * frame..(i + 1) * frame], &last_two[frame..], "step {i} repeats the last");
    }
    assert!(cache.read_window(key, 2, 7, 1, &mut window).is_err(), "a window starts inside its episode");
    assert!(cache.key("sound").expect_err("no such key").to_string().contains("proprio"));

    // An episode added to the folder makes the cache stale, and so does a changed one.
    std::fs::copy(dir.path().join("episode-1.mcap"), dir.path().join("episode-9.mcap")).expect("copy");
    assert!(!cache.is_current(), "a new episode is not in the cache");
    std::fs::remove_file(dir.path().join("episode-9.mcap")).expect("remove");
    assert!(cache.is_current());
    std::fs::write(dir.path().join("episode-1.mcap"), b"changed").expect("write");
    assert!(!cache.is_current());
}

#[test]
fn caches_built_at_once_into_one_file_leave_it_whole() {
    let dir = tempfile::tempdir().expect("tmp");
    dataset(dir.path());
    let alone = dir.path().join("alone.cache");
    build_cache(dir.path(), &alone, &CacheSelection { all: true, keys: None }, |_| {}).expect("cache");
    // As two trainings started together on one dataset do.
    let out = dir.path().join("train.cache");
    std::thread::scope(|s| {
        let builds: Vec<_> = (0..2)
            .map(|_| s.spawn(|| build_cache(dir.path(), &out, &CacheSelection { all: true, keys: None }, |_| {})))
            .collect();
        for build in builds {
            build.join().expect("thread").expect("each build succeeds");
        }
    });
    assert_eq!(std::fs::read(&out).expect("read"), std::fs::read(&alone).expect("read"));
    let left: Vec<_> = std::fs::read_dir(dir.path())
        .expect("dir")
        .map(|e| e.expect("entry").file_name().to_string_lossy().into_owned())
        .filter(|name| name.contains("partial"))
        .collect();
    assert!(left.is_empty(), "no partial file is left: {left:?}");
}

#[test]
fn splits_are_by_episode_and_batches_have_the_asked_shape() {
    let dir = tempfile::tempdir().expect("tmp");
    dataset(dir.path());
    let out = dir.path().join("train.cache");
    build_cache(dir.path(), &out, &CacheSelection { all: true, keys: None }, |_| {}).expect("cache");
    let cache = DatasetCache::open(&out).expect("open");
    let (train, valid) = split_by_episode(&cache, 3, 5);
    assert_eq!((train.len(), valid.len()), (2, 1));
    assert!(train.iter().all(|e| !valid.contains(e)));
    assert_eq!(split_by_episode(&cache, 3, 5), (train.clone(), valid.clone()), "the same seed, the same split");

    let mut sampler = SequenceSampler::new(&cache, &train, &["actions", "rgb", "proprio"], 10, 1).expect("sampler");
    let steps: u64 = train.iter().map(|&e| cache.header().episodes[e].steps).sum();
    assert_eq!(sampler.len() as u64, steps, "a window starts at every step");
    let batch = sampler.next_batch(&cache, 4).expect("batch");
    assert_eq!((batch.batch, batch.seq_len), (4, 10));
    let Some(KeyValues::F32(actions)) = batch.get("actions") else { panic!("actions are f32") };
    assert_eq!(actions.len(), 4 * 10 * 10);
    assert!(actions.iter().all(|a| (-1.0..=1.0).contains(a)));
    let Some(KeyValues::U8(rgb)) = batch.get("rgb") else { panic!("rgb is u8") };
    let shape = &cache.key("rgb").expect("rgb").shape;
    assert_eq!(rgb.len(), 4 * 10 * shape.iter().product::<usize>());
    // Many batches go round the epoch and reshuffle without error.
    for _ in 0..20 {
        sampler.next_batch(&cache, 4).expect("batch");
    }
    assert!(SequenceSampler::new(&cache, &train, &["actions"], 0, 1).is_err());
}

#[test]
fn damaged_or_foreign_caches_are_refused_with_a_reason() {
    let dir = tempfile::tempdir().expect("tmp");
    dataset(dir.path());
    let out = dir.path().join("train.cache");
    build_cache(dir.path(), &out, &CacheSelection { all: true, keys: None }, |_| {}).expect("cache");
    let bytes = std::fs::read(&out).expect("read");
    let cut = dir.path().join("cut.cache");
    std::fs::write(&cut, &bytes[..bytes.len() - 100]).expect("write");
    let e = DatasetCache::open(&cut).expect_err("cut short");
    assert!(e.to_string().contains("cut short") && e.to_string().contains("cut.cache"), "{e}");
    let foreign = dir.path().join("episode-0.mcap");
    let e = DatasetCache::open(&foreign).expect_err("not a cache");
    assert!(e.to_string().contains("not a momart cache"), "{e}");
    let mut newer = bytes.clone();
    newer[12] = 99;
    let newer_path = dir.path().join("newer.cache");
    std::fs::write(&newer_path, newer).expect("write");
    assert!(DatasetCache::open(&newer_path).expect_err("newer").to_string().contains("version 99"));
    assert!(!dir.path().join("train.partial").exists(), "no partial file is left behind");
}
